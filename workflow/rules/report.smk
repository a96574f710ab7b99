# Table 1 of the paper from exactly the current run's benchmark TSVs and metrics CSVs, one column per target;
# the accuracy of every target that has ground truth (the demo's).


rule evaluate:
    input:
        data="results/{dataset}/data/scans",
        track=lambda w: chunk_dirs(w.dataset, "track", DATASETS[w.dataset].frames),
        transplant=lambda w: chunk_dirs(w.dataset, "transplant", DATASETS[w.dataset].frames, w.target),
        registered="results/{dataset}/{target}/register/reference.ply",
    output:
        csv="results/{dataset}/{target}/metrics/accuracy.csv",
        json="results/{dataset}/{target}/metrics/accuracy.json",
    wildcard_constraints:
        dataset=_alternatives(names_of({"demo"})),
    params:
        truth=lambda w: DATASETS[w.dataset].demo_dir,
        target_truth=lambda w: target_of(w).truth_dir,
        frames=lambda w: DATASETS[w.dataset].frames,
        reference=lambda w: DATASETS[w.dataset].reference,
        track=lambda w: [frame_file(w.dataset, "track", f) for f in DATASETS[w.dataset].frames],
        transplant=lambda w: [frame_file(w.dataset, "transplant", f, w.target) for f in DATASETS[w.dataset].frames],
    log:
        log("evaluate", "accuracy"),
    benchmark:
        bench("evaluate", "accuracy")
    threads: 1
    resources:
        mem_mb=lambda w: 500 + _target_vertices(w.dataset, w.target) // 10,
        runtime=lambda w: 1 + len(DATASETS[w.dataset].frames) // 100,
    shell:
        "{TRANSPLANT} evaluate --truth {params.truth:q} --target-truth {params.target_truth:q}"
        " --frames {params.frames:q} --reference {params.reference:q}"
        " --track-files {params.track:q} --transplant-files {params.transplant:q} --registered {input.registered:q}"
        " --out-csv {output.csv:q} --out-json {output.json:q} --threads {threads} 2> {log:q}"


def has_truth(ds):
    return DATASETS[ds].kind == "demo"


def report_accuracy(w):
    d = DATASETS[w.dataset]
    return [tres(w.dataset, t, "metrics", "accuracy.json") for t in d.targets] if has_truth(w.dataset) else []


def report_columns(w):
    """Per target: its mesh and exactly its jobs' benchmark and metrics files (the report's --columns)."""
    d = DATASETS[w.dataset]
    return json.dumps({
        t: {
            "mesh": tgt.mesh,
            "benchmarks": stage_files(w.dataset, "benchmarks", t),
            "metrics": stage_files(w.dataset, "metrics", t),
            **({"accuracy": tres(w.dataset, t, "metrics", "accuracy.json")} if has_truth(w.dataset) else {}),
        }
        for t, tgt in d.targets.items()
    })


def _all_targets(w, f):
    return [x for t in DATASETS[w.dataset].targets for x in f(t)]


rule report:
    input:
        frames=lambda w: _all_targets(w, lambda t: chunk_dirs(w.dataset, "transplant", DATASETS[w.dataset].frames, t)),
        source=lambda w: source_mesh(w.dataset),
        targets=lambda w: list(dict.fromkeys(target_input(Wildcards(w.dataset, t)) for t in DATASETS[w.dataset].targets)),
        benchmarks=lambda w: stage_files(w.dataset, "benchmarks") + _all_targets(w, lambda t: stage_files(w.dataset, "benchmarks", t)),
        metrics=lambda w: stage_files(w.dataset, "metrics") + _all_targets(w, lambda t: stage_files(w.dataset, "metrics", t)),
        accuracy=report_accuracy,
    output:
        md=report(
            "results/{dataset}/report/table1.md",
            caption="../report/table1.rst",
            category="Table 1",
            labels={"dataset": "{dataset}", "format": "markdown"},
        ),
        csv=report(
            "results/{dataset}/report/table1.csv",
            caption="../report/table1.rst",
            category="Table 1",
            labels={"dataset": "{dataset}", "format": "csv"},
        ),
        frames="results/{dataset}/report/frame_timings.csv",
    params:
        kind=lambda w: DATASETS[w.dataset].kind,
        n_frames=lambda w: len(DATASETS[w.dataset].frames),
        shared_benchmarks=lambda w: ["--benchmarks", *stage_files(w.dataset, "benchmarks")] if stage_files(w.dataset, "benchmarks") else [],
        shared_metrics=lambda w: ["--metrics", *stage_files(w.dataset, "metrics")] if stage_files(w.dataset, "metrics") else [],
        columns=report_columns,
        warnings=lambda w: [a for text in DATASETS[w.dataset].warnings for a in ("--warning", text)],
    log:
        log("report", "table1"),
    benchmark:
        bench("report", "table1")
    threads: 1
    resources:
        mem_mb=500,
        runtime=lambda w: 1 + len(DATASETS[w.dataset].frames) // 1000,
    shell:
        "{TRANSPLANT} report --dataset {wildcards.dataset:q} --kind {params.kind:q}"
        " --source-mesh {input.source:q} --n-frames {params.n_frames} --columns {params.columns:q}"
        " {params.shared_benchmarks:q} {params.shared_metrics:q} {params.warnings:q}"
        " --out-md {output.md:q} --out-csv {output.csv:q} --out-frames {output.frames:q}"
        " --threads {threads} 2> {log:q}"

# Table 1 of the paper from exactly the current run's benchmark TSVs and metrics CSVs.


rule evaluate:
    input:
        data="results/{dataset}/data/scans",
        track=lambda w: chunk_dirs(w.dataset, "track", DATASETS[w.dataset].frames),
        transplant=lambda w: chunk_dirs(w.dataset, "transplant", DATASETS[w.dataset].frames),
        registered="results/{dataset}/register/reference.ply",
    output:
        csv="results/{dataset}/metrics/accuracy.csv",
        json="results/{dataset}/metrics/accuracy.json",
    wildcard_constraints:
        dataset=_alternatives(names_of({"demo"})),
    params:
        truth=lambda w: DATASETS[w.dataset].demo_dir,
        frames=lambda w: DATASETS[w.dataset].frames,
        reference=lambda w: DATASETS[w.dataset].reference,
        track=lambda w: [frame_file(w.dataset, "track", f) for f in DATASETS[w.dataset].frames],
        transplant=lambda w: [frame_file(w.dataset, "transplant", f) for f in DATASETS[w.dataset].frames],
    log:
        log("evaluate", "accuracy"),
    benchmark:
        bench("evaluate", "accuracy")
    threads: 1
    resources:
        mem_mb=lambda w: 500 + _target_vertices(w.dataset) // 10,
        runtime=lambda w: 1 + len(DATASETS[w.dataset].frames) // 100,
    shell:
        "{TRANSPLANT} evaluate --truth {params.truth:q} --frames {params.frames:q} --reference {params.reference:q}"
        " --track-files {params.track:q} --transplant-files {params.transplant:q} --registered {input.registered:q}"
        " --out-csv {output.csv:q} --out-json {output.json:q} --threads {threads} 2> {log:q}"


def report_accuracy(w):
    return [res(w.dataset, "metrics", "accuracy.json")] if DATASETS[w.dataset].kind == "demo" else []


rule report:
    input:
        frames=lambda w: chunk_dirs(w.dataset, "transplant", DATASETS[w.dataset].frames),
        source=lambda w: source_mesh(w.dataset),
        target=lambda w: DATASETS[w.dataset].target,
        benchmarks=lambda w: stage_files(w.dataset, "benchmarks"),
        metrics=lambda w: stage_files(w.dataset, "metrics"),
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
        accuracy=lambda w: ["--accuracy", *report_accuracy(w)] if report_accuracy(w) else [],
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
        "{TRANSPLANT} report --dataset {wildcards.dataset:q} --kind {params.kind:q} --target {input.target:q}"
        " --source-mesh {input.source:q} {params.accuracy:q} --n-frames {params.n_frames}"
        " --benchmarks {input.benchmarks:q} --metrics {input.metrics:q} {params.warnings:q}"
        " --out-md {output.md:q} --out-csv {output.csv:q} --out-frames {output.frames:q}"
        " --threads {threads} 2> {log:q}"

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
        frames=lambda w: opt("--frames", DATASETS[w.dataset].frames),
        reference=lambda w: DATASETS[w.dataset].reference,
        track=lambda w: opt("--track-files", [frame_file(w.dataset, "track", f) for f in DATASETS[w.dataset].frames]),
        transplant=lambda w: opt("--transplant-files", [frame_file(w.dataset, "transplant", f, w.target) for f in DATASETS[w.dataset].frames]),
    log:
        log("evaluate", "accuracy"),
    benchmark:
        bench("evaluate", "accuracy")
    threads: 1
    resources:
        mem_mb=mem_mb("evaluate"),
        runtime=runtime("evaluate"),
    shell:
        "{TRANSPLANT} evaluate --truth={params.truth:q} --target-truth={params.target_truth:q}"
        " {params.frames} --reference={params.reference:q}"
        " {params.track} {params.transplant} --registered={input.registered:q}"
        " --out-csv={output.csv:q} --out-json={output.json:q} --threads={threads} 2> {log:q}"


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
        source=lambda w: source_deps(w.dataset),
        targets=lambda w: list(dict.fromkeys(f for t in DATASETS[w.dataset].targets for f in target_input(TargetWildcards(w.dataset, t)))),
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
        source=lambda w: source_mesh(w.dataset),
        shared_benchmarks=lambda w: opt("--benchmarks", stage_files(w.dataset, "benchmarks")),
        shared_metrics=lambda w: opt("--metrics", stage_files(w.dataset, "metrics")),
        columns=report_columns,
        warnings=lambda w: opt("--warning", DATASETS[w.dataset].warnings),
    log:
        log("report", "table1"),
    benchmark:
        bench("report", "table1")
    threads: 1
    resources:
        mem_mb=mem_mb("report"),
        runtime=runtime("report"),
    shell:
        "{TRANSPLANT} report --dataset={wildcards.dataset:q} --kind={params.kind:q}"
        " --source-mesh={params.source:q} --n-frames={params.n_frames} --columns={params.columns:q}"
        " {params.shared_benchmarks} {params.shared_metrics} {params.warnings}"
        " --out-md={output.md:q} --out-csv={output.csv:q} --out-frames={output.frames:q}"
        " --threads={threads} 2> {log:q}"


# --- the report's pictures: strips, per-frame plots, the viewer and the captioned page ------------

#: frames shown in the strips: this many, evenly spread from the first to the last
STRIP_FRAMES = 5


def strip_frames(ds):
    frames = DATASETS[ds].frames
    n = min(STRIP_FRAMES, len(frames))
    return list(dict.fromkeys(frames[round(i * (len(frames) - 1) / max(n - 1, 1))] for i in range(n)))


def figures_spec(w):
    """What the report_figures job draws (its --spec): the shown frames' files of the source and every target."""
    d, shown = DATASETS[w.dataset], strip_frames(w.dataset)
    targets = {}
    for t, tgt in d.targets.items():
        targets[t] = {
            "frames": {f: frame_file(w.dataset, "transplant", f, t) for f in shown},
            "truth": {f: f"{tgt.truth_dir}/target_truth/{f}.ply" for f in shown} if has_truth(w.dataset) else None,
            "metrics": tres(w.dataset, t, "metrics"),
            "glb": f"{res(w.dataset, 'export', t)}/animation.glb" if "glb" in CFG["export"]["formats"] else None,
        }
    return json.dumps({
        "dataset": w.dataset,
        "frames": shown,
        "scans": {f: scan_file(w.dataset, f) for f in shown} if d.kind != "animation" else None,
        "source": {f: tracked(w.dataset, f) for f in shown},
        "source_label": "animation" if d.kind == "animation" else "reconstruction",
        "template": source_mesh(w.dataset),
        "metrics": res(w.dataset, "metrics") if d.kind != "animation" else None,
        "source_glb": f"{res(w.dataset, 'export', 'source')}/animation.glb" if "glb" in CFG["export"]["formats"] else None,
        "fps": CFG["export"]["fps"],
        "up_axis": CFG["export"]["up_axis"],
        "check": {k: CFG["track"][k] for k in ("check_residual", "check_holes", "check_uncovered") if k in CFG["track"]},
        "check_frames": {f: {"mesh": tracked(w.dataset, f), "hrbf": frame_file(w.dataset, "hrbf", f)} for f in d.frames}
        if d.kind != "animation" else None,
        "targets": targets,
    })


rule report_figures:
    input:
        exports=lambda w: export_dirs(w.dataset),
        source=lambda w: tracked_deps(w.dataset, DATASETS[w.dataset].frames),
        template=lambda w: source_deps(w.dataset),
        scans=lambda w: scan_deps(w.dataset, strip_frames(w.dataset)) if DATASETS[w.dataset].kind != "animation" else [],
        metrics=lambda w: stage_files(w.dataset, "metrics") + _all_targets(w, lambda t: stage_files(w.dataset, "metrics", t)),
        accuracy=report_accuracy,
        frames=lambda w: _all_targets(w, lambda t: chunk_dirs(w.dataset, "transplant", DATASETS[w.dataset].frames, t)),
        fits=lambda w: chunk_dirs(w.dataset, "hrbf", DATASETS[w.dataset].frames) if DATASETS[w.dataset].kind != "animation" else [],
    output:
        figures=report(
            directory("results/{dataset}/report/figures"),
            patterns=["{name}.png"],
            caption="../report/figures.rst",
            category="Figures",
            labels={"dataset": "{dataset}", "figure": "{name}"},
        ),
        # the viewer and the picture page as directories that open from disk ...
        viewer=directory("results/{dataset}/report/viewer"),
        gallery="results/{dataset}/report/index.html",
        # ... and each as one self-contained file, for Snakemake's HTML report
        viewer_page=report(
            "results/{dataset}/report/viewer.html",
            caption="../report/viewer.rst",
            category="Viewer",
            labels={"dataset": "{dataset}", "page": "viewer"},
        ),
        gallery_page=report(
            "results/{dataset}/report/pictures.html",
            caption="../report/gallery.rst",
            category="Figures",
            labels={"dataset": "{dataset}", "figure": "captioned page"},
        ),
    params:
        spec=figures_spec,
    log:
        log("report_figures", "figures"),
    benchmark:
        bench("report_figures", "figures")
    threads: 1
    resources:
        mem_mb=mem_mb("report_figures"),
        runtime=runtime("report_figures"),
    shell:
        "{TRANSPLANT} report-figures --spec={params.spec:q} --figures={output.figures:q} --viewer={output.viewer:q}"
        " --gallery={output.gallery:q} --viewer-page={output.viewer_page:q} --gallery-page={output.gallery_page:q}"
        " --threads={threads} 2> {log:q}"

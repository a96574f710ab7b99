# The embedded demo: procedural animation, virtual range scans and a target, with ground truth.
for _name, _ds in DATASETS.items():
    if _ds.kind != "demo":
        continue

    rule:
        name:
            f"demo_data_{_name}"
        output:
            scans=[_ds.input(f) for f in _ds.frames],
            target=_ds.target,
            meta=f"{_ds.demo_dir}/meta.json",
            truth=[f"{_ds.demo_dir}/truth/{f}.ply" for f in _ds.frames],
            target_truth=[f"{_ds.demo_dir}/target_truth/{f}.ply" for f in _ds.frames],
            correspondence=f"{_ds.demo_dir}/correspondence.ply",
        params:
            out=_ds.demo_dir,
            settings=shlex.quote(json.dumps({**_ds.demo, "reference_frame": _ds.frames.index(_ds.reference)})),
        log:
            log(_name, "demo", "data"),
        benchmark:
            bench(_name, "demo", "data")
        shell:
            "transplant demo-data --out {params.out} --params {params.settings} --log {log}"

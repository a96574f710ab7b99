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
        params:
            out=_ds.demo_dir,
            settings=shlex.quote(json.dumps(_ds.demo)),
        log:
            log(_name, "demo", "data"),
        benchmark:
            bench(_name, "demo", "data")
        shell:
            "transplant demo-data --out {params.out} --params {params.settings} --log {log}"

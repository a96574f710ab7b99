# Table 1 of the paper from the jobs' benchmark TSVs and per-frame metrics.
for _name, _ds in DATASETS.items():

    rule:
        name:
            f"report_{_name}"
        input:
            [res(_name, "transplant", f"{f}.ply") for f in _ds.frames],
        output:
            md=report(
                res(_name, "report", "table1.md"),
                caption="../report/table1.rst",
                category="Table 1",
                labels={"dataset": _name, "format": "markdown"},
            ),
            csv=report(
                res(_name, "report", "table1.csv"),
                caption="../report/table1.rst",
                category="Table 1",
                labels={"dataset": _name, "format": "csv"},
            ),
            frames=res(_name, "report", "frame_timings.csv"),
        params:
            dataset=_name,
            out_dir=res(_name, "report"),
            kind=_ds.kind,
            target=_ds.target,
            template=tracked(_name, _ds.reference),
        log:
            log(_name, "report", "table1"),
        shell:
            "transplant report --dataset {params.dataset} --kind {params.kind} --target {params.target}"
            " --source-mesh {params.template} --out-dir {params.out_dir} --log {log}"

# Table 1 of the paper from the jobs' benchmark TSVs and per-frame metrics.
for _name, _ds in DATASETS.items():

    if _ds.kind == "demo":

        rule:
            name:
                f"evaluate_{_name}"
            input:
                [res(_name, "transplant", f"{f}.ply") for f in _ds.frames],
                res(_name, "register", "reference.ply"),
            output:
                csv=res(_name, "metrics", "accuracy.csv"),
                json=res(_name, "metrics", "accuracy.json"),
            params:
                results=res(_name),
                truth=_ds.demo_dir,
                frames=" ".join(_ds.frames),
                reference=_ds.reference,
            log:
                log(_name, "evaluate", "accuracy"),
            shell:
                "transplant evaluate --results {params.results} --truth {params.truth} --frames {params.frames}"
                " --reference {params.reference} --out-csv {output.csv} --out-json {output.json} --log {log}"

    rule:
        name:
            f"report_{_name}"
        input:
            frames=[res(_name, "transplant", f"{f}.ply") for f in _ds.frames],
            accuracy=[res(_name, "metrics", "accuracy.json")] if _ds.kind == "demo" else [],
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
            accuracy=f"--accuracy {res(_name, 'metrics', 'accuracy.json')}" if _ds.kind == "demo" else "",
        log:
            log(_name, "report", "table1"),
        shell:
            "transplant report --dataset {params.dataset} --kind {params.kind} --target {params.target}"
            " --source-mesh {params.template} {params.accuracy} --out-dir {params.out_dir} --log {log}"

# Template mesh: given (validated) or reconstructed from the first scan.
for _name, _ds in DATASETS.items():
    if _ds.kind == "animation":
        continue

    rule:
        name:
            f"template_{_name}"
        input:
            scan=_ds.input(_ds.frames[0]),
            given=[_ds.template] if _ds.template else [],
        output:
            res(_name, "template.ply"),
        params:
            settings=params_json("template"),
            given=f"--given {_ds.template}" if _ds.template else "",
        log:
            log(_name, "template", "template"),
        benchmark:
            bench(_name, "template", "template")
        shell:
            "transplant template --scan {input.scan} {params.given} --out {output}"
            " --params {params.settings} --log {log}"

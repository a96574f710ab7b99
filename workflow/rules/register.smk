# Stage 3: robust deformable registration of the reference frame onto the target (paper Sec. 3).
for _name, _ds in DATASETS.items():

    rule:
        name:
            f"register_{_name}"
        input:
            source=tracked(_name, _ds.reference),
            target=_ds.target,
            target_hrbf=res(_name, "hrbf", "target.npz"),
        output:
            res(_name, "register", "reference.ply"),
        params:
            settings=params_json("register", target_transform=_ds.transform),
            metrics=res(_name, "metrics", "register.json"),
        log:
            log(_name, "register", "reference"),
        benchmark:
            bench(_name, "register", "reference")
        threads: CHAIN_THREADS
        shell:
            "transplant register --source {input.source} --target {input.target}"
            " --target-hrbf {input.target_hrbf} --out {output} --metrics {params.metrics}"
            " --params {params.settings} --threads {threads} --log {log}"

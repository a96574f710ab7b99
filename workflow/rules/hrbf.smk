# Stage 1: per-frame hierarchical Hermite RBF fit of f_P (paper Eq. 1), K frames a job.
for _name, _ds in DATASETS.items():
    if _ds.kind != "animation":
        for _frames in tconfig.chunks(_ds.frames, CFG["hrbf"]["frames_per_job"]):
            _chunk = chunk_name(_frames)

            rule:
                name:
                    f"hrbf_{_name}_{_chunk}"
                input:
                    [_ds.input(f) for f in _frames],
                output:
                    [res(_name, "hrbf", f"{f}.npz") for f in _frames],
                params:
                    settings=params_json("hrbf"),
                    metrics=res(_name, "metrics", "hrbf", f"{_chunk}.csv"),
                    frames=" ".join(_frames),
                log:
                    log(_name, "hrbf", _chunk),
                benchmark:
                    bench(_name, "hrbf", _chunk)
                threads: 1
                shell:
                    "transplant hrbf --scans {input} --out {output} --frames {params.frames}"
                    " --metrics {params.metrics} --params {params.settings} --threads {threads} --log {log}"

    rule:
        name:
            f"hrbf_target_{_name}"
        input:
            _ds.target,
        output:
            res(_name, "hrbf", "target.npz"),
        params:
            settings=params_json("hrbf"),
        log:
            log(_name, "hrbf", "target"),
        benchmark:
            bench(_name, "hrbf_target", "target")
        threads: CHAIN_THREADS
        shell:
            "transplant hrbf --mesh {input} --out {output} --params {params.settings} --threads {threads} --log {log}"

# Stage 4.1: deformation transfer of every frame onto the registered reference, K frames a job.
for _name, _ds in DATASETS.items():
    for _frames in tconfig.chunks(_ds.frames, CFG["retarget"]["frames_per_job"]):
        _chunk = chunk_name(_frames)

        rule:
            name:
                f"retarget_{_name}_{_chunk}"
            input:
                reference=tracked(_name, _ds.reference),
                registered=res(_name, "register", "reference.ply"),
                frames=[tracked(_name, f) for f in _frames],
            output:
                [res(_name, "retarget", f"{f}.ply") for f in _frames],
            params:
                settings=params_json("retarget"),
                metrics=res(_name, "metrics", "retarget", f"{_chunk}.csv"),
                frames=" ".join(_frames),
            log:
                log(_name, "retarget", _chunk),
            benchmark:
                bench(_name, "retarget", _chunk)
            shell:
                "transplant retarget --reference {input.reference} --registered {input.registered}"
                " --input {input.frames} --out {output} --frames {params.frames}"
                " --metrics {params.metrics} --params {params.settings} --log {log}"

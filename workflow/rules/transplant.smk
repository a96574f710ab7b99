# Stage 4.2: bind the target to the registered reference once, then transfer every frame.
for _name, _ds in DATASETS.items():

    rule:
        name:
            f"bind_{_name}"
        input:
            registered=res(_name, "register", "reference.ply"),
            target=_ds.target,
        output:
            res(_name, "bind", "binding.npz"),
        log:
            log(_name, "bind", "binding"),
        benchmark:
            bench(_name, "bind", "binding")
        shell:
            "transplant bind --registered {input.registered} --target {input.target} --out {output} --log {log}"

    for _frames in tconfig.chunks(_ds.frames, CFG["transplant"]["frames_per_job"]):
        _chunk = chunk_name(_frames)

        rule:
            name:
                f"transplant_{_name}_{_chunk}"
            input:
                target=_ds.target,
                binding=res(_name, "bind", "binding.npz"),
                registered=res(_name, "register", "reference.ply"),
                frames=[res(_name, "retarget", f"{f}.ply") for f in _frames],
            output:
                [res(_name, "transplant", f"{f}.ply") for f in _frames],
            params:
                settings=params_json("transplant"),
                metrics=res(_name, "metrics", "transplant", f"{_chunk}.csv"),
                frames=" ".join(_frames),
            log:
                log(_name, "transplant", _chunk),
            benchmark:
                bench(_name, "transplant", _chunk)
            shell:
                "transplant transplant --target {input.target} --binding {input.binding}"
                " --registered {input.registered} --input {input.frames} --out {output}"
                " --frames {params.frames} --metrics {params.metrics} --params {params.settings} --log {log}"

# Stage 2: tracking (paper Sec. 2), a chain of jobs of K consecutive frames;
# an `animation:` dataset enters here with its frames checked and copied.
for _name, _ds in DATASETS.items():
    _previous = None
    for _frames in tconfig.chunks(_ds.frames, CFG["track"]["frames_per_job"], chained=_ds.kind != "animation"):
        _chunk = chunk_name(_frames)
        _outputs = [tracked(_name, f) for f in _frames]
        if _ds.kind == "animation":

            rule:
                name:
                    f"animation_{_name}_{_chunk}"
                input:
                    [_ds.input(f) for f in _frames] + [_ds.input(_ds.frames[0])],
                output:
                    _outputs,
                params:
                    frames=" ".join(_ds.input(f) for f in _frames),
                    first=_ds.input(_ds.frames[0]),
                log:
                    log(_name, "track", _chunk),
                benchmark:
                    bench(_name, "animation", _chunk)
                shell:
                    "transplant import-animation --frames {params.frames} --reference {params.first}"
                    " --out {output} --log {log}"

        else:

            rule:
                name:
                    f"track_{_name}_{_chunk}"
                input:
                    template=res(_name, "template.ply"),
                    hrbf=[res(_name, "hrbf", f"{f}.npz") for f in _frames],
                    previous=[_previous] if _previous else [],
                output:
                    _outputs,
                params:
                    settings=params_json("track"),
                    init=f"--init {_previous}" if _previous else "",
                    metrics=res(_name, "metrics", "track", f"{_chunk}.csv"),
                    frames=" ".join(_frames),
                log:
                    log(_name, "track", _chunk),
                benchmark:
                    bench(_name, "track", _chunk)
                threads: CHAIN_THREADS
                shell:
                    "transplant track --template {input.template} --hrbf {input.hrbf} {params.init}"
                    " --out {output} --frames {params.frames} --metrics {params.metrics}"
                    " --params {params.settings} --threads {threads} --log {log}"

        _previous = _outputs[-1]

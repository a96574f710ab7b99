# Stage 2: tracking (paper Sec. 2), a chain of jobs of consecutive frames: a
# chunk continues from the last two tracked frames and the tracking state
# (state.json: last energy, holes, the check's baseline) of the chunk before
# it, both in that chunk's output folder. An
# `animation:` dataset has no tracking: its frames are read where they are.


def _previous(w):
    """Name of the chunk before `w.chunk`, None for the first."""
    names = list(CHUNKS[w.dataset, "track"])
    i = names.index(w.chunk)
    return names[i - 1] if i else None


def previous_chunk(w):
    """The track directory of the chunk before `w.chunk` ([] for the first)."""
    prev = _previous(w)
    return [res(w.dataset, "track", prev)] if prev else []


def init_args(w):
    """``--init`` the previous chunk's last frame, ``--resume`` its tracking state and, when it has two
    frames, ``--before`` the one before it: the chunk then continues as one long job would."""
    prev = _previous(w)
    if not prev:
        return ""
    frames = CHUNKS[w.dataset, "track"][prev]
    args = [opt("--init", frame_file(w.dataset, "track", frames[-1])), opt("--resume", res(w.dataset, "track", prev, "state.json"))]
    if len(frames) >= 2:
        args.append(opt("--before", frame_file(w.dataset, "track", frames[-2])))
    return " ".join(args)


rule track:
    input:
        template="results/{dataset}/template.ply",
        hrbf=lambda w: chunk_dirs(w.dataset, "hrbf", frames_of(w, "track")),
        previous=previous_chunk,
        scans=lambda w: raw_inputs(w.dataset, frames_of(w, "track")),
    output:
        meshes=directory("results/{dataset}/track/{chunk}"),
        metrics="results/{dataset}/metrics/track/{chunk}.csv",
    params:
        hrbf=lambda w: opt("--hrbf", [frame_file(w.dataset, "hrbf", f) for f in frames_of(w, "track")]),
        meshes=lambda w: opt("--out", [frame_file(w.dataset, "track", f) for f in frames_of(w, "track")]),
        frames=lambda w: opt("--frames", frames_of(w, "track")),
        init=init_args,
        settings=params_json("track"),
    log:
        log("track"),
    benchmark:
        bench("track")
    threads: CHAIN_THREADS
    resources:
        mem_mb=mem_mb("track"),
        runtime=runtime("track"),
    shell:
        "{TRANSPLANT} track --template={input.template:q} {params.hrbf} {params.init}"
        " {params.meshes} {params.frames} --metrics={output.metrics:q} --state={output.meshes:q}/state.json"
        " --params={params.settings:q} --threads={threads} 2> {log:q}"

# Stage 4.1: deformation transfer of every frame onto a target's registered reference, one chunk of frames a job.


rule retarget:
    input:
        reference=lambda w: tracked_deps(w.dataset, [DATASETS[w.dataset].reference]),
        registered="results/{dataset}/{target}/register/reference.ply",
        # the registration's pre-alignment: the frame the animation is placed in (Sec. 4.1)
        frame="results/{dataset}/{target}/register/frame.json",
        frames=lambda w: tracked_deps(w.dataset, frames_of(w, "retarget")),
        raw=lambda w: [] if DATASETS[w.dataset].kind == "animation" else raw_inputs(w.dataset, frames_of(w, "retarget")),
    output:
        meshes=directory("results/{dataset}/{target}/retarget/{chunk}"),
        metrics="results/{dataset}/{target}/metrics/retarget/{chunk}.csv",
    params:
        reference=lambda w: tracked(w.dataset, DATASETS[w.dataset].reference),
        frames_in=lambda w: opt("--input", [tracked(w.dataset, f) for f in frames_of(w, "retarget")]),
        meshes=lambda w: opt("--out", [frame_file(w.dataset, "retarget", f, w.target) for f in frames_of(w, "retarget")]),
        frames=lambda w: opt("--frames", frames_of(w, "retarget")),
        settings=params_json("retarget"),
    log:
        log("retarget"),
    benchmark:
        bench("retarget")
    threads: 1
    resources:
        mem_mb=mem_mb("retarget"),
        runtime=runtime("retarget"),
    shell:
        "{TRANSPLANT} retarget --reference={params.reference:q} --registered={input.registered:q}"
        " --frame={input.frame:q} {params.frames_in} {params.meshes} {params.frames}"
        " --metrics={output.metrics:q} --params={params.settings:q} --threads={threads} 2> {log:q}"

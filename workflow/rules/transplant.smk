# Stage 4.2: bind the target to the registered reference once, then transfer every frame, one chunk a job.


rule bind:
    input:
        registered="results/{dataset}/register/reference.ply",
        target=lambda w: DATASETS[w.dataset].target,
    output:
        "results/{dataset}/bind/binding.npz",
    log:
        log("bind", "binding"),
    benchmark:
        bench("bind", "binding")
    threads: 1
    resources:
        mem_mb=mem_mb("bind"),
        runtime=runtime("bind"),
    shell:
        "{TRANSPLANT} bind --registered {input.registered:q} --target {input.target:q} --out {output:q}"
        " --threads {threads} 2> {log:q}"


rule transplant:
    input:
        target=lambda w: DATASETS[w.dataset].target,
        binding="results/{dataset}/bind/binding.npz",
        registered="results/{dataset}/register/reference.ply",
        frames=lambda w: chunk_dirs(w.dataset, "retarget", frames_of(w, "transplant")),
        raw=lambda w: raw_inputs(w.dataset, frames_of(w, "transplant")),
    output:
        meshes=directory("results/{dataset}/transplant/{chunk}"),
        metrics="results/{dataset}/metrics/transplant/{chunk}.csv",
    params:
        frames_in=lambda w: [frame_file(w.dataset, "retarget", f) for f in frames_of(w, "transplant")],
        meshes=lambda w: [frame_file(w.dataset, "transplant", f) for f in frames_of(w, "transplant")],
        frames=lambda w: frames_of(w, "transplant"),
        settings=params_json("transplant"),
    log:
        log("transplant"),
    benchmark:
        bench("transplant")
    threads: 1
    resources:
        mem_mb=mem_mb("transplant"),
        runtime=runtime("transplant"),
    shell:
        "{TRANSPLANT} transplant --target {input.target:q} --binding {input.binding:q}"
        " --registered {input.registered:q} --input {params.frames_in:q} --out {params.meshes:q}"
        " --frames {params.frames:q} --metrics {output.metrics:q} --params {params.settings:q}"
        " --threads {threads} 2> {log:q}"

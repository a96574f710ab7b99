# Stage 4.2: bind each target to its registered reference once, set up the transfer's system once, then
# transfer every frame, one chunk a job (each job reads the set-up instead of factorising the system again).


rule bind:
    input:
        registered="results/{dataset}/{target}/register/reference.ply",
        target=target_input,
    output:
        "results/{dataset}/{target}/bind/binding.npz",
    params:
        target_mesh=lambda w: target_of(w).mesh,
        mirror=mirror_arg,
    log:
        log("bind", "binding"),
    benchmark:
        bench("bind", "binding")
    threads: 1
    resources:
        mem_mb=mem_mb("bind"),
        runtime=runtime("bind"),
    shell:
        "{TRANSPLANT} bind --registered={input.registered:q} --target={params.target_mesh:q} {params.mirror}"
        " --out={output:q} --threads={threads} 2> {log:q}"


rule transfer_setup:
    input:
        target=target_input,
        binding="results/{dataset}/{target}/bind/binding.npz",
    output:
        "results/{dataset}/{target}/bind/transfer.npz",
    params:
        target_mesh=lambda w: target_of(w).mesh,
        mirror=mirror_arg,
    log:
        log("bind", "transfer"),
    benchmark:
        bench("bind", "transfer")
    threads: 1
    resources:
        mem_mb=mem_mb("transfer_setup"),
        runtime=runtime("transfer_setup"),
    shell:
        "{TRANSPLANT} transfer-setup --target={params.target_mesh:q} {params.mirror} --binding={input.binding:q}"
        " --out={output:q} --threads={threads} 2> {log:q}"


rule transplant:
    input:
        target=target_input,
        binding="results/{dataset}/{target}/bind/binding.npz",
        setup="results/{dataset}/{target}/bind/transfer.npz",
        registered="results/{dataset}/{target}/register/reference.ply",
        frames=lambda w: chunk_dirs(w.dataset, "retarget", frames_of(w, "transplant"), w.target),
        raw=lambda w: raw_inputs(w.dataset, frames_of(w, "transplant")),
    output:
        meshes=directory("results/{dataset}/{target}/transplant/{chunk}"),
        metrics="results/{dataset}/{target}/metrics/transplant/{chunk}.csv",
    params:
        target_mesh=lambda w: target_of(w).mesh,
        mirror=mirror_arg,
        frames_in=lambda w: opt("--input", [frame_file(w.dataset, "retarget", f, w.target) for f in frames_of(w, "transplant")]),
        meshes=lambda w: opt("--out", [frame_file(w.dataset, "transplant", f, w.target) for f in frames_of(w, "transplant")]),
        frames=lambda w: opt("--frames", frames_of(w, "transplant")),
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
        "{TRANSPLANT} transplant --target={params.target_mesh:q} {params.mirror} --binding={input.binding:q}"
        " --setup={input.setup:q} --registered={input.registered:q} {params.frames_in} {params.meshes}"
        " {params.frames} --metrics={output.metrics:q} --params={params.settings:q}"
        " --threads={threads} 2> {log:q}"

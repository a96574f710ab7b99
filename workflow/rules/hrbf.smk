# Stage 1: per-frame hierarchical Hermite RBF fit of f_P (paper Eq. 1), one chunk of frames a job;
# and each target's HRBF for its registration.


rule hrbf:
    input:
        scans=lambda w: scan_deps(w.dataset, frames_of(w, "hrbf")),
    output:
        fits=directory("results/{dataset}/hrbf/{chunk}"),
        metrics="results/{dataset}/metrics/hrbf/{chunk}.csv",
    params:
        scans=lambda w: opt("--scans", [scan_file(w.dataset, f) for f in frames_of(w, "hrbf")]),
        fits=lambda w: opt("--out", [frame_file(w.dataset, "hrbf", f) for f in frames_of(w, "hrbf")]),
        frames=lambda w: opt("--frames", frames_of(w, "hrbf")),
        settings=params_json("hrbf"),
    log:
        log("hrbf"),
    benchmark:
        bench("hrbf")
    threads: 1
    resources:
        mem_mb=mem_mb("hrbf"),
        runtime=runtime("hrbf"),
    shell:
        "{TRANSPLANT} hrbf {params.scans} {params.fits} {params.frames}"
        " --metrics={output.metrics:q} --params={params.settings:q} --threads={threads} 2> {log:q}"


rule hrbf_target:
    input:
        target=target_input,
    output:
        "results/{dataset}/{target}/hrbf/target.npz",
    params:
        target_mesh=lambda w: target_of(w).mesh,
        mirror=mirror_arg,
        settings=params_json("hrbf"),
    log:
        log("hrbf_target", "target"),
    benchmark:
        bench("hrbf_target", "target")
    threads: CHAIN_THREADS
    resources:
        mem_mb=mem_mb("hrbf_target"),
        runtime=runtime("hrbf_target"),
    shell:
        "{TRANSPLANT} hrbf --mesh={params.target_mesh:q} {params.mirror} --out={output:q} --params={params.settings:q}"
        " --threads={threads} 2> {log:q}"

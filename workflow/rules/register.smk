# Stage 3: robust deformable registration of the reference frame onto the target (paper Sec. 3).


rule register:
    input:
        source=lambda w: tracked_deps(w.dataset, [DATASETS[w.dataset].reference]),
        target=lambda w: DATASETS[w.dataset].target,
        target_hrbf="results/{dataset}/hrbf/target.npz",
    output:
        mesh="results/{dataset}/register/reference.ply",
        metrics="results/{dataset}/metrics/register.json",
    params:
        source=lambda w: tracked(w.dataset, DATASETS[w.dataset].reference),
        settings=lambda w: params_json("register", target_transform=DATASETS[w.dataset].transform),
    log:
        log("register", "reference"),
    benchmark:
        bench("register", "reference")
    threads: CHAIN_THREADS
    resources:
        mem_mb=mem_mb("register"),
        runtime=runtime("register"),
    shell:
        "{TRANSPLANT} register --source {params.source:q} --target {input.target:q}"
        " --target-hrbf {input.target_hrbf:q} --out {output.mesh:q} --metrics {output.metrics:q}"
        " --params {params.settings:q} --threads {threads} 2> {log:q}"

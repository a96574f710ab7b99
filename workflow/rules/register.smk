# Stage 3: robust deformable registration of the reference frame onto each target (paper Sec. 3).


rule register:
    input:
        source=lambda w: tracked_deps(w.dataset, [DATASETS[w.dataset].reference]),
        target=target_input,
        target_hrbf="results/{dataset}/{target}/hrbf/target.npz",
    output:
        mesh="results/{dataset}/{target}/register/reference.ply",
        # the state the retargeting takes over (metrics files are for the report only)
        frame="results/{dataset}/{target}/register/frame.json",
        metrics="results/{dataset}/{target}/metrics/register.json",
    params:
        target_mesh=lambda w: target_of(w).mesh,
        source=lambda w: tracked(w.dataset, DATASETS[w.dataset].reference),
        mirror=mirror_arg,
        settings=lambda w: params_json("register", target_transform=target_transform(w), landmarks=target_of(w).landmarks),
    log:
        log("register", "reference"),
    benchmark:
        bench("register", "reference")
    threads: CHAIN_THREADS
    resources:
        mem_mb=mem_mb("register"),
        runtime=runtime("register"),
    shell:
        "{TRANSPLANT} register --source={params.source:q} --target={params.target_mesh:q} {params.mirror}"
        " --target-hrbf={input.target_hrbf:q} --out={output.mesh:q} --metrics={output.metrics:q}"
        " --frame={output.frame:q}"
        " --params={params.settings:q} --threads={threads} 2> {log:q}"

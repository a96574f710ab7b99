# Template mesh: given (validated) or reconstructed from the first scan.


rule template:
    input:
        scan=lambda w: scan_deps(w.dataset, DATASETS[w.dataset].frames[:1]),
        given=lambda w: template_inputs(w.dataset),
    output:
        "results/{dataset}/template.ply",
    wildcard_constraints:
        dataset=_alternatives(names_of({"scans", "demo"})),
    params:
        scan=lambda w: opt("--scan", scan_file(w.dataset, DATASETS[w.dataset].frames[0])),
        given=lambda w: opt("--given", DATASETS[w.dataset].template) if DATASETS[w.dataset].template else "",
        settings=params_json("template"),
        normals_k=CFG["hrbf"]["normals_k"],
    log:
        log("template", "template"),
    benchmark:
        bench("template", "template")
    threads: 1
    resources:
        mem_mb=mem_mb("template"),
        runtime=runtime("template"),
    shell:
        "{TRANSPLANT} template {params.scan} {params.given} --normals-k={params.normals_k} --out={output:q}"
        " --params={params.settings:q} --threads={threads} 2> {log:q}"

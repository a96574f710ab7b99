# The embedded demo: procedural animation, virtual range scans and its targets, with ground truth.


rule demo_data:
    output:
        scans=directory("results/{dataset}/data/scans"),
        truth=directory("results/{dataset}/data/truth"),
        target_truth=directory("results/{dataset}/data/target_truth"),
        target="results/{dataset}/data/target.ply",
        template_true="results/{dataset}/data/template_true.ply",
        meta="results/{dataset}/data/meta.json",
        correspondence="results/{dataset}/data/correspondence.ply",
        # extra targets (demo.extra_targets): targets/{name}/ with target.ply, target_truth/, correspondence.ply
        extra=directory("results/{dataset}/data/targets"),
        # demo.capture: depth: cam{k}/{frame}.png and cameras.json (empty otherwise)
        depth=directory("results/{dataset}/data/depth"),
    wildcard_constraints:
        dataset=_alternatives(names_of({"demo"})),
    params:
        out=lambda w: DATASETS[w.dataset].demo_dir,
        settings=lambda w: json.dumps(
            {**DATASETS[w.dataset].demo, "reference_frame": DATASETS[w.dataset].frames.index(DATASETS[w.dataset].reference)}
        ),
    log:
        log("demo", "data"),
    benchmark:
        bench("demo", "data")
    threads: 1
    resources:
        mem_mb=mem_mb("demo"),
        runtime=runtime("demo"),
    shell:
        "{TRANSPLANT} demo-data --out={params.out:q} --params={params.settings:q} --threads={threads} 2> {log:q}"
        " && mkdir -p {output.depth:q}"

# Animation files for other programs (transplant.export.animation): for every target, its rest mesh and transplanted
# frames; for the reconstructed source (`source`), the template (or the animation's reference frame) and the
# tracked frames. One job each, into results/{dataset}/export/{target}/.


def export_rest(w):
    return source_mesh(w.dataset) if w.target == "source" else target_of(w).mesh


def export_frames(w):
    d = DATASETS[w.dataset]
    if w.target == "source":
        return [tracked(w.dataset, f) for f in d.frames]
    return [frame_file(w.dataset, "transplant", f, w.target) for f in d.frames]


def export_deps(w):
    d = DATASETS[w.dataset]
    if w.target == "source":
        return tracked_deps(w.dataset, d.frames)
    return [*target_input(w), *chunk_dirs(w.dataset, "transplant", d.frames, w.target)]


def export_args():
    """The export settings as the module CLI's options."""
    e = CFG["export"]
    args = [opt("--fps", e["fps"]), opt("--up-axis", e["up_axis"]), opt("--meters-per-unit", e["meters_per_unit"]),
            opt("--start-frame", e["start_frame"]), opt("--pca-components", e["pca_components"]),
            # (the formats are the schema's names; the option is one list with a default)
            "--formats " + " ".join(shlex.quote(f) for f in e["formats"])]
    if e["pca_rms_tolerance"] is not None:
        args.append(opt("--pca-rms-tolerance", e["pca_rms_tolerance"]))
    return " ".join(args)


def export_dirs(ds):
    return [res(ds, "export", t) for t in ["source", *DATASETS[ds].targets]]


rule export:
    input:
        rest=lambda w: [] if w.target != "source" else source_deps(w.dataset),
        frames=export_deps,
    output:
        directory("results/{dataset}/export/{target}"),
    wildcard_constraints:
        target=_alternatives(["source", *(t for ds in DATASETS.values() for t in ds.targets)]),
    params:
        rest=lambda w: opt("--rest", export_rest(w)),
        frames=lambda w: opt("--frames", export_frames(w)),
        settings=export_args(),
    log:
        "logs/{dataset}/export/{target}.log",
    benchmark:
        "benchmarks/{dataset}/export/{target}.tsv"
    threads: 1
    resources:
        mem_mb=mem_mb("export"),
        runtime=runtime("export"),
    shell:
        "{TRANSPLANT} export {params.rest} {params.frames} --out-dir={output:q}"
        " {params.settings} 2> {log:q}"

# The capture stage: a dataset's frames brought into the pipeline's frame, one hrbf chunk of frames a job.
# Runs only for a dataset that needs it (`Dataset.converted`): depth images (`depth:`, or the demo's
# `demo.capture: depth`) fused into one scan per frame, and `crop`, `unit` and `up_axis` applied
# (transplant.io.capture.convert). The hrbf and template jobs and the report then read its scans
# (`scan_file`); other datasets' jobs read their scan files where they are.


def capture_source(w):
    """The capture job's input options: `--depth-images` and `--cameras` of a depth capture, else `--scans`."""
    d, frames = DATASETS[w.dataset], frames_of(w, "capture")
    if d.depth is not None:
        return f"{opt('--depth-images', d.depth['images'])} {opt('--cameras', d.depth['cameras'])} {opt('--frames', frames)}"
    return f"{opt('--scans', [d.input(f) for f in frames])} {opt('--frames', frames)}"


def capture_settings(w):
    """The dataset's `crop`, `unit` and `up_axis`, and the pipeline's frame they convert into (the export's up axis and unit)."""
    return json.dumps({**DATASETS[w.dataset].capture, "to_up_axis": CFG["export"]["up_axis"],
                       "meters_per_unit": CFG["export"]["meters_per_unit"]})


rule capture:
    input:
        raw=lambda w: raw_inputs(w.dataset, frames_of(w, "capture")),
    output:
        scans=directory("results/{dataset}/capture/{chunk}"),
        metrics="results/{dataset}/metrics/capture/{chunk}.csv",
    wildcard_constraints:
        dataset=_alternatives(n for n, d in DATASETS.items() if d.converted),
    params:
        source=capture_source,
        out=lambda w: opt("--out", [frame_file(w.dataset, "capture", f) for f in frames_of(w, "capture")]),
        settings=capture_settings,
    log:
        log("capture"),
    benchmark:
        bench("capture")
    threads: 1
    resources:
        mem_mb=mem_mb("capture"),
        runtime=runtime("capture"),
    shell:
        "{TRANSPLANT} capture {params.source} {params.out} --metrics={output.metrics:q} --params={params.settings:q}"
        " --threads={threads} 2> {log:q}"

"""The whole pipeline in one call: a tiny synthetic capture (the demo's virtual scanner) onto its target.

    .venv/bin/python examples/run_demo.py [OUT_DIR] [--depth]

writes three frames of range scans (or, with ``--depth``, 16-bit depth
images with their cameras file) and a target into OUT_DIR/data, then
``transplant.run`` runs the workflow in OUT_DIR and prints where the
exports, the report and Table 1 are.
"""

import sys
from pathlib import Path

from transplant.demo.animation import write_demo_dataset
from transplant.cli.run import RunResult, run  # also transplant.run and transplant.RunResult
from transplant.settings import DemoSettings


def main(out_dir: str = "run-demo", depth: bool = False) -> RunResult:
    out = Path(out_dir)
    write_demo_dataset(out / "data", settings=DemoSettings(n_frames=3, source_vertices=800, target_factor=1.0,
                                                           capture="depth" if depth else "points"))
    scans = out / "data" / ("depth/{camera}/{frame}.png" if depth else "scans")
    result = run(
        scans, out / "data" / "target.ply", out,
        cameras=out / "data" / "depth" / "cameras.json" if depth else None,
        config={"template": {"target_vertices": 800}, "export": {"formats": ["obj", "pc2", "glb"]}},
    )
    for line in result.lines():
        print(line)
    return result


if __name__ == "__main__":
    args = [a for a in sys.argv[1:] if a != "--depth"]
    main(*args[:1], depth="--depth" in sys.argv[1:])

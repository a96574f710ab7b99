"""Compare the transplanted frames of two workflow runs, frame by frame.

Usage: python scripts/compare_runs.py RUN_A RUN_B [DATASET [TARGET]]

Each RUN is a directory the workflow ran in. Frames are found under
results/{dataset}/{target}/transplant/ (TARGET, or the dataset's first
target in name order when not given) or, for runs from before the target
level, results/{dataset}/transplant/; in either layout (one file per frame,
or one directory per chunk of frames). Prints the number of frames, how many are
byte-identical, and the largest vertex difference; exits 1 when the runs
differ in their frames or in any vertex.
"""

import filecmp
import sys
from pathlib import Path

import numpy as np

from transplant.io.meshio import read_mesh


def frames(run: Path, dataset: str, target: str | None = None) -> dict[str, Path]:
    root = run / "results" / dataset / "transplant"
    if not root.is_dir():
        targets = sorted(p.parent.name for p in (run / "results" / dataset).glob("*/transplant"))
        if not targets:
            return {}
        root = run / "results" / dataset / (target if target else targets[0]) / "transplant"
    return {p.stem: p for p in list(root.glob("*.ply")) + list(root.glob("*/*.ply"))}


def main(argv: list[str]) -> int:
    a, b = Path(argv[0]), Path(argv[1])
    dataset = argv[2] if len(argv) > 2 else "demo"
    target = argv[3] if len(argv) > 3 else None
    fa, fb = frames(a, dataset, target), frames(b, dataset, target)
    if set(fa) != set(fb) or not fa:
        print(f"frames differ: {len(fa)} in {a}, {len(fb)} in {b}")
        return 1
    same, worst = 0, 0.0
    for name in sorted(fa):
        ma, mb = read_mesh(fa[name]), read_mesh(fb[name])
        if ma.V.shape != mb.V.shape or not np.array_equal(ma.F, mb.F):
            print(f"frame {name}: other connectivity")
            return 1
        worst = max(worst, float(np.abs(ma.V - mb.V).max()))
        same += filecmp.cmp(fa[name], fb[name], shallow=False)
    print(f"{len(fa)} frames; byte-identical: {same}; largest vertex difference: {worst:.3g}")
    return 0 if worst == 0 else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

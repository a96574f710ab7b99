"""Run every benchmark script in bench/ and collect their output in bench/out/.

Usage: ``python bench/run_all.py [--quick]``. Each script prints its own
table; the combined log is written to ``bench/out/bench.log``.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def main() -> int:
    extra = sys.argv[1:]
    out = HERE / "out"
    out.mkdir(exist_ok=True)
    failed = []
    with open(out / "bench.log", "w") as log:
        for script in sorted(HERE.glob("bench_*.py")):
            t = time.perf_counter()
            header = f"=== {script.name} {' '.join(extra)}"
            print(header, flush=True)
            log.write(header + "\n")
            proc = subprocess.run([sys.executable, str(script), *extra], capture_output=True, text=True)
            text = proc.stdout + (proc.stderr if proc.returncode else "")
            print(text, flush=True)
            log.write(text + f"--- {script.name}: exit {proc.returncode}, {time.perf_counter() - t:.1f} s\n\n")
            if proc.returncode:
                failed.append(script.name)
    if failed:
        print("failed:", ", ".join(failed))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())

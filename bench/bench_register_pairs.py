"""Benchmark: cross-subject registration of real bodies (faust-dev), accuracy and job time against nricp_sumner.

Every subject onto every other of ``../shared/data/faust-dev`` in the poses
``--poses`` (default 0, 4 and 8; 5 x 4 x 3 = 60 pairs): the source is body
``10 s + p`` on the shared 6890-vertex connectivity, the target the
independent 10000-vertex remeshing of body ``10 t + p``, whose first 6890
vertices are the source connectivity's vertices of that body (ground
truth). No ``target_transform`` and no landmarks: the automatic
pre-alignment runs, as in a ``register`` job with the default config.

**Accuracy** (deterministic): :func:`transplant.registration.register.register` with the
shipped defaults (``RegisterSettings`` of an empty ``register:`` section)
and the target HRBF fitted with the shipped ``hrbf`` settings, the code path
of the ``register`` and ``hrbf_target`` jobs. Scored per pair: mean and 95th
percentile of ``|V_i - V_T,i|`` over the 6890 source vertices, in % of the
target's bounding-box diagonal.

**Job time** (``--timing K``: the first ``K`` pairs of the list): the two
processes as the rules run them, ``python -m transplant.cli hrbf --mesh ...``
then ``python -m transplant.cli register ...`` on PLY files (binary, in the
layout :func:`transplant.io.meshio.write_mesh` writes), wall time of
each process from start to exit (what the workflow's benchmark files
record), against a fresh process running
``trimesh.registration.nricp_sumner`` on the same pair (the source in the
placement our pre-alignment found; nricp has no pre-alignment of its own),
its wall time and the time of the call alone. Runs alternate between the
methods so machine load affects both alike; medians over ``--runs``. The
load average is printed with every timing.

Writes ``bench/out/register_pairs.md`` (``--out``).

Usage::

    python bench/bench_register_pairs.py                      # 60 pairs, no timing
    python bench/bench_register_pairs.py --pairs 12           # an even spread of 12 of them
    python bench/bench_register_pairs.py --pairs 0 --timing 4 --runs 3
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "faust-dev" / "faust-dev.npz"
OUT = Path(__file__).resolve().parent / "out" / "register_pairs.md"

_NRICP = """
import sys, time, json, numpy as np, trimesh
from trimesh.registration import nricp_sumner
a = np.load(sys.argv[1])
t = time.perf_counter()
V = np.asarray(nricp_sumner(trimesh.Trimesh(a["Vs"], a["Fs"], process=False), trimesh.Trimesh(a["Vt"], a["Ft"], process=False)))
dt = time.perf_counter() - t
np.save(sys.argv[2], V)
print(json.dumps({"call": dt}))
"""


def load(path: Path = DATA):
    """Source bodies (50, 6890, 3), their faces, and a function body -> remeshed (V, F)."""
    d = np.load(path)
    V, F = d["vertices"].astype(np.float64), d["faces"].astype(np.int64)
    o, q = d["remeshed_vertex_offsets"], d["remeshed_face_offsets"]
    RV, RF = d["remeshed_vertices"], d["remeshed_faces"]

    def target(k: int):
        return RV[o[k] : o[k + 1]].astype(np.float64), RF[q[k] : q[k + 1]].astype(np.int64)

    return V, F, target


def pair_list(poses, n: int | None):
    """``(s, t, p)`` for every ordered subject pair and pose; ``n`` of them evenly spread over the list."""
    pairs = [(s, t, p) for p in poses for s, t in itertools.permutations(range(5), 2)]
    if n is not None and n < len(pairs):
        pairs = [pairs[i] for i in np.unique(np.linspace(0, len(pairs) - 1, n).round().astype(int))] if n > 0 else []
    return pairs


def errors(V: np.ndarray, truth: np.ndarray, diag: float) -> np.ndarray:
    """Per-vertex correspondence error (n,) in % of ``diag``."""
    return 100.0 * np.linalg.norm(V - truth, axis=1) / diag


def accuracy(pairs, V, F, target, overrides: dict | None = None):
    """Register every pair in-process with the shipped defaults; rows of per-pair figures."""
    from transplant.implicit.hrbf import HRBF
    from transplant.geometry.mesh import bbox_diagonal, vertex_normals
    from transplant.registration.register import register
    from transplant.settings import for_stage

    rows = []
    for s, t, p in pairs:
        Vt, Ft = target(10 * t + p)
        sdf = HRBF.fit(Vt, vertex_normals(Vt, Ft), settings=for_stage("hrbf", {}))
        t0 = time.perf_counter()
        r = register(V[10 * s + p], F, Vt, Ft, target_sdf=sdf, settings=for_stage("register", dict(overrides or {})))
        dt = time.perf_counter() - t0
        e = errors(r.V, Vt[: V.shape[1]], bbox_diagonal(Vt))
        rows.append(dict(s=s, t=t, p=p, mean=float(e.mean()), p95=float(np.percentile(e, 95)), max=float(e.max()),
                         steps=len(r.metrics["steps"]), seconds=dt, e=e))
        print(f"{s}->{t} pose {p}: mean {rows[-1]['mean']:.2f}% p95 {rows[-1]['p95']:.2f}% "
              f"({rows[-1]['steps']} coarse steps, {dt:.1f} s, load {os.getloadavg()[0]:.1f})", flush=True)
    return rows


def _run(cmd) -> float:
    t = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    return time.perf_counter() - t


def timing(pairs, V, F, target, runs: int, work: Path, threads: int = 2):
    """Wall times of the two job processes and of an nricp_sumner process per pair (medians over ``runs``)."""
    from transplant.io.meshio import write_mesh
    from transplant.geometry.mesh import bbox_diagonal
    from transplant.geometry.rigid import apply_transform

    py = sys.executable
    rows = []
    for s, t, p in pairs:
        Vs, (Vt, Ft) = V[10 * s + p], target(10 * t + p)
        d = work / f"{s}_{t}_{p}"
        d.mkdir(parents=True, exist_ok=True)
        write_mesh(str(d / "source.ply"), Vs, F)
        write_mesh(str(d / "target.ply"), Vt, Ft)
        hrbf = [py, "-m", "transplant.cli", "hrbf", f"--mesh={d / 'target.ply'}", f"--out={d / 'target.npz'}",
                "--params={}", f"--threads={threads}"]
        reg = [py, "-m", "transplant.cli", "register", f"--source={d / 'source.ply'}", f"--target={d / 'target.ply'}",
               f"--target-hrbf={d / 'target.npz'}", f"--out={d / 'registered.ply'}", f"--metrics={d / 'register.json'}",
               "--params={}", f"--threads={threads}"]
        th, tr, tn, tc, loads = [], [], [], [], []
        for _ in range(runs):
            loads.append(os.getloadavg()[0])
            th.append(_run(hrbf))
            tr.append(_run(reg))
            T = np.asarray(json.load(open(d / "register.json"))["prealign"]["transform"])
            np.savez(d / "nricp_in.npz", Vs=apply_transform(T, Vs), Fs=F, Vt=Vt, Ft=Ft)
            t0 = time.perf_counter()
            out = subprocess.run([py, "-c", _NRICP, str(d / "nricp_in.npz"), str(d / "nricp.npy")], check=True,
                                 capture_output=True, text=True)
            tn.append(time.perf_counter() - t0)
            tc.append(json.loads(out.stdout.strip().splitlines()[-1])["call"])
        from transplant.io.meshio import read_mesh

        diag = bbox_diagonal(Vt)
        e_ours = errors(read_mesh(str(d / "registered.ply")).V, Vt[: len(Vs)], diag)
        e_n = errors(np.load(d / "nricp.npy"), Vt[: len(Vs)], diag)
        row = dict(s=s, t=t, p=p, hrbf=float(np.median(th)), register=float(np.median(tr)),
                   ours=float(np.median(np.add(th, tr))), nricp=float(np.median(tn)), nricp_call=float(np.median(tc)),
                   ratio=float(np.median(np.divide(tn, np.add(th, tr)))), ratio_call=float(np.median(np.divide(tc, np.add(th, tr)))),
                   load=f"{min(loads):.1f}-{max(loads):.1f}", ours_err=(float(e_ours.mean()), float(np.percentile(e_ours, 95))),
                   nricp_err=(float(e_n.mean()), float(np.percentile(e_n, 95))))
        rows.append(row)
        print(f"{s}->{t} pose {p}: hrbf {row['hrbf']:.2f} s + register {row['register']:.2f} s = {row['ours']:.2f} s; "
              f"nricp process {row['nricp']:.2f} s (call {row['nricp_call']:.2f} s): {row['ratio']:.2f}x "
              f"({row['ratio_call']:.2f}x against the call), load {row['load']}", flush=True)
    return rows


def report(acc, tim, args) -> str:
    lines = ["# Cross-subject registration of faust-dev bodies (bench/bench_register_pairs.py)", ""]
    cmd = " ".join(["python bench/bench_register_pairs.py"] + (sys.argv[1:] if sys.argv[1:] else []))
    lines += [f"Command: `{cmd}`. Source: body 10 s + p (6890 vertices); target: the 10000-vertex remeshing of body 10 t + p; "
              "error: distance to the true point in % of the target's bounding-box diagonal. Shipped defaults, no "
              "`target_transform`, no landmarks.", ""]
    if acc:
        means = np.array([r["mean"] for r in acc])
        allv = np.concatenate([r["e"] for r in acc])
        worst = acc[int(np.argmax(means))]
        lines += [f"{len(acc)} pairs (poses {', '.join(map(str, sorted({r['p'] for r in acc})))}): overall mean **{allv.mean():.2f}%**, "
                  f"95th percentile over all vertices **{np.percentile(allv, 95):.2f}%**, largest pair 95th percentile "
                  f"{max(r['p95'] for r in acc):.2f}%; pairs with mean > 1.0%: {int((means > 1.0).sum())}; worst pair "
                  f"**{worst['s']} -> {worst['t']} pose {worst['p']}: {worst['mean']:.2f}% / {worst['p95']:.2f}%**; "
                  f"coarse steps median {int(np.median([r['steps'] for r in acc]))}.", ""]
        lines += ["| source -> target | pose | mean % | p95 % | max % | coarse steps |", "|---|---|---|---|---|---|"]
        lines += [f"| {r['s']} -> {r['t']} | {r['p']} | {r['mean']:.2f} | {r['p95']:.2f} | {r['max']:.1f} | {r['steps']} |" for r in acc]
        lines.append("")
    if tim:
        ratios = [r["ratio"] for r in tim]
        lines += [f"Job time, {len(tim)} pairs, medians of {args.runs} runs per pair (wall time of each process, start to exit):"
                  f" ours = `transplant.cli hrbf --mesh` + `transplant.cli register`; nricp = a process running "
                  f"`nricp_sumner` from our pre-alignment. Speed-up median {np.median(ratios):.2f}x, smallest {min(ratios):.2f}x "
                  f"(against nricp's call alone: smallest {min(r['ratio_call'] for r in tim):.2f}x).", ""]
        lines += ["| pair | load | hrbf s | register s | ours s | nricp process s | nricp call s | speed-up | ours mean / p95 % | nricp mean / p95 % |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        lines += [f"| {r['s']} -> {r['t']} pose {r['p']} | {r['load']} | {r['hrbf']:.2f} | {r['register']:.2f} | {r['ours']:.2f} | "
                  f"{r['nricp']:.2f} | {r['nricp_call']:.2f} | {r['ratio']:.2f}x | {r['ours_err'][0]:.2f} / {r['ours_err'][1]:.2f} | "
                  f"{r['nricp_err'][0]:.2f} / {r['nricp_err'][1]:.2f} |" for r in tim]
        lines.append("")
    return "\n".join(lines)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=None, help="an even spread of N of the pairs (default: all; 0: none)")
    ap.add_argument("--poses", type=int, nargs="+", default=[0, 4, 8])
    ap.add_argument("--timing", type=int, default=0, help="time the job processes on the first K pairs of the full list")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2, help="--threads of the job processes (the workflow's CHAIN_THREADS on 2 cores)")
    ap.add_argument("--params", default="{}", help="register settings over the defaults (JSON; accuracy runs only)")
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)
    V, F, target = load()
    print(f"load average {os.getloadavg()[0]:.1f}", flush=True)
    acc = accuracy(pair_list(args.poses, args.pairs), V, F, target, json.loads(args.params))
    tim = []
    if args.timing:
        with tempfile.TemporaryDirectory() as work:
            tim = timing(pair_list(args.poses, None)[: args.timing], V, F, target, args.runs, Path(work), args.threads)
    text = report(acc, tim, args)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()

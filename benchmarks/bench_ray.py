"""Sweep scaling: the same runs on a local Ray cluster and on the local process pool, 1 and 2
workers.

The runs: ``--runs`` (8; ``--quick``: 4) differential-drive ``me_trpo`` runs at the smoke
profile with ``--outer`` outer iterations instead of 2 (seeds 0, 1, ...). With 8 (the default)
a run takes ~4 s in a warm Ray worker and ~7 s in a pool process (which spawns and imports
afresh for every run), so the start of the second worker weighs on the 2-worker time; ``--outer
24`` (~12 s a run) shows the scaling of longer runs, closer to a real sweep's minutes.

* Ray: each measurement is a fresh driver process that starts its own local cluster with
  ``ray.init(num_cpus=N)`` (token authentication on: ``RAY_AUTH_MODE=token``, Ray generates
  the token; ``HOME`` is a temporary folder so no user token is read or written) and runs
  ``sweep(configs, backend="ray")``: one Ray task of 1 CPU per run. Only the sweep is timed;
  the cluster start is reported beside it. ``ray.shutdown()`` ends the cluster the driver
  started (no ``ray stop``, which would end every Ray process on the machine).
* pool: ``sweep(configs, backend="pool", workers=N)`` in a fresh process.

Scaling efficiency = time(1 worker) / (2 x time(2 workers)); the goal is >= 0.8 on a 2-core
machine (it cannot be reached while other work keeps the cores busy).

Run: ``python -m benchmarks --only ray`` or ``python -m benchmarks.bench_ray [--runs 8]``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
OUTER = 8  #: outer iterations per run, unless --outer says otherwise


def configs(runs: int, outer: int = OUTER):
    from rombrl_lite.config import ExperimentConfig

    out = []
    for seed in range(runs):
        cfg = ExperimentConfig("diff_drive", "me_trpo", "smoke", seed=seed)
        cfg.budget.outer = outer
        out.append(cfg)
    return out


def measure(backend: str, workers: int, runs: int, outer: int = OUTER) -> dict:
    """One timed sweep in this process (call in a fresh one)."""
    from rombrl_lite.sweep import sweep

    cfgs = configs(runs, outer)
    with tempfile.TemporaryDirectory(prefix="rb", dir="/tmp") as tmp:
        os.chdir(tmp)  # MuJoCo's log, Ray's session files
        start_cluster = 0.0
        if backend == "ray":
            import ray

            t0 = time.perf_counter()
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False,
                     _temp_dir=f"{tmp}/ray")
            start_cluster = time.perf_counter() - t0
        t0 = time.perf_counter()
        sweep(cfgs, f"{tmp}/results", backend=backend,
              workers=workers if backend == "pool" else None, progress=False)
        seconds = time.perf_counter() - t0
        if backend == "ray":
            ray.shutdown()
    return {"backend": backend, "workers": workers, "runs": runs, "seconds": seconds,
            "cluster_start": start_cluster}


def _fresh(backend: str, workers: int, runs: int, outer: int) -> dict:
    home = tempfile.mkdtemp(prefix="rbhome", dir="/tmp")
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_AUTH_TOKEN")}
    env |= {"HOME": home, "RAY_AUTH_MODE": "token", "RAY_USAGE_STATS_ENABLED": "0"}
    try:
        done = subprocess.run([sys.executable, "-m", "benchmarks.bench_ray", "--measure",
                               backend, str(workers), "--runs", str(runs),
                               "--outer", str(outer)], env=env, cwd=ROOT,
                              capture_output=True, text=True, timeout=1800)
    finally:
        shutil.rmtree(home, ignore_errors=True)
    if done.returncode != 0:
        raise RuntimeError(f"{backend} x{workers} failed:\n{done.stderr[-3000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def run(quick: bool = False, runs: int | None = None, outer: int = OUTER
        ) -> dict[str, str]:
    from .common import header

    runs = runs or (4 if quick else 8)
    header(f"sweep scaling, {runs} runs of {outer} outer iterations, Ray and pool "
           "(benchmarks/bench_ray.py)")
    results = {}
    for backend in ("pool", "ray"):
        for workers in (1, 2):
            r = _fresh(backend, workers, runs, outer)
            results[backend, workers] = r
            extra = f", cluster start {r['cluster_start']:.1f} s" if backend == "ray" else ""
            print(f"[ray] {backend:4s} {workers} worker(s): {r['seconds']:6.1f} s for {runs} runs"
                  f"{extra}", flush=True)
    headline = {}
    for backend in ("pool", "ray"):
        one, two = results[backend, 1]["seconds"], results[backend, 2]["seconds"]
        eff = one / (2 * two)
        print(f"    {backend}: scaling efficiency 1 -> 2 workers = {one:.1f} / (2 x {two:.1f}) "
              f"= {eff:.2f}")
        headline[f"sweep scaling efficiency, {backend}"] = (
            f"{eff:.2f} ({one:.0f} s on 1 worker, {two:.0f} s on 2, {runs} runs x {outer} "
            "iterations)")
    return headline


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=None)
    parser.add_argument("--outer", type=int, default=OUTER, help="outer iterations per run")
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--measure", nargs=2, metavar=("BACKEND", "WORKERS"),
                        help="time one sweep in this process")
    args = parser.parse_args()
    if args.measure:
        backend, workers = args.measure[0], int(args.measure[1])
        print(json.dumps(measure(backend, workers, args.runs or 8, args.outer)))
    else:
        for key, value in run(args.quick, args.runs, args.outer).items():
            print(f"{key}: {value}")

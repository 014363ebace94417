"""``python -m benchmarks``: every benchmark, then every headline ratio in one table.

Parts (``--list``): iteration (one real paper-scale outer iteration, phase by phase, against the
machine's bounds, 1 and 2 workers), sghmc (SGHMC vs Adam step, 1 and 2 threads), fit (one paper
fit, Hopper, 2 threads, float32 and bf16, with its time breakdown), posterior (float32 vs bf16
posterior, Hopper and toy), rollout (simulate vs the bare stacked forward, float32 and bf16, and
the memory bandwidth), forward (stacked forward throughput), ray (sweep scaling on Ray and the
pool), memory (peak RSS of a paper-scale Ant run and a quick worker), trpo (one TRPO update vs
sb3-contrib). ``--only``/``--skip`` select parts, ``--quick`` shortens each (a few minutes in all,
against roughly half an hour). Run one benchmark at a time on a shared machine: the
ratios are measured within one run, interleaved, but the absolute numbers move with the load.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

from .common import machine


def _trpo(quick: bool) -> dict[str, str]:
    import sys

    from . import bench_trpo
    from .common import header

    header("TRPO update vs sb3-contrib (benchmarks/bench_trpo.py)")
    argv, sys.argv = sys.argv, [sys.argv[0], "--repeats", "2" if quick else "5"]
    try:
        bench_trpo.main()
    finally:
        sys.argv = argv
    return {}


def parts() -> dict[str, Callable[[bool], dict[str, str]]]:
    from . import (
        bench_dynamics,
        bench_fit,
        bench_iteration,
        bench_memory,
        bench_posterior,
        bench_ray,
        bench_simulate,
    )

    return {"iteration": bench_iteration.run, "sghmc": bench_dynamics.run, "fit": bench_fit.run,
            "posterior": bench_posterior.run,
            "rollout": bench_simulate.run, "forward": bench_dynamics.run_forward,
            "ray": bench_ray.run, "memory": bench_memory.run, "trpo": _trpo}


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__)
    parser.add_argument("--only", nargs="+", metavar="PART", help="run these parts only")
    parser.add_argument("--skip", nargs="+", metavar="PART", default=[], help="skip these parts")
    parser.add_argument("--quick", action="store_true", help="shorter runs of every part")
    parser.add_argument("--list", action="store_true", help="name the parts and stop")
    args = parser.parse_args()
    available = parts()
    if args.list:
        print(" ".join(available))
        return
    chosen = args.only or list(available)
    unknown = sorted(set(chosen + args.skip) - set(available))
    if unknown:
        parser.error(f"unknown part(s) {unknown}; choose from {', '.join(available)}")
    print(f"python -m benchmarks{' --quick' if args.quick else ''}: {machine()}")
    headline: dict[str, str] = {}
    start = time.perf_counter()
    for name in chosen:
        if name not in args.skip:
            headline |= available[name](args.quick)
    print(f"\n== headline figures ({time.perf_counter() - start:.0f} s) ==")
    width = max((len(k) for k in headline), default=0)
    for key, value in headline.items():
        print(f"  {key:{width}s}  {value}")


if __name__ == "__main__":
    main()

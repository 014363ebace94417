"""One real paper-scale outer iteration, phase by phase, against the machine's own limits.

``python -m benchmarks --only iteration`` (or ``python -m benchmarks.bench_iteration``) builds
``ExperimentConfig(task, "online_bnn_mlp", "paper")`` with :func:`rombrl_lite.experiment.
make_algorithm` and calls its ``iterate()``: the code ``rombrl-lite run`` runs, with the paper
profile's defaults (counter-noise SGHMC, bf16 where the CPU has bf16 units). It prints each
phase's seconds (the metrics row's ``*_s`` columns) beside its physical bound, measured on this
machine in this run:

* **fit**: the FLOPs of every Adam and SGHMC step's forward and backward (3 x 2·B·Σ fan_in·fan_out)
  at the measured rate of the fit's own product ([B, fan_in] x [fan_in, fan_out] in the fit's
  precision), plus each step's update as bytes of state read and written (Adam 7, SGHMC
  sampling 7, burn-in 11 passes over the parameters) at the measured memory bandwidth;
* **score**: the policy scoring's FLOPs (k models x the scoring starts x T steps, 2·Σ fan_in·
  fan_out each) at the best measured rate of that stacked product ([k, starts, in] x [k, in,
  out]) in the precisions this CPU runs fast (bf16 only with bf16 units);
* **sim**: the TRPO batches' simulated steps, each reading all k models' weights once, as bytes
  at the measured memory bandwidth.

``--workers 2`` runs the same iteration in two processes side by side (the sweep's layout: the
two share the memory bandwidth and the last-level cache) and reports iterations per hour for the
machine against one worker's. ``--quick`` shortens the policy search to 20 TRPO iterations (the
bounds follow the counts actually run). Run it on an otherwise idle machine.
"""

from __future__ import annotations

import argparse
import math
import multiprocessing as mp
import time

import torch

from .common import header, interleaved

PHASES = ("collect", "fit", "check", "sim", "score", "trpo", "eval")


# ---- the machine's rates ------------------------------------------------------------------------
def bandwidth() -> float:
    """Bytes per second one thread reads (the sum of a 512 MiB float32 tensor)."""
    x = torch.ones(128 * 2**20)
    seconds = interleaved({"read": lambda: x.sum()}, rounds=5)["read"]
    return x.numel() * 4 / seconds


def product_rate(batch: tuple[int, ...], fan_in: int, fan_out: int, dtype: torch.dtype) -> float:
    """FLOP/s of ``[*batch, fan_in] x [fan_in, fan_out]`` (a stacked product when batch has two
    entries: [k, rows] x [k, fan_in, fan_out])."""
    a = torch.randn(*batch, fan_in).to(dtype)
    if len(batch) == 2:
        b = torch.randn(batch[0], fan_in, fan_out).to(dtype)
        fn = lambda: torch.bmm(a, b)  # noqa: E731
    else:
        b = torch.randn(fan_in, fan_out).to(dtype)
        fn = lambda: a @ b  # noqa: E731
    seconds = interleaved({"mm": fn}, rounds=7, inner=3)["mm"]
    return 2 * math.prod(batch) * fan_in * fan_out / seconds


# ---- one iteration ------------------------------------------------------------------------------
def _layer_flops(sizes: list[int]) -> int:
    """Σ fan_in·fan_out: multiply-adds per row of one forward pass."""
    return sum(a * b for a, b in zip(sizes[:-1], sizes[1:], strict=False))


def one_iteration(task: str, seed: int, inner: int | None, threads: int = 1) -> dict:
    """Build the paper run and time its first ``iterate()``; return the row and the counts."""
    from rombrl_lite.config import ExperimentConfig, resolve
    from rombrl_lite.experiment import make_algorithm

    torch.set_num_threads(threads)
    cfg = ExperimentConfig(task, "online_bnn_mlp", "paper", seed=seed)
    if inner is not None:
        from dataclasses import replace

        cfg = replace(cfg, budget=replace(cfg.budget, inner=inner))
    settings = resolve(cfg)
    algo = make_algorithm(cfg, settings)
    compile_s = warm_up(algo)
    d = settings.dynamics
    run = {"sizes": [algo.task.obs_dim + algo.task.act_dim, *d.hidden, algo.task.obs_dim],
           "steps": {"adam": d.adam_steps, "burn_in": d.burn_in,
                     "sampling": d.thinning * d.num_samples},
           "batch": d.batch_size, "k": d.num_samples, "horizon": cfg.budget.horizon,
           "starts": settings.scoring_starts, "score_every": settings.score_every,
           "fit_dtype": d.fit_dtype, "rollout_dtype": settings.rollout_dtype}
    run["rates"] = measure_rates(run)  # side by side with the other workers' measurements
    start = time.perf_counter()
    row = algo.iterate()
    row["wall_s"] = time.perf_counter() - start
    row["compile_s"] = compile_s
    return run | {"row": row}


def warm_up(algo) -> float:
    """Seconds to compile the fused SGHMC step for this network (torch caches it on disk, so
    only a machine's first paper run pays it): a few steps of a copy of the run's BNN."""
    from dataclasses import replace

    from rombrl_lite.bnn import BNN

    if not isinstance(algo.dynamics, BNN):
        return 0.0
    start = time.perf_counter()
    cfg = replace(algo.dynamics.config, adam_steps=1, burn_in=2, thinning=1, num_samples=1)
    bnn = BNN(algo.dynamics.in_dim, algo.dynamics.out_dim, cfg)
    x = torch.randn(64, algo.dynamics.in_dim)
    bnn.fit(x, x[:, : algo.dynamics.out_dim])
    return time.perf_counter() - start


def _worker(args: tuple) -> dict:
    import threading

    from tqdm.auto import tqdm

    tqdm.set_lock(threading.RLock())  # not a semaphore the parent's resource tracker would see
    return one_iteration(*args)


def bounds(run: dict, rates: dict) -> dict[str, float]:
    """Seconds each bounded phase needs at the measured rates (see the module docstring)."""
    from rombrl_lite.precision import effective

    sizes, steps, b = run["sizes"], run["steps"], run["batch"]
    params = sum(a * c + c for a, c in zip(sizes[:-1], sizes[1:], strict=False))
    per_row = _layer_flops(sizes)
    fit_rate = rates[f"fit_{effective(run['fit_dtype'])}"]
    n_steps = sum(steps.values())
    passes = 7 * (steps["adam"] + steps["sampling"]) + 11 * steps["burn_in"]
    fit = 3 * 2 * b * per_row * n_steps / fit_rate + passes * 4 * params / rates["bandwidth"]
    iters = int(run["row"]["policy_iters"])
    scorings = iters // run["score_every"] + (iters % run["score_every"] != 0)
    score_flops = scorings * run["k"] * run["starts"] * run["horizon"] * 2 * per_row
    score = score_flops / max(rates["score_float32"], rates.get("score_bfloat16", 0.0))
    weight_bytes = 2 if effective(run["rollout_dtype"], "rollout_dtype") == "bfloat16" else 4
    sim = iters * run["horizon"] * run["k"] * params * weight_bytes / rates["bandwidth"]
    return {"fit": fit, "score": score, "sim": sim}


def measure_rates(run: dict) -> dict[str, float]:
    """The rates :func:`bounds` needs, on this machine now (float32, and bf16 with bf16 units)."""
    from rombrl_lite.precision import cpu_has_bf16

    big = max(run["sizes"][1:-1])
    dtypes = {"float32": torch.float32} | ({"bfloat16": torch.bfloat16} if cpu_has_bf16() else {})
    rates = {"bandwidth": bandwidth()}
    for name, dtype in dtypes.items():
        rates[f"fit_{name}"] = product_rate((run["batch"],), big, big, dtype)
        rates[f"score_{name}"] = product_rate((run["k"], run["starts"]), big, big, dtype)
    rates.setdefault("fit_bfloat16", rates["fit_float32"])  # "auto" on a CPU without: float32
    return rates


def report(title: str, runs: list[dict]) -> float:
    """Print the phase table of ``runs`` (side by side: their mean); return the mean wall s.
    The bounds use each worker's own rates, measured while the others measured theirs."""
    rates = {k: sum(r["rates"][k] for r in runs) / len(runs) for k in runs[0]["rates"]}
    print(f"\n{title}")
    print("   rates: " + ", ".join(
        f"{k} {v / 1e9:.1f} {'GB/s' if k == 'bandwidth' else 'GFLOP/s'}" for k, v in rates.items()))
    limit = {k: sum(bounds(r, r["rates"])[k] for r in runs) / len(runs)
             for k in ("fit", "score", "sim")}
    print(f"   {'phase':8s} {'seconds':>8s} {'bound':>8s} {'x bound':>8s}")
    for phase in PHASES:
        s = sum(r["row"][f"{phase}_s"] for r in runs) / len(runs)
        if phase in limit:
            print(f"   {phase:8s} {s:8.1f} {limit[phase]:8.1f} {s / limit[phase]:8.2f}")
        else:
            print(f"   {phase:8s} {s:8.1f} {'-':>8s} {'-':>8s}")
    wall = sum(r["row"]["wall_s"] for r in runs) / len(runs)
    total = sum(limit.values())
    compiled = sum(r["row"]["compile_s"] for r in runs) / len(runs)
    print(f"   (before it: {compiled:.1f} s to compile or load the fused SGHMC step, a cost of "
          f"the first paper run on a machine only)")
    print(f"   {'iteration':8s} {wall:8.1f} {total:8.1f} (bound of fit+score+sim)  "
          f"{3600 * len(runs) / wall:.1f} iterations per hour for the machine")
    return wall


def run(quick: bool = False, tasks: tuple[str, ...] = ("hopper",), workers: tuple[int, ...] = (1, 2)
        ) -> dict[str, str]:
    header("one paper-scale outer iteration against its bounds (benchmarks/bench_iteration.py)")
    inner = 20 if quick else None
    headline = {}
    for task in tasks:
        walls = {}
        for n in workers:
            if n == 1:
                runs = [one_iteration(task, 0, inner)]
            else:
                with mp.get_context("spawn").Pool(n) as pool:
                    runs = pool.map(_worker, [(task, s, inner) for s in range(n)])
            r = runs[0]
            walls[n] = report(f"{task}, online_bnn_mlp, paper: {n} worker(s), 1 thread each, "
                              f"fit_dtype={r['fit_dtype']}, rollout_dtype={r['rollout_dtype']}, "
                              f"{int(r['row']['policy_iters'])} TRPO iterations", runs)
            headline[f"iteration {task} ({n} worker)"] = f"{walls[n]:.0f} s"
        if 1 in walls and 2 in walls:
            gain = 2 * walls[1] / walls[2]
            print(f"   two workers side by side: {gain:.2f}x the throughput of one")
            headline[f"iteration {task}: 2 workers / 1"] = f"{gain:.2f}x throughput"
    return headline


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", nargs="+", default=["hopper"], help="tasks (e.g. hopper ant)")
    parser.add_argument("--workers", nargs="+", type=int, default=[1, 2])
    parser.add_argument("--quick", action="store_true", help="20 TRPO iterations per search")
    args = parser.parse_args()
    run(args.quick, tuple(args.task), tuple(args.workers))


if __name__ == "__main__":
    main()

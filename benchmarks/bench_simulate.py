"""Fictitious-rollout throughput, and where the time of one paper-scale outer iteration goes.

Part 1 (``rollout``, always): SIMULATE with k = 20 sampled 2x1024 ReLU models on Hopper's
sizes (obs 11, act 3), n = 150 trajectories x T = 100 steps = 15 000 fictitious steps,
root-sampled per trajectory, MLP policy, on 1 and 2 threads, float32 and bf16 weights
(``SampledModels.to(torch.bfloat16)``). Printed against, on the same rows, interleaved:

* "bare 20-model forward": the stacked forward of the same [k, ⌈n/k⌉, in] blocks, T times: the
  bound for simulate (the 20 models' weights are read at every step). The goal: simulate at
  >= 90 % of it, in float32 and in bf16;
* "dense 1 model": one model's forward of all n rows, T times (a plain dense network's rate);
* the physical bound: the bytes of weights one step reads, the rate the bare forward reads
  them at, and the machine's memory bandwidth (a 256 MiB copy and a 256 MiB sum).

Part 2 (``--outer``): the parts of one paper-scale Hopper outer iteration (bnn_mlp,
docs/method.md §7: 2000 real steps, BNN 2x1024 fit of 3000 Adam + 3000 burn-in + 20x200 SGHMC
steps,
up to 100 TRPO iterations on 15 000 simulated steps with a validation every 5, evaluation on
5 episodes). The fit and the policy search are timed on a reduced count and scaled up linearly
(labelled "scaled"); collection and evaluation are timed in full. ``--rollout-dtype bfloat16``
times the policy search with bf16 model weights.

Peak memory: ``resource.getrusage(RUSAGE_SELF).ru_maxrss``. Numbers are noisy on a shared
machine. Run: ``python -m benchmarks --only rollout`` or
``python -m benchmarks.bench_simulate [--rounds 7] [--threads 1 2] [--outer]``.
"""

from __future__ import annotations

import argparse
import os
import resource
import tempfile
import time

import torch

from rombrl_lite.bnn import ModelConfig, ProbabilisticMLP
from rombrl_lite.envs import get_task
from rombrl_lite.models import MinMaxScaler, SampledModels, mlp_forward
from rombrl_lite.policies import make_policy
from rombrl_lite.rollout import simulate

from .common import header, interleaved, threads

K, N, T = 20, 150, 100


def paper_models(task, k: int = K, hidden=(1024, 1024), seed: int = 0) -> SampledModels:
    """k random paper-sized models with data-like scalers and the default output clip (100)."""
    g = torch.Generator().manual_seed(seed)
    din = task.obs_dim + task.act_dim
    net = ProbabilisticMLP(k, din, task.obs_dim, hidden, "relu", g)
    xs = MinMaxScaler(din).update(torch.randn(1000, din, generator=g))
    ys = MinMaxScaler(task.obs_dim).update(0.01 * torch.randn(1000, task.obs_dim, generator=g))
    return net.to_sampled([net.snapshot()], xs, ys, residual=True,
                          output_clip=ModelConfig().output_clip)


def peak_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def bandwidth(mib: int = 256, rounds: int = 7) -> dict[str, float]:
    """GB/s of a large copy (read + write counted) and of a large read (a sum), this thread
    count: the memory traffic the machine sustains, to compare a rollout step's weight reads
    with."""
    a = torch.ones(mib * 2**18)
    b = torch.empty_like(a)
    t = interleaved({"copy": lambda: b.copy_(a), "read": a.sum}, rounds, warmup=1)
    return {"copy": 2 * a.numel() * 4 / t["copy"] / 1e9, "read": a.numel() * 4 / t["read"] / 1e9}


def throughput(rounds: int, thread_counts=(1, 2)) -> dict[str, str]:
    task = get_task("hopper")
    models = paper_models(task)
    bf16 = models.to(torch.bfloat16)
    torch.manual_seed(0)
    policy = make_policy("mlp", task.obs_dim, task.act_dim)
    starts = 0.1 * torch.randn(N, task.obs_dim)
    rows = N * T
    din = task.obs_dim + task.act_dim
    block = torch.randn(K, -(-N // K), din)  # the rows of one step, as predict pads them
    one = models.subset([0])
    x = torch.randn(N, din)

    def rollout(m):
        simulate(m, policy, task, starts, T, "per_trajectory",
                 generator=torch.Generator().manual_seed(0))

    def k_forward(m):
        b = block.to(m.dtype)
        for _ in range(T):
            mlp_forward(m.weights, m.biases, b, m.activation)

    def dense():
        for _ in range(T):
            one.predict_all(x)

    cases = {"simulate, float32": lambda: rollout(models),
             "bare 20-model forward, float32": lambda: k_forward(models),
             "simulate, bf16 weights": lambda: rollout(bf16),
             "bare 20-model forward, bf16": lambda: k_forward(bf16),
             "dense 1 model, same rows": dense}
    weight_bytes = {dtype: sum(w.numel() * w.element_size() for w in m.weights + m.biases)
                    for dtype, m in (("float32", models), ("bf16", bf16))}
    headline = {}
    for n in thread_counts:
        with threads(n), torch.no_grad():
            t = interleaved(cases, rounds, warmup=1)
            bw = bandwidth()
        print(f"[rollout] SIMULATE, k={K} models 2x1024 (Hopper), n={N} x T={T} = {rows} "
              f"fictitious steps, {n} thread(s), median of {rounds} (interleaved)")
        for name, sec in t.items():
            print(f"    {name:32s} {sec:7.3f} s  {rows / sec:10.0f} rows/s  "
                  f"{t['dense 1 model, same rows'] / sec:6.1%} of dense")
        for dtype, sim, bound in (
                ("float32", "simulate, float32", "bare 20-model forward, float32"),
                ("bf16", "simulate, bf16 weights", "bare 20-model forward, bf16")):
            step = t[bound] / T
            gbs = weight_bytes[dtype] / step / 1e9
            print(f"    {dtype}: simulate at {t[bound] / t[sim]:.1%} of the bare forward; each "
                  f"step reads {weight_bytes[dtype] / 2**20:.0f} MiB of weights: "
                  f"{gbs:.1f} GB/s in the bare forward")
            headline[f"rollout / bare forward, {dtype}, {n} thread(s)"] = (
                f"{t[bound] / t[sim]:.1%} ({t[sim]:.3f} s vs {t[bound]:.3f} s; weights "
                f"{gbs:.1f} GB/s)")
        print(f"    memory bandwidth, {n} thread(s): copy {bw['copy']:.1f} GB/s (read + write), "
              f"read {bw['read']:.1f} GB/s")
        headline[f"memory bandwidth, {n} thread(s)"] = (f"copy {bw['copy']:.1f} GB/s, read "
                                                       f"{bw['read']:.1f} GB/s")
    print(f"    peak memory so far: {peak_mib():.0f} MiB")
    return headline


def outer_iteration(fit_scale: int, inner_run: int, rollout_dtype: str) -> None:
    """One paper-scale Hopper bnn_mlp outer iteration, parts timed (some scaled)."""
    from rombrl_lite.algorithms import Timer
    from rombrl_lite.config import ExperimentConfig
    from rombrl_lite.experiment import make_algorithm as build
    from rombrl_lite.precision import torch_dtype

    cfg = ExperimentConfig("hopper", "bnn_mlp", "paper", seed=0)
    paper = build(cfg)
    steps = dict(adam_steps=3000, burn_in=3000, thinning=200, num_samples=20)
    reduced = {k: max(v // fit_scale, 1) if k != "num_samples" else v for k, v in steps.items()}
    small = build(ExperimentConfig("hopper", "bnn_mlp", "paper", seed=0, options=reduced))
    print(f"\nOne paper-scale Hopper bnn_mlp outer iteration ({torch.get_num_threads()} "
          f"thread(s), rollouts in {rollout_dtype}; budget {cfg.budget})")
    t0 = time.perf_counter()
    small.collect_real_data()
    t_collect = time.perf_counter() - t0
    t0 = time.perf_counter()
    small.models = small.fit_dynamics()
    t_fit_small = time.perf_counter() - t0
    full_steps = steps["adam_steps"] + steps["burn_in"] + steps["thinning"] * 20
    small_steps = reduced["adam_steps"] + reduced["burn_in"] + reduced["thinning"] * 20
    t_fit = t_fit_small * full_steps / small_steps
    # The policy search on the paper's models (k = 20 samples of the reduced chain).
    paper.x, paper.y, paper.starts, paper.models = small.x, small.y, small.starts, small.models
    paper.cfg.budget.inner = inner_run
    timer = Timer()
    paper.optimise_policy(paper.models.to(torch_dtype(rollout_dtype)), timer)
    search = timer.seconds
    per_iter_sim = (search["sim_s"] + search.get("score_s", 0.0)) / inner_run  # with scoring
    per_iter_trpo = search["trpo_s"] / inner_run
    t0 = time.perf_counter()
    paper.evaluate(paper.policy)
    t_eval = time.perf_counter() - t0
    parts = [("collect 2000 real steps", t_collect, "measured"),
             ("model fit (10 000 steps)", t_fit, f"scaled from {small_steps} steps"),
             ("simulation x100 (+20 valid.)", per_iter_sim * 100,
              f"scaled from {inner_run} iterations"),
             ("TRPO updates x100", per_iter_trpo * 100, f"scaled from {inner_run} iterations"),
             ("evaluation 5 episodes", t_eval, "measured")]
    total = sum(p[1] for p in parts)
    for name, t, how in parts:
        print(f"  {name:30s} {t:8.1f} s  {t / total:6.1%}  ({how})")
    print(f"  {'total (no early stop)':30s} {total:8.1f} s")
    print(f"  peak memory: {peak_mib():.0f} MiB")


def run(quick: bool = False) -> dict[str, str]:
    header("fictitious rollouts (benchmarks/bench_simulate.py)")
    return throughput(3 if quick else 7)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--outer", action="store_true", help="also time one outer iteration")
    parser.add_argument("--fit-scale", type=int, default=20,
                        help="time the fit on 1/fit_scale of the paper's steps")
    parser.add_argument("--inner-run", type=int, default=5,
                        help="TRPO iterations actually run (then scaled to 100)")
    parser.add_argument("--rollout-dtype", default="float32", choices=("float32", "bfloat16"),
                        help="model weights in the policy search (options['rollout_dtype'])")
    args = parser.parse_args()
    header("fictitious rollouts (benchmarks/bench_simulate.py)")
    throughput(args.rounds, tuple(args.threads))
    if args.outer:
        torch.set_num_threads(max(args.threads))
        with tempfile.TemporaryDirectory() as tmp:  # MuJoCo writes its log into the cwd
            cwd = os.getcwd()
            os.chdir(tmp)
            try:
                outer_iteration(args.fit_scale, args.inner_run, args.rollout_dtype)
            finally:
                os.chdir(cwd)


if __name__ == "__main__":
    main()

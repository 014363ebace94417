"""Dynamics-model speed: SGHMC against Adam, and the stacked forward's throughput.

1. ``sghmc``: one full training step (zero_grad, cost, backward, step) of scale-adapted SGHMC,
   burn-in and sampling phases, against torch's default Adam, on the paper's MuJoCo network:
   2x1024 ReLU, minibatch 100, input 24, output 18 (HalfCheetah-sized), on 1 and 2 torch
   threads, in float32 and (on a CPU with bf16 units) under the fit's bf16 autocast. SGHMC is
   timed with torch's noise (the readable step, :mod:`rombrl_lite.sghmc`) and with the counter
   noise (the compiled step, :mod:`rombrl_lite.sghmc_fused`, the paper profile's default); all
   cases of one thread count and precision are interleaved in one run and their medians
   compared. The goal: <= 1.1x Adam in both phases. The update alone (``step()`` on the last
   gradients) is printed beside.
2. ``forward``: forward throughput of 20 stacked models (SampledModels, one batched forward)
   against one plain dense model (torch.nn.Sequential) on the same total number of rows; also
   in bfloat16 (1 thread).

Run: ``python -m benchmarks --only sghmc forward`` (about two minutes) or
``python -m benchmarks.bench_dynamics``.
"""

from __future__ import annotations

import argparse
import copy

import torch
from torch import nn

from rombrl_lite.bnn import ModelConfig, ProbabilisticMLP
from rombrl_lite.precision import cpu_has_bf16, fit_autocast
from rombrl_lite.sghmc_fused import FusedSGHMC

from .common import header, interleaved, threads

IN, OUT, HIDDEN, BATCH, N = 24, 18, (1024, 1024), 100, 10_000


def _step_fn(make, dtype: str, gen: torch.Generator):
    """One full training step of a fresh network with optimiser ``make(params)``, the cost in
    ``dtype`` as ``BNN.fit`` computes it; and the update alone."""
    cfg = ModelConfig(hidden=HIDDEN, activation="relu")
    x, y = torch.randn(BATCH, IN, generator=gen), torch.randn(BATCH, OUT, generator=gen)
    net = ProbabilisticMLP(1, IN, OUT, HIDDEN, "relu", gen)
    opt = make(net.parameters())

    def step():
        opt.zero_grad(set_to_none=True)
        with fit_autocast(dtype):
            loss = net.cost(x, y, N, cfg).sum()
        loss.backward()
        opt.step()

    def update_only():
        opt.step()

    return step, update_only


def optimiser_steps(thread_counts=(1, 2), rounds: int = 15, inner: int = 5) -> dict[str, str]:
    gen = torch.Generator().manual_seed(0)

    def sghmc(burn_in, noise):
        return lambda p: FusedSGHMC(p, N, lr=2e-3, mdecay=0.05, scale=5.0, burn_in=burn_in,
                                    generator=gen, noise=noise)

    adam = "Adam (torch default, foreach)"
    makers = {adam: lambda p: torch.optim.Adam(p, lr=1e-3),
              "Adam (fused=True)": lambda p: torch.optim.Adam(p, lr=1e-3, fused=True),
              "SGHMC burn-in, torch noise": sghmc(10**9, "torch"),
              "SGHMC sampling, torch noise": sghmc(0, "torch"),
              "SGHMC burn-in, counter (compiled)": sghmc(10**9, "counter"),
              "SGHMC sampling, counter (compiled)": sghmc(0, "counter")}
    headline = {}
    for dtype in ("float32", *(("bfloat16",) if cpu_has_bf16() else ())):
        for n in thread_counts:
            with threads(n):
                steps = {name: _step_fn(make, dtype, gen) for name, make in makers.items()}
                full = interleaved({k: v[0] for k, v in steps.items()}, rounds, inner)
                update = interleaved({k: v[1] for k, v in steps.items()}, rounds, inner)
            print(f"[sghmc] 2x{HIDDEN[0]} ReLU, batch {BATCH}, in {IN}, out {OUT}, {n} "
                  f"thread(s), cost in {dtype}, median of {rounds} rounds x {inner} steps")
            print(f"    {'':36s} {'full step ms':>12s} {'/ Adam':>7s} {'update ms':>10s}")
            for name in makers:
                print(f"    {name:36s} {1e3 * full[name]:12.2f} {full[name] / full[adam]:7.2f} "
                      f"{1e3 * update[name]:10.2f}")
            for phase in ("burn-in", "sampling"):
                ratio = full[f"SGHMC {phase}, counter (compiled)"] / full[adam]
                headline[f"SGHMC {phase} / Adam, {dtype}, {n} thread(s)"] = (
                    f"{ratio:.2f} (torch noise: "
                    f"{full[f'SGHMC {phase}, torch noise'] / full[adam]:.2f})")
    return headline


def forward_throughput(models: int = 20, rows_per_model: int = 750, rounds: int = 10
                       ) -> dict[str, str]:
    """15 000 rows in all: one fictitious step of the paper's Samples=15000 batch."""
    from rombrl_lite.bnn import BNN, BNNConfig

    bnn = BNN(IN, OUT, BNNConfig(hidden=HIDDEN), seed=0)
    data = torch.randn(200, IN)
    bnn.widen_and_scale(data, data[:, :OUT])
    snaps = [[p + 0.01 * torch.randn_like(p) for p in bnn.net.snapshot()] for _ in range(models)]
    sampled = bnn.net.to_sampled(snaps, bnn.x_scaler, bnn.y_scaler, residual=True)
    total = models * rows_per_model
    x_shared = torch.randn(rows_per_model, IN)
    x_rows = torch.randn(total, IN)
    index = torch.randint(models, (total,))
    dense = nn.Sequential(nn.Linear(IN, HIDDEN[0]), nn.ReLU(), nn.Linear(HIDDEN[0], HIDDEN[1]),
                          nn.ReLU(), nn.Linear(HIDDEN[1], OUT))
    low = sampled.to(torch.bfloat16)
    dense_low = copy.deepcopy(dense).to(torch.bfloat16)
    x_low = x_rows.to(torch.bfloat16)
    cases = {
        "dense single model, fp32": lambda: dense(x_rows),
        f"{models} models, all rows each": lambda: sampled.predict_all(x_shared),
        f"{models} models, per-row index": lambda: sampled.predict(x_rows, index),
        "dense single model, bf16": lambda: dense_low(x_low),
        f"{models} models, all rows, bf16": lambda: low.predict_all(x_shared),
        f"{models} models, per-row, bf16": lambda: low.predict(x_rows, index),
    }
    with torch.no_grad(), threads(1):
        seconds = interleaved(cases, rounds)
    print(f"[forward] throughput, {total:,} rows in all, 2x{HIDDEN[0]} ReLU, 1 thread")
    base = total / seconds["dense single model, fp32"]
    for name, s in seconds.items():
        rate = total / s
        print(f"    {name:34s} {1e3 * s:8.1f} ms {rate:12,.0f} rows/s  x{rate / base:.2f} vs dense")
    return {}


def run(quick: bool = False) -> dict[str, str]:
    header("SGHMC vs Adam (benchmarks/bench_dynamics.py)")
    return optimiser_steps(rounds=7 if quick else 15, inner=3 if quick else 5)


def run_forward(quick: bool = False) -> dict[str, str]:
    header("stacked forward throughput (benchmarks/bench_dynamics.py)")
    return forward_throughput(rounds=3 if quick else 10)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    for key, value in (run(args.quick) | run_forward(args.quick)).items():
        print(f"{key}: {value}")

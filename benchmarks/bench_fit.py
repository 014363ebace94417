"""The dynamics fit of one paper outer iteration (Hopper sizes) and where its time goes.

Hopper: input 14 (obs 11 + act 3), output 11, 2x1024 ReLU, minibatch 100, N = 10 000 training
rows; the paper's schedule per fit is 3000 Adam + 3000 SGHMC burn-in + 20 x 200 = 4000 sampling
steps (docs/method.md §3.8), with the SGHMC noise ``--noise`` (counter: the compiled step, the
paper profile's default; torch: the readable step).

BNN.fit_cost's loop is replicated with a timer around each piece of a step: ``minibatch`` (the
i.i.d. row draw and gather), ``forward`` (the cost: network forward, likelihood, prior),
``backward`` and ``optimiser`` (``step()``), in wall ms per step; "CPU" is the CPU time of all the
process's threads per step. Each phase is timed on ``steps`` of its steps (200; ``--quick``: 40)
and scaled to the paper's counts; the noise draw is also timed alone. ``fit_dtype=bfloat16`` (bf16
autocast of the cost, float32 weights and sampler state) is timed beside float32. A cut-down
``BNN.fit`` itself (1/20 of every phase) checks the replicated loop. Numbers are noisy on a shared
machine.

Run: ``python -m benchmarks --only fit`` or ``python -m benchmarks.bench_fit [--threads 2]``.
"""

from __future__ import annotations

import argparse
import time
from collections import defaultdict

import torch

from rombrl_lite.bnn import BNN, BNNConfig
from rombrl_lite.precision import fit_autocast, flush_denormals

from .common import header, threads

IN, OUT, HIDDEN, N = 14, 11, (1024, 1024), 10_000
PAPER = {"adam": 3000, "burn-in": 3000, "sampling": 4000}
PIECES = ("minibatch", "forward", "backward", "optimiser")


def _data(seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(N, IN, generator=g)
    return x, x[:, :OUT] + 0.1 * torch.tanh(x[:, OUT:]).sum(1, keepdim=True) + 0.01 * torch.randn(
        N, OUT, generator=g)


def phase_times(dtype: str, steps: int, noise: str) -> dict[str, dict[str, float]]:
    """Seconds per step of each piece, per phase, in BNN.fit_cost's loop (denormals flushed,
    as the paper profile fits)."""
    x, y = _data()
    bnn = BNN(IN, OUT, BNNConfig(hidden=HIDDEN), seed=0)
    xs, ys = bnn.widen_and_scale(x, y)
    cfg = bnn.config
    out = {}
    with flush_denormals(True):  # as the paper profile fits
        for phase in PAPER:
            out[phase] = _phase(bnn, xs, ys, cfg, phase, dtype, steps, noise)
    return out


def _phase(bnn, xs, ys, cfg, phase: str, dtype: str, steps: int, noise: str) -> dict:
    """One phase's seconds per step of each piece."""
    from rombrl_lite.sghmc_fused import FusedSGHMC

    if phase == "adam":
        opt = torch.optim.Adam(bnn.net.parameters(), lr=cfg.adam_lr)
    else:
        opt = FusedSGHMC(bnn.net.parameters(), N, lr=cfg.sghmc_lr, mdecay=cfg.mdecay,
                         scale=cfg.scale, burn_in=10**9 if phase == "burn-in" else 0,
                         generator=bnn.generator, noise=noise)
    total: dict[str, float] = defaultdict(float)
    for t in range(steps + 5):  # 5 warm-up steps
        if t == 5:
            cpu = time.process_time()
        t0 = time.perf_counter()
        opt.zero_grad(set_to_none=True)
        idx = bnn.minibatch(N)
        xb, yb = xs[idx], ys[idx]
        t1 = time.perf_counter()
        with fit_autocast(dtype):
            loss = bnn.net.cost(xb, yb, N, cfg).sum()
        t2 = time.perf_counter()
        loss.backward()
        t3 = time.perf_counter()
        opt.step()
        t4 = time.perf_counter()
        if t >= 5:
            for name, dt in zip(PIECES, (t1 - t0, t2 - t1, t3 - t2, t4 - t3), strict=True):
                total[name] += dt / steps
    total["cpu"] = (time.process_time() - cpu) / steps
    return dict(total)


def fit_itself(dtype: str, noise: str, fraction: int = 20) -> float:
    """Seconds of a real BNN.fit with every phase cut to 1/fraction, scaled back up."""
    small = dict(adam_steps=PAPER["adam"] // fraction, burn_in=PAPER["burn-in"] // fraction,
                 thinning=200 // fraction, num_samples=20, sghmc_noise=noise,
                 flush_denormal=True)
    if dtype != "float32":
        small["fit_dtype"] = dtype
    x, y = _data()
    bnn = BNN(IN, OUT, BNNConfig(hidden=HIDDEN, **small), seed=0)
    start = time.perf_counter()
    bnn.fit(x, y)
    return (time.perf_counter() - start) * fraction


def run(quick: bool = False, thread_count: int = 2, dtypes=("float32", "bfloat16"),
        check: bool = True, noise: str = "counter") -> dict[str, str]:
    header(f"dynamics fit of one paper iteration, Hopper sizes (benchmarks/bench_fit.py), "
           f"{thread_count} thread(s)")
    steps = 40 if quick else 200
    headline = {}
    buffer = torch.empty(sum(p.numel() for p in BNN(IN, OUT, BNNConfig(hidden=HIDDEN)).net
                             .parameters()))
    gen = torch.Generator().manual_seed(0)
    with threads(thread_count):
        start = time.perf_counter()
        for _ in range(20):
            buffer.normal_(generator=gen)
        draw = (time.perf_counter() - start) / 20
        for dtype in dtypes:
            times = phase_times(dtype, steps, noise)
            print(f"[fit] fit_dtype={dtype}, sghmc_noise={noise}: ms per step ({steps} steps "
                  f"per phase), scaled to the paper's counts; torch's noise draw alone "
                  f"{1e3 * draw:.2f} ms")
            print(f"    {'phase':10s}" + "".join(f"{p:>11s}" for p in PIECES)
                  + f"{'step':>9s}{'CPU':>8s}{'steps':>7s}{'seconds':>9s}")
            fit_total = 0.0
            for phase, pieces in times.items():
                step = sum(pieces[p] for p in PIECES)
                seconds = step * PAPER[phase]
                fit_total += seconds
                print(f"    {phase:10s}" + "".join(f"{1e3 * pieces[p]:11.2f}" for p in PIECES)
                      + f"{1e3 * step:9.2f}{1e3 * pieces['cpu']:8.2f}"
                        f"{PAPER[phase]:7d}{seconds:9.1f}")
            print(f"    {'fit, 10 000 steps':77s}{fit_total:10.1f} s")
            line = f"{fit_total:.0f} s"
            if check:
                real = fit_itself(dtype, noise, 40 if quick else 20)
                print(f"    BNN.fit itself (every phase cut to 1/{40 if quick else 20}, scaled): "
                      f"{real:.1f} s")
                line += f" (BNN.fit scaled: {real:.0f} s)"
            headline[f"paper fit, Hopper, {dtype}, {noise} noise, {thread_count} threads"] = line
    return headline


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--dtypes", nargs="+", default=["float32", "bfloat16"])
    parser.add_argument("--noise", choices=("counter", "torch"), default="counter")
    args = parser.parse_args()
    for key, value in run(args.quick, args.threads, tuple(args.dtypes), noise=args.noise).items():
        print(f"{key}: {value}")

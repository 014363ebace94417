# ---
# jupyter:
#   jupytext:
#     cell_metadata_filter: tags,-all
#     formats: ipynb,py:percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 05 · The online posterior update, and transfer to a new reward
#
# The paper's third question (docs/method.md §1, Q3): when the reward changes but the robot
# does not, does a posterior that is **updated online** help the agent adapt? This notebook
#
# 1. writes the online potential of docs/method.md §5 as the paper states it, and shows on a
#    1-D regression that its gradient is exactly that of balanced old/new replay (the original
#    code's normalised weights make it so);
# 2. runs the paper's **transfer protocol** (docs/method.md §7.4): train on the original task,
#    keep every real transition and the dynamics model, re-initialise the policy, and learn the
#    new task: differential-drive **goal switching** (goal (6, −6) → (6, 6)), **Backward Snake**
#    and **Backward Ant** (forward → backward);
# 3. compares the online and the offline posterior update on the new task, next to the
#    authors' curves (the paper's transfer figure), and draws the goal-switching picture: where
#    the robot goes after the switch, and where the sampled models say it goes.

# %% tags=["parameters"]
profile: str = "quick"
seeds: list[int] | None = None  # None: by profile (smoke [0], quick [0, 1, 2], paper [0-4])
transfers: list[str] | None = None  # None: smoke and paper goal_switching; quick all three
methods: list[str] | None = None  # None: bnn_lstm, bnn_mlp, me_trpo (each offline and online)
out_dir: str | None = None  # None: ../figures (smoke: _build/smoke/figures, git-ignored)
results_dir: str | None = None  # None: ../results (smoke: _build/smoke/results, git-ignored)
workers: int | None = None  # None: one single-thread worker per core
backend: str = "pool"  # "pool" (local processes), "serial" or "ray" (then absolute results_dir)

# %%
from rombrl_lite.figures import notebook_dirs
from rombrl_lite.profiles import by_profile, check_profile, check_seeds

check_profile(profile)
out_dir, results_dir = notebook_dirs(profile, out_dir, results_dir)
if seeds is None:
    seeds = by_profile(profile, smoke=[0], quick=[0, 1, 2], paper=[0, 1, 2, 3, 4])
seeds = check_seeds(seeds)
#: name -> (source task, target task): the same robot, a new reward
TRANSFERS = {"goal_switching": ("diff_drive", "diff_drive_switched"),
             "backward_snake": ("snake", "backward_snake"),
             "backward_ant": ("ant", "backward_ant")}
if transfers is None:
    # paper: goal switching only by default (its 2x100 networks make it the affordable one at
    # the paper's scale); the backward tasks' paper sources are days of CPU: ask for them
    transfers = by_profile(profile, smoke=["goal_switching"],
                           quick=list(TRANSFERS), paper=["goal_switching"])
transfers = list(transfers)
#: the paper's transfer figure: three dynamics/policy pairs, each with both posterior updates
METHODS = ("bnn_lstm", "bnn_mlp", "me_trpo")
methods = list(METHODS if methods is None else methods)
unknown = [t for t in transfers if t not in TRANSFERS]
if unknown or not transfers or not methods:
    raise ValueError(f"transfers must be a non-empty subset of {list(TRANSFERS)} (got "
                     f"{transfers!r}), with methods (got {methods!r})")
bad = [m for m in methods if m not in METHODS]
if bad:
    raise ValueError(f"methods {bad}: this notebook runs {list(METHODS)} (the offline names; "
                     f"each runs with the offline and the online posterior update)")
UPDATES = ("offline", "online")
EXPERIMENT = f"transfer-{profile}"
print(f"profile {profile}: transfers {transfers}, methods {methods}, seeds {seeds}")

# %%
# ruff: noqa: E402  (a notebook: imports come after the papermill parameters cell)
import math
import os
import time
from pathlib import Path

import matplotlib.pyplot as plt
import mujoco
import numpy as np
import torch

from rombrl_lite import analysis, plotting, set_threads
from rombrl_lite.algorithms import new_policy
from rombrl_lite.bnn import BNN, BNNConfig
from rombrl_lite.config import ExperimentConfig, resolve
from rombrl_lite.envs import get_task, make_env
from rombrl_lite.envs.tasks import DIFF_DRIVE_GOALS
from rombrl_lite.experiment import make_algorithm
from rombrl_lite.online import online_potential
from rombrl_lite.plotting import (
    mean_std_curve,
    method_label,
    method_style,
    reference_points,
    save_figure,
)
from rombrl_lite.policy_paths import policy_paths, real_path, saturation
from rombrl_lite.results import load_checkpoint, read_config, read_metrics, read_runs, write_csv
from rombrl_lite.sweep import sweep
from rombrl_lite.toy import toy_function
from rombrl_lite.trpo import flat_grad

set_threads(1)


def ranged(values) -> str:
    """'0.05 to 0.09': the range of a few numbers, for a printed reading."""
    values = [float(v) for v in values]
    if not values:
        return "-"
    lo, hi = min(values), max(values)
    return " to ".join(f"{v:,.0f}" if abs(v) >= 100 else f"{v:.3g}" for v in (lo, hi))

# %% [markdown]
# ## 1. The online potential is balanced replay
# **In the paper:** the online posterior update (its potential, written out in docs/method.md
# §5). The paper claims that sampling the next posterior from this potential keeps it close to
# the previous one on the old data while it learns the new data, without refitting from scratch.
#
# After iteration $l$ the data are $D_{l+1} = D_l \cup D_{\text{new}}$ and
# $\theta_1..\theta_k$ are the posterior samples on $D_l$. The paper samples the next posterior
# from
# $$U(\theta) = -\log p(D_{\text{new}}\mid\theta) + \sum_{x\in D_l}\sum_i w_i(x)
#   \big(\log p(x\mid\theta_i) - \log p(x\mid\theta)\big) - \log p(\theta),
#   \qquad w_i(x) = \frac{p(x\mid\theta_i)}{\sum_j p(x\mid\theta_j)},$$
# the middle term approximating $\mathrm{KL}\big(p(D_l\mid\theta_l)\,\|\,p(D_l\mid\theta)\big)$,
# with the original code's weights (normalised over the samples for each old point) and
# minibatches of half old, half new data. Because $\sum_i w_i(x) = 1$ and the $w_i$ do not depend
# on $\theta$,
# $$\nabla_\theta \sum_{x\in D_l}\sum_i w_i(x)\big(\log p(x\mid\theta_i) - \log p(x\mid\theta)\big)
#   = -\sum_{x\in D_l}\nabla_\theta \log p(x\mid\theta):$$
# the KL term moves the chain exactly like the plain likelihood of the old data. We check it
# numerically on a 1-D regression: old data on $[0, 4]$, new data on $[4, 8]$
# (`rombrl_lite.online`, written as the formula reads).

# %%
def toy_split(lo, hi, n, seed):
    g = torch.Generator().manual_seed(seed)
    x = lo + (hi - lo) * torch.rand(n, 1, generator=g)
    return x, toy_function(x) + 0.05 * torch.randn(n, 1, generator=g)


steps = by_profile(profile, smoke=200, quick=2000, paper=3000)
toy_cfg = BNNConfig(hidden=(50, 50), activation="tanh", adam_steps=steps, burn_in=steps,
                    thinning=max(steps // 20, 5), num_samples=10, batch_size=32, scale=1.0,
                    sghmc_lr=2e-3, residual=False, prior="per_parameter")
x_old, y_old = toy_split(0, 4, 200, 0)
x_new, y_new = toy_split(4, 8, 200, 1)
chain = BNN(1, 1, toy_cfg, seed=0)
t0 = time.perf_counter()
previous = chain.fit(x_old, y_old)  # the posterior on D_l
potential = online_potential(chain, x_old, y_old, x_new, y_new, previous)

# the gradient of the KL term vs the gradient of the replay NLL, same old rows
rows, params = torch.arange(200), list(chain.net.parameters())
kl = potential.terms(rows, torch.arange(10))["kl"].sum()
replay = -potential.loglik(chain.net, potential.xs_old, potential.ys_old).mean(-1).sum()
g_kl = flat_grad(kl, params, retain_graph=True)
g_replay = flat_grad(replay, params)
gap = float((g_kl - g_replay).abs().max() / g_replay.abs().max())
kl, replay = float(kl.detach()), float(replay.detach())
print(f"max |grad KL - grad replay| / max |grad replay| = {gap:.2e} over {g_kl.numel()} "
      f"parameters; KL term {kl:.3f} = replay NLL {replay:.3f} + {kl - replay:.3f} (a "
      f"constant in θ)")
assert gap < 1e-4, gap
assert torch.allclose(potential.weights.sum(0), torch.ones(200))

# %%
online = chain.fit_cost(potential.cost, potential.num_data)  # the next posterior (SGHMC on U)
print(f"offline fit on D_l + online update: {time.perf_counter() - t0:.1f} s")
grid = torch.linspace(-0.5, 8.5, 300)[:, None]
x_test, y_test = toy_split(4, 8, 300, 7)
x_back, y_back = toy_split(0, 4, 300, 8)  # the old region, to see what the update forgets
before, after = previous.mse(x_test, y_test), online.mse(x_test, y_test)
kept = previous.mse(x_back, y_back), online.mse(x_back, y_back)
print(f"MSE on the new region: previous samples {before:.3f}, after the online update "
      f"{after:.3f}; on the old region: {kept[0]:.3f}, then {kept[1]:.3f}")
if profile != "smoke":
    assert after < 0.25 * before, (before, after)

# %%
fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 4.2))
for samples, name, color in ((previous, "samples on $D_l$", "tab:gray"),
                             (online, "after the online update", "tab:blue")):
    with torch.no_grad():
        mean, std = samples.mean_std(grid)
    ax1.plot(grid[:, 0], mean[:, 0], color=color, label=name)
    ax1.fill_between(grid[:, 0], mean[:, 0] - 2 * std[:, 0], mean[:, 0] + 2 * std[:, 0],
                     color=color, alpha=0.2, lw=0)
ax1.plot(grid[:, 0], toy_function(grid)[:, 0], "k--", lw=1, label="true f")
ax1.plot(x_old[:, 0], y_old[:, 0], ".", color="tab:gray", ms=3, label="old data $D_l$")
ax1.plot(x_new[:, 0], y_new[:, 0], ".", color="tab:orange", ms=3, label="new data")
ax1.set(title="posterior samples: mean ± 2 spread", xlabel="x", ylabel="y", ylim=(-3, 3))
ax1.legend(fontsize=7)
ax2.plot(g_replay, g_kl, ".", ms=2)
lim = float(g_replay.abs().max())
ax2.plot([-lim, lim], [-lim, lim], "k:", lw=1)
ax2.set(title=f"∇ of the KL term vs ∇ of replay (relative gap {gap:.1e})",
        xlabel="∂/∂θ of −Σ log p(x|θ) (old minibatch)",
        ylabel="∂/∂θ of Σ Σ_i w_i (log p(x|θ_i) − log p(x|θ))")
fig.tight_layout()
save_figure(fig, "05_online_update", out_dir)
plt.show()
print(f"the online update: new-region MSE x{after / before:.3g} (from {before:.3f} to "
      f"{after:.3f}), old-region MSE x{kept[1] / kept[0]:.3g} (from {kept[0]:.3f} to "
      f"{kept[1]:.3f}); gradient gap {gap:.1e}")

# %% [markdown]
# **What to notice.** Right: every parameter's gradient of the KL term lies on the diagonal,
# the gradient of plain replay (the printed gap is at rounding level): the paper's KL-regularised
# update *is* balanced old/new replay, whatever the weights look like. Left: the grey samples,
# fitted on $[0, 4]$ only, are confidently wrong beyond $x = 4$ (a narrow band far from the
# truth: an over-confident extrapolation); after the online update the blue samples follow the
# new data. The printed ratios give the price: the old region's error grows by the printed
# factor, because the old data enter only through half of each minibatch. For the paper's claim
# this is a yes with a caveat: the update learns the new data from the old samples, and it
# forgets some of the old.

# %% [markdown]
# ## 2. The transfer protocol
# **In the paper:** the transfer experiments (docs/method.md §7.4): differential-drive goal
# switching, Backward Snake and Backward Ant, each learned after training on the original task.
# For each transfer, method, posterior update and seed, two runs (one sweep each, in a process
# pool): the **source** run on the original task, then the **target** run on the new task with
# `options["transfer_from"]` = the source's folder (`rombrl_lite.transfer`): it starts from every
# real transition and the dynamics chain of the source (and, online, its last posterior
# samples), with a fresh policy. Its x-axis counts only its own training transitions
# (`train_transitions`, the authors' axis; `real_steps` adds the held-out and evaluation steps).
# Online runs use the `online_*` methods in both phases.
#
# Budgets are the tasks' rows of docs/method.md §7.1 at this profile (goal switching: T = 200,
# 400 real steps per iteration, 2x100 tanh dynamics networks; `quick`: 8 outer iterations of at
# most 20 TRPO iterations on the new task; Backward Ant's source is a forward Ant at notebook
# 04's `quick` budget, 13 iterations of 4000 transitions, its target 8 of 2000). The six variants
# of the paper's transfer figure: BNN+LSTM, BNN+MLP and ME-TRPO (the 5-network ensemble; online:
# each member warm-started and trained on half old, half new minibatches), each with the offline
# and the online update.
#
# | profile | transfers | seeds | runs |
# |---|---|---|---|
# | smoke (CI) | goal switching | [0] | 12 (2 iterations each) |
# | quick | + Backward Snake, Backward Ant | [0, 1, 2] | 108 |
# | paper | goal switching (the backward ones when asked: days) | [0, 1, 2, 3, 4] | 60 |
#
# Finished runs (`DONE`) are re-used, so re-running the notebook only plots; the measured
# runtimes are in `environment.md`.

# %%
def key(method: str, update: str) -> str:
    return f"online_{method}" if update == "online" else method


def label_of(method: str, update: str) -> str:
    return f"{update} {plotting.BASE_LABEL[method]}"


def config(task, method, update, seed, source=None):
    options = {} if source is None else {"transfer_from": str(source)}
    return ExperimentConfig(task, key(method, update), profile, seed,
                            experiment=f"{EXPERIMENT}-{update}", options=options)


AUTHORS = {name: reference_points("transfer", name) for name in transfers}


plan = [(name, method, update, seed) for name in transfers for method in methods
        for update in UPDATES for seed in seeds]
start = time.perf_counter()
sources = sweep([config(TRANSFERS[n][0], m, u, s) for n, m, u, s in plan], results_dir,
                backend=backend, workers=workers)
# the source's folder relative to the working directory: it is stored in the target's
# config.json, and a relative path stays the same in another clone of the repository
targets = sweep([config(TRANSFERS[n][1], m, u, s, source=os.path.relpath(src))
                 for (n, m, u, s), src in zip(plan, sources, strict=True)], results_dir,
                backend=backend, workers=workers)
print(f"{len(sources) + len(targets)} runs in {time.perf_counter() - start:.0f} s wall on "
      f"{workers or os.cpu_count()} worker(s)")

# %%
runs, wall, source_last = {}, [], {}
for (name, method, update, _seed), folder in zip(plan, sources, strict=True):
    last = read_metrics(Path(folder) / "metrics.csv")[-1]
    wall.append(last["wall_s"])
    source_last.setdefault((name, method, update), []).append(last)
for (name, method, update, seed), folder in zip(plan, targets, strict=True):
    rows = read_metrics(Path(folder) / "metrics.csv")
    wall.append(rows[-1]["wall_s"])
    returns = np.array([r["eval_return_mean"] for r in rows], dtype=float)
    assert np.isfinite(returns).all(), folder
    assert rows[0]["train_transitions"] == config(TRANSFERS[name][1], method, update,
                                                  seed).budget.transitions, \
        f"{folder}: the target's x-axis must count its own transitions only"
    runs.setdefault((name, method, update), []).append(rows)
print(f"mean wall s per run: {np.mean(wall):.0f} (one thread); sum {sum(wall) / 60:.1f} "
      f"CPU-minutes")

# %% [markdown]
# ## 3. Does the online update adapt faster?
# **In the paper:** the transfer figure (docs/method.md §8). Its claim: the online posterior
# adapts faster after the reward changes. On goal switching the online variants reach ≈ −650
# within about 3 iterations while the offline ones take 9-14; on Backward Snake and Backward Ant
# the online variants end above the offline ones (online BNN+LSTM best).
#
# Per transfer and method we compute the first iteration at which the mean curve of each update
# reaches the level the authors' online variant reached at its last point, the final returns,
# and the source runs' final return on the original task (mean over seeds): a source that
# learned little leaves little to transfer. Online counts as *ahead* (or *behind*) only where the
# difference of the final means exceeds twice its standard error over the seeds; otherwise it is
# a tie within seed noise. A verdict, not an assertion: our budgets (`quick`: 8 iterations) and
# envs differ from theirs. The full table goes to `05_adaptation.csv`.
#
# The paper's claim itself is about *speed*, so it gets its own rule (fixed before the
# paper-profile runs): per seed, the number of iterations each update needs to reach the
# authors' online level (a seed that never reaches it counts as the whole budget, a lower bound
# on its true number). **The claim holds** for a (transfer, method) pair when online needs fewer
# iterations than offline by more than two standard errors of the difference over the seeds,
# and every online seed reached the level: a censored offline seed can only understate online's
# advantage, but a censored online seed would flatter it.

# %%
def iterations_to(y: np.ndarray, level: float) -> np.ndarray:
    """Per seed (a row of ``y``, seeds x iterations): the first iteration, counted from 0, whose
    return reaches ``level``; a seed that never does counts as the budget, ``y.shape[1]``."""
    steps = np.arange(y.shape[1])
    return np.array([y.shape[1] if (it := analysis.first_reach(steps, row, level)) is None
                     else it for row in y], dtype=float)


def transfer_claim(y_offline: np.ndarray, y_online: np.ndarray, level: float):
    """The claim's rule on two groups of curves (seeds x iterations): the iterations each seed
    needs (offline, online), online's saving (offline − online) and its standard error, and
    whether the claim holds (saving beyond 2 SE, every online seed reaching ``level``)."""
    offline, online = iterations_to(y_offline, level), iterations_to(y_online, level)
    saved, se, faster = analysis.compare(online, offline)
    reached = bool((online < y_online.shape[1]).all())
    return offline, online, saved, se, faster == "ahead" and reached


adaptation, verdicts, claims = [], {}, {}
for name in transfers:
    for method in methods:
        theirs = AUTHORS[name].get(f"online_{method}")
        row = {"transfer": name, "method": method,
               "authors_online_level": theirs[-1][1] if theirs else math.nan}
        finals, curves = [], []
        for update in UPDATES:
            x, y = analysis.curve(runs[name, method, update])
            curves.append(y)
            hit = np.flatnonzero(y.mean(0) >= row["authors_online_level"])
            row |= {f"{update}_first_iteration": int(hit[0]) if hit.size else "never",
                    f"{update}_final": round(float(y.mean(0)[-1]), 1),
                    f"{update}_source_final": round(float(np.mean(
                        [r["eval_return_mean"] for r in source_last[name, method, update]])), 1)}
            finals.append(y[:, -1])
        diff, se, verdicts[name, method] = analysis.compare(*finals)
        *needed, saved, saved_se, claims[name, method] = transfer_claim(
            *curves, row["authors_online_level"])
        adaptation.append(row | {"at": float(x[-1]), "online_minus_offline": round(diff, 1),
                                 "se": round(se, 1), "verdict": verdicts[name, method],
                                 "offline_iterations": round(float(needed[0].mean()), 1),
                                 "online_iterations": round(float(needed[1].mean()), 1),
                                 "iterations_saved": round(saved, 1),
                                 "iterations_saved_se": round(saved_se, 1),
                                 "iterations_budget": y.shape[1],
                                 "claim_holds": claims[name, method]})
write_csv(Path(out_dir) / "05_adaptation.csv", adaptation)
for name in transfers:
    mine = [r for r in adaptation if r["transfer"] == name]
    print(f"{name}: first iteration at the authors' online level, offline / online: " + ", ".join(
        f"{plotting.BASE_LABEL[r['method']]} {r['offline_first_iteration']} / "
        f"{r['online_first_iteration']}" for r in mine) + f"; sources' final return "
        f"{ranged([r[f'{u}_source_final'] for r in mine for u in UPDATES])}")
    print(f"{'':>{len(name)}}  online − offline at {mine[0]['at']:,.0f}: " + ", ".join(
        f"{plotting.BASE_LABEL[r['method']]} {r['online_minus_offline']:+.1f} ± {r['se']:.1f} "
        f"({r['verdict']})" for r in mine))
    print(f"{'':>{len(name)}}  iterations to the authors' online level per seed (never = "
          f"{mine[0]['iterations_budget']}), offline / online: " + ", ".join(
              f"{plotting.BASE_LABEL[r['method']]} {r['offline_iterations']:g} / "
              f"{r['online_iterations']:g} (saved {r['iterations_saved']:+.1f} ± "
              f"{r['iterations_saved_se']:.1f})" for r in mine))
for verdict in ("ahead", "tie", "behind"):
    pairs = [f"{n}/{m}" for (n, m), v in verdicts.items() if v == verdict]
    print(f"online {verdict} (last iteration, 2 standard errors): {len(pairs)} of "
          f"{len(verdicts)} (transfer, method) pairs")
held = [f"{n}/{m}" for (n, m), c in claims.items() if c]
print(f"the claim (online reaches the authors' online level in fewer iterations, beyond 2 "
      f"standard errors, every online seed reaching it) holds for {len(held)} of "
      f"{len(claims)} pairs ({', '.join(held) or 'none'})")

# %%
def difference_strip(fig, spec) -> None:
    """The figure's last cell: the legend, and under it one small panel per transfer with
    online − offline at the last iteration, ± 2 standard errors over the seeds."""
    cell = spec.subgridspec(2, len(transfers), height_ratios=(0.9, 1.1), hspace=0.5,
                            wspace=0.12)
    key_ax = fig.add_subplot(cell[0, :])
    key_ax.axis("off")
    key_ax.legend(handles=plotting.style_key(methods), loc="center", ncol=2, fontsize=8,
                  frameon=False, title=f"ours: MuJoCo {mujoco.__version__} / explicit-Euler "
                  f"diff drive;\n{plotting.REFERENCE_NOTE}", title_fontsize=7)
    for j, name in enumerate(transfers):
        ax = fig.add_subplot(cell[1, j])
        mine = [r for r in adaptation if r["transfer"] == name]
        for y, r in enumerate(mine):
            ax.errorbar(r["online_minus_offline"], y, xerr=2 * r["se"] if np.isfinite(r["se"])
                        else None, fmt="o", ms=4, capsize=2, color=plotting.BASE_COLOR[r["method"]])
        ax.axvline(0, color="k", lw=0.8)
        ax.set_yticks(range(len(mine)), [plotting.BASE_LABEL[r["method"]] for r in mine] if j == 0
                      else [])
        ax.set_ylim(-0.6, len(mine) - 0.4)
        ax.set_title(name.replace("_", " "), fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3, axis="x")
        if j == len(transfers) // 2:
            ax.set_xlabel("online − offline, last iteration (± 2 SE)", fontsize=8)

# %%
nrows = math.ceil((len(transfers) + 1) / 2)
fig = plt.figure(figsize=(12.4, 4.4 * nrows + 0.4))
grid = fig.add_gridspec(nrows, 2)
for i, name in enumerate(transfers):
    ax = fig.add_subplot(grid[i // 2, i % 2])
    for method in methods:
        for update in UPDATES:
            x, y = analysis.curve(runs[name, method, update])
            mean_std_curve(ax, x, y, method_label(key(method, update)), alpha=0.12, ddof=1,
                           **method_style(key(method, update)))
    plotting.draw_reference(ax, "transfer", name, xmax=1.05 * x.max(),
                            only={key(m, u) for m in methods for u in UPDATES})
    source, target = TRANSFERS[name]
    ax.set(title=f"{name}: {source} → {target}", ylabel="evaluation return",
           xlabel="real training transitions on the new task", xlim=(0, 1.05 * x.max()))
    ax.grid(alpha=0.3)
difference_strip(fig, grid[len(transfers) // 2, len(transfers) % 2])
fig.suptitle(f"Transfer, online (solid) vs offline (dashed) posterior update: profile "
             f"{profile}, mean ± std over seeds {seeds}", fontsize=10)
fig.tight_layout()
save_figure(fig, "05_transfer", out_dir)
plt.show()
far = {name: {m: pts[-1] for m, pts in AUTHORS[name].items()} for name in transfers}
for name in transfers:
    print(f"{name}: the authors' last points (beyond our range where later): " + ", ".join(
        f"{label} {v[1]:g} at {v[0]:,.0f}" for label, v in
        ((method_label(m, 'authors').removesuffix(' (authors)'), v)
         for m, v in far[name].items())))

# %% [markdown]
# **What to notice.** In each transfer panel compare a colour's solid curve (online) with its
# dashed one (offline): the paper's claim is that the solid one climbs sooner after the task
# changes, because the online posterior starts from samples that already fit the old data. The
# small panels in the corner put the last iteration's difference on one axis per transfer: a
# dot whose ± 2 SE bar crosses the black zero line is a tie, and the lines printed above the
# figure give each difference, the iteration (counted from 0) at which each update first
# reaches the authors' online level, and the count of ties; the last line applies the claim's
# own rule, per seed, to the iterations each update needs. With three seeds and 8 iterations
# at `quick`, a tie is no evidence either way. The axes stop at our budget: the authors' later
# points are printed under the figure instead. On the backward tasks most of their online
# advantage lies there, beyond our 16 000 transitions; on goal switching it lies within our
# range, in the first iterations, where our two updates climb together. So the paper's third
# claim is not reproduced at `quick`; the next cells look for a reason in the models.

# %% [markdown]
# The online update can only help through the model. Both targets start from the source's
# model and keep all its data: the offline update refits it warm-started on everything, the
# online one applies the KL-regularised update (old/new replay) from its last samples. So, per
# transfer, how well does the model fit the **new** task's held-out episodes after the first
# outer iteration, next to the source's fit of the old task at its end (held-out one-step MSE in
# the state's own units; the posterior's one-step spread over its error)? The two MSEs are taken
# on different episodes: the target's come from its fresh policy, the source's from its trained
# one.

# %%
for name in transfers:
    first = {(m, u): [rows[0] for rows in runs[name, m, u]] for m in methods for u in UPDATES}
    mse = {k: np.mean([r["model_mse"] for r in v]) for k, v in first.items()}
    ratio = {k: v / np.mean([r["model_mse"] for r in source_last[(name, *k)]])
             for k, v in mse.items()}
    spread = {k: np.mean([r["spread_ratio_h1"] for r in v]) for k, v in first.items()}
    bnn = ranged(v for k, v in spread.items() if k[0] != "me_trpo")
    print(f"{name}: new-task MSE after the first iteration, offline "
          f"{ranged([mse[m, 'offline'] for m in methods])}, online "
          f"{ranged([mse[m, 'online'] for m in methods])} (x{ranged(ratio.values())} the "
          f"source's); spread/error: BNN {bnn}, ensemble "
          f"{ranged(v for k, v in spread.items() if k[0] == 'me_trpo')}")

# %% [markdown]
# At the authors' first point after the switch (10 000 transitions on the backward tasks; the
# first iteration on goal switching): our mean ± its standard error over the seeds against the
# authors' value, per variant, and the gap between the updates, ours against theirs.

# %%
for name in transfers:
    at = min(p[0] for pts in AUTHORS[name].values() for p in pts)
    cells, gaps_at = [], []
    for method in methods:
        got = {}
        for update in UPDATES:
            values, reached = analysis.values_at(runs[name, method, update], at)
            theirs = dict(AUTHORS[name].get(key(method, update), [])).get(at, math.nan)
            if values is not None:
                got[update] = values
                cells.append(f"{label_of(method, update)} {values.mean():.0f} ± "
                             f"{analysis.seed_std(values) / math.sqrt(values.size):.0f} vs "
                             + ("-" if math.isnan(theirs) else f"{theirs:g}"))
        if len(got) == 2:
            diff, se, _ = analysis.compare(got["offline"], got["online"])
            theirs = [dict(AUTHORS[name].get(key(method, u), [])).get(at, math.nan)
                      for u in UPDATES]
            authors = theirs[1] - theirs[0]
            gaps_at.append(f"{plotting.BASE_LABEL[method]} {diff:+.1f} ± {se:.1f} (authors "
                           + ("-" if math.isnan(authors) else f"{authors:+.1f}") + ")")
    print(f"{name} at {at:,.0f}: " + ", ".join(cells))
    print(f"{'':>{len(name)}}  online − offline: " + ", ".join(gaps_at))

# %% [markdown]
# **Reading, transfer by transfer** (the three cells above).
#
# * *Goal switching.* Where the first printed lines show the offline update reaching the
#   authors' online level as early as the online one, the offline update is not slow here as it
#   is in the paper (9-14 iterations). The model lines say why neither update has an edge: after
#   the switch both models are much worse on the new task's episodes than the source's model was
#   on the old task's (the printed "x" factor), by about as much both ways; section 4 shows where:
#   the new goal lies where the data never went.
# * *Backward Snake.* Every variant ends far below the authors' final values (printed under the
#   figure); the printed sources' final returns say why: forward Snake learned little, so there
#   is little to transfer. Its models fit the new episodes about as well as the old ones (a
#   factor near 1), both ways.
# * *Backward Ant.* At the authors' first point our offline variants lie near or above theirs
#   and our online ones below, so where the authors see the online update ahead we see no gap
#   (the last printed line: ours within its standard error of zero, theirs large). After the
#   first iteration on the new reward the offline and online models are alike by the model
#   line, so by that measure the online posterior has no head start to pass on.
#
# In all three the ensemble's one-step spread is of the order of its error and the BNN's a small
# fraction of it (the model lines), as in notebook 04's calibration check.

# %% [markdown]
# ## 4. The goal-switching picture: where the robot goes, and where the models say it goes
# **In the paper:** the goal-switching figure, the robot's path to the first goal and to the
# switched one with the learned model's prediction beside it; the paper's point is that the
# online posterior predicts the new region well enough to steer there quickly. Here, for each
# method and posterior update (first seed): the source run's final policy driving to the old goal
# (6, −6) (blue), the real positions of all its data (grey), and, after the **first outer
# iteration on the new task**, the new policy's real path to (6, 6) (black) and the path each of
# the k posterior samples (ME-TRPO: each of its 5 networks) predicts for the same policy from the
# same start (thin orange: the policy's deterministic actions fed back through each model, as in
# the policy search). The first target iteration is re-run here from the source's checkpoint
# (12-15 s each); that it is the same iteration as the committed run's is checked against its
# metrics. Re-run on your CPU, its numbers can differ a little from ours: every number the
# reading quotes is printed by the cells.

# %%
if "goal_switching" in transfers:
    seed, (src_task, new_task) = seeds[0], TRANSFERS["goal_switching"]
    gaps, reruns = {}, {}
    # The committed first iterations after the switch, per variant over its seeds; their
    # seed-to-seed standard deviation pooled over the variants (three seeds alone estimate it
    # poorly: one variant's three lie within 13 of each other, while a re-run on another CPU
    # lands 97 away from its seed 0).
    first_returns = {(m, u): [rows[0]["eval_return_mean"] for rows in runs[name, m, u]]
                     for name, m, u in runs if name == "goal_switching"}
    variances = [np.var(v, ddof=1) for v in first_returns.values() if len(v) > 1]
    first_spread = float(np.sqrt(np.mean(variances))) if variances else math.nan
    # the allowed difference: 3 pooled standard deviations (one seed: 10 % of the return)
    tolerance = 3 * first_spread if variances else 0.1 * abs(
        float(np.mean([v[0] for v in first_returns.values()])))


def first_target_iteration(method: str, update: str):
    """The source run at its end (from its checkpoint) and the target run after its first outer
    iteration, re-run here; the re-run is checked against the committed run's first row."""
    source = Path(results_dir) / f"{EXPERIMENT}-{update}" / src_task / key(method, update)
    source = source / f"seed{seed}"
    before = make_algorithm(config(src_task, method, update, seed))
    before.load_state_dict(load_checkpoint(source / "checkpoint.pt")["algorithm"])
    algo = make_algorithm(config(new_task, method, update, seed,
                                 source=os.path.relpath(source)))
    first = algo.iterate()  # the target run's first outer iteration, again
    # The same iteration as the committed run's: bitwise equal only on the CPU that
    # made it, so it is checked against the seed-to-seed spread, never bitwise.
    recorded, again = first_returns[method, update][0], first["eval_return_mean"]
    assert abs(again - recorded) <= tolerance, \
        (f"{method} {update}: the re-run first iteration returns {again:.2f}, the "
         f"committed run {recorded:.2f}: more than {tolerance:.1f} apart (3 seed-to-seed "
         f"standard deviations), so the source checkpoint or the code has changed")
    reruns[method, update] = again, recorded
    return before, algo

# %%
if "goal_switching" in transfers:
    pictures = {}
    print(f"{'method':>9} {'update':>8} | {'real return':>11} {'models: mean':>12} | "
          f"{'endpoint: gap':>13} {'spread':>6}")
    for method in methods:
        for update in UPDATES:
            before, algo = first_target_iteration(method, update)
            new = policy_paths(algo.env, algo.models, algo.policy, algo.task,
                               algo.cfg.budget.horizon)
            src_real, _ = real_path(before.env, before.policy, before.cfg.budget.horizon)
            pictures[method, update] = new, src_real, before.x[:, :2].numpy()
            ends = new.predicted[:, -1, :2]  # where each model says the robot ends
            gap = float((ends - new.real[-1, :2]).norm(dim=1).nanmean())
            spread = float(ends.std(0).norm())
            gaps[method, update] = gap, spread
            print(f"{method:>9} {update:>8} | {new.real_return:11.1f} "
                  f"{float(new.predicted_returns.nanmean()):12.1f} | {gap:13.2f} {spread:6.2f}")

# %%
if "goal_switching" in transfers:
    fig, axes = plt.subplots(len(methods), 2, figsize=(10, 4.4 * len(methods)), squeeze=False)
    for row, method in zip(axes, methods, strict=True):
        for ax, update in zip(row, UPDATES, strict=True):
            new, src_real, data = pictures[method, update]
            ax.scatter(data[:, 0], data[:, 1], s=1, c="0.8", label="source data (real)")
            ax.plot(src_real[:, 0], src_real[:, 1], color="tab:blue", lw=2,
                    label="source policy, real path")
            for i, path in enumerate(new.predicted):
                ax.plot(path[:, 0], path[:, 1], color="tab:orange", lw=0.6, alpha=0.7,
                        label="models' predicted paths" if i == 0 else None)
            ax.plot(new.real[:, 0], new.real[:, 1], color="black", lw=2,
                    label="new policy, real path")
            for goal, marker in ((DIFF_DRIVE_GOALS[src_task], "tab:blue"),
                                 (DIFF_DRIVE_GOALS[new_task], "black")):
                ax.plot(*goal, marker="*", ms=14, color=marker, ls="none")
            ax.set(title=f"{method_label(key(method, update))}, 1st iteration after the switch"
                   f"\nreal return {new.real_return:.0f}, predicted "
                   f"{float(new.predicted_returns.nanmean()):.0f}", xlabel="x", ylabel="y",
                   aspect="equal")
            ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7, loc="lower left")
    fig.suptitle(f"Goal switching (6, −6) → (6, 6), seed {seed}: real paths, and the paths "
                 f"the sampled models predict", fontsize=11)
    fig.tight_layout(rect=(0, 0, 1, 0.975))
    save_figure(fig, "05_goal_switching_paths", out_dir)
    plt.show()
    bnn = [v for k, v in gaps.items() if k[0] != "me_trpo"]
    ens = [v for k, v in gaps.items() if k[0] == "me_trpo"]
    print(f"seed {seed}, models' endpoints after T steps: BNN spread {ranged(s for _, s in bnn)} "
          f"against a gap of {ranged(g for g, _ in bnn)}; ensemble spread "
          f"{ranged(s for _, s in ens)} against {ranged(g for g, _ in ens)}")

# %% [markdown]
# **What to notice.** Grey is everything the dynamics posterior has seen: the source task's
# paths, none of them near the new goal. The new goal lies where there are no data,
# so every model *extrapolates* there. The table above the figure prints, per panel, the gap
# between where the models say the robot ends after T steps and where it really ends (in the
# task's position units; the two goals are 12 apart), and the spread of the models' endpoints
# (the norm of their standard deviation in x and y); the line under the figure gives their
# ranges. A posterior that knows it has not seen the region would spread its samples at least as
# wide as its error. The BNN's thin orange paths lie on top of each other, far from the black
# one: its k samples agree with each other and all miss, online or offline, so the first policy
# on the new task is optimised against one shared, confident extrapolation. The ensemble's five
# paths fan out visibly wider, though still less than they miss (the count printed after this
# reading): the same ordering as notebook 04's calibration check on MuJoCo. The BNN's
# under-dispersion would explain why its online posterior, which starts from those same
# confident samples, gains little after the switch; but the ensemble, wider, gains no more from
# its online update (section 3: a tie too), so the spread alone does not explain the ties.

# %%
if "goal_switching" in transfers:
    narrow = {k: g for k, (g, sp) in gaps.items() if sp < g}
    print(f"models' endpoint spread below their endpoint gap in {len(narrow)} of {len(gaps)} "
          f"panels (seed {seed})")
    # The pictures' first iterations, re-run here, against the committed ones: equal on the
    # CPU that made the committed results, within the seed spread on any other.
    print(f"the first iteration re-run vs committed (seed-to-seed std, pooled over the "
          f"variants: {first_spread:.1f})")
    for (method, update), (again, recorded) in reruns.items():
        print(f"{method:>9} {update:>8}: re-run {again:9.2f}, committed {recorded:9.2f} "
              f"(difference {again - recorded:+.2f})")

# %% [markdown]
# ## 5. Goal switching at the paper's scale: the runs so far
# **In the paper:** the same goal-switching panel, at the appendix table's settings (15 outer
# iterations of 50 TRPO updates, the paper's 10 000-step fit). The package's own paper-profile
# runs of it (`results/transfer-paper-*`, 5 seeds per variant when complete; their schedule is
# in results/README.md) are read here when this notebook runs at another profile, nothing is
# run. The rule is section 3's, fixed before those runs: per seed, the iterations each update
# needs to reach the authors' online level; the claim holds for a method when online needs
# fewer, beyond two standard errors, with every online seed reaching it. A method with fewer
# than two finished seeds in either update gets no verdict.

# %%
paper_gs, paper_claims = {}, {}
if profile != "paper" and "goal_switching" in transfers:
    for method in methods:
        for update in UPDATES:
            base = Path(results_dir) / f"transfer-paper-{update}" / "diff_drive_switched"
            done = sorted(f for f in (base / key(method, update)).glob("seed*")
                          if (f / "DONE").exists())
            if done:
                paper_gs[method, update] = read_runs({0: done})[0]
for method in methods:
    level = (AUTHORS["goal_switching"].get(f"online_{method}") or [(0, math.nan)])[-1][1]
    groups = [paper_gs.get((method, u), []) for u in UPDATES]
    finals = [", ".join(f"{rows[-1]['eval_return_mean']:.0f}" for rows in g) or "none"
              for g in groups]
    line = (f"{plotting.BASE_LABEL[method]}: seeds done offline {len(groups[0])}, online "
            f"{len(groups[1])}; final return offline {finals[0]}, online {finals[1]}")
    if min(len(g) for g in groups) >= 2:
        *needed, saved, saved_se, paper_claims[method] = transfer_claim(
            *(analysis.curve(g)[1] for g in groups), level)
        line += (f"; iterations to {level:g}: offline {needed[0].mean():.1f}, online "
                 f"{needed[1].mean():.1f} (saved {saved:+.1f} ± {saved_se:.1f}): claim "
                 f"{'holds' if paper_claims[method] else 'not shown'}")
    else:
        line += "; no verdict (fewer than two seeds in an update)"
    if paper_gs:
        print(line)
if not paper_gs:
    print("no finished paper-profile goal-switching runs under", Path(results_dir))

# %%
if paper_gs:
    fig, axes = plotting.panels(len(methods))
    for ax, method in zip(axes, methods, strict=True):
        for update in UPDATES:
            style = method_style(key(method, update))
            if (method, update) in paper_gs:
                x, y = analysis.curve(paper_gs[method, update])
                mean_std_curve(ax, x, y, f"{update}, paper ({len(y)} seed"
                               f"{'s' if len(y) > 1 else ''})", alpha=0.15, ddof=1, **style)
            x, y = analysis.curve(runs["goal_switching", method, update])
            ax.plot(x, y.mean(0), color="0.55", ls=style["ls"], lw=1.0,
                    label=f"{update}, quick (mean of {len(y)})")
        plotting.draw_reference(ax, "transfer", "goal_switching",
                                only={key(method, u) for u in UPDATES})
        ax.set(title=f"goal switching, {plotting.BASE_LABEL[method]}",
               ylabel="evaluation return", xlabel="real training transitions on the new task")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6)
    fig.suptitle("Goal switching at the paper's scale (the finished runs) beside quick",
                 fontsize=10)
    fig.tight_layout()
    save_figure(fig, "05_goal_switching_paper", out_dir)
    plt.show()

# %% [markdown]
# **Where a run stalls.** A policy's Gaussian that lies beyond the action bounds has every
# sample clipped to the same action, so the sampled returns no longer depend on it and TRPO's
# likelihood-ratio gradient has nothing to follow. For every finished paper-profile run whose
# final checkpoint is committed, the deterministic policy's real episode says how often some
# action's mean lies more than 2 standard deviations beyond a bound
# (`rombrl_lite.policy_paths.saturation`), and how far it goes (the bounds are ±1).

# %%
if paper_gs:
    saturated = []
    for update in UPDATES:
        for stage, task_name in (("source", "diff_drive"), ("target", "diff_drive_switched")):
            for method in methods:
                base = Path(results_dir) / f"transfer-paper-{update}" / task_name
                for folder in sorted((base / key(method, update)).glob("seed*")):
                    if not ((folder / "DONE").exists() and (folder / "checkpoint.pt").exists()):
                        continue
                    run_cfg = ExperimentConfig.from_dict(read_config(folder)["config"])
                    policy_cfg = resolve(run_cfg).policy
                    policy = new_policy(policy_cfg.kind, get_task(task_name), 0,
                                        **policy_cfg.kwargs())
                    policy.load_state_dict(
                        load_checkpoint(folder / "checkpoint.pt")["algorithm"]["policy"])
                    frac, top = saturation(make_env(task_name), policy, run_cfg.budget.horizon)
                    final = read_metrics(folder / "metrics.csv")[-1]["eval_return_mean"]
                    saturated.append({"method": method, "update": update, "stage": stage,
                                      "seed": run_cfg.seed, "final_return": final,
                                      "saturated_steps": frac, "max_abs_mean": top})
    write_csv(Path(out_dir) / "05_goal_switching_paper_policies.csv", saturated)
    print(f"{'method':>9} {'update':>8} {'stage':>6} {'seed':>4} | {'final return':>12} "
          f"{'steps beyond':>12} {'max |mean|':>10}")
    for r in saturated:
        print(f"{r['method']:>9} {r['update']:>8} {r['stage']:>6} {r['seed']:>4} | "
              f"{r['final_return']:>12.0f} {r['saturated_steps']:>12.0%} "
              f"{r['max_abs_mean']:>10.2f}")

# %% [markdown]
# **What to notice.** Each panel is one method: its paper-profile runs (solid online, dashed
# offline, mean ± std over the finished seeds) against quick's means in grey and the authors'
# points. The paper profile runs 15 iterations where quick runs 8, so its curves go about twice
# as far. The lines above the figure say how many seeds each update has finished; until every
# update of a method has at least two, the claim is not judged for it. The campaign is complete
# (2026-12-24): five seeds of each of the six variants, and the claim is **not shown for any
# method**. BNN+LSTM: no run of either update reaches the authors' online level (−609) within
# 15 iterations (best returns offline −838, −1 421, −986, −614, −652; online −627, −1 025, −984,
# −619, −684), so both updates are censored at 15. The first pair (seed 0) looked like the
# paper's claim (online at about −650 one iteration after the switch, offline stuck near −840);
# seeds 1 and 2 do not, and in seeds 3 and 4 both updates climb alike, to about −615 and −650 to
# −685. BNN+MLP and ME-TRPO: both updates reach the authors' online level (−628 and −619) at
# iteration 0 to 5 after the switch (counted from 0; per seed, BNN+MLP offline 1, 3, 0, 1, 2 and
# online 1, 1, 0, 1, 2, saved +0.4 ± 0.6; ME-TRPO offline 2, 3, 1, 2, 2 and online 2, 5, 1, 2, 3,
# saved −0.6 ± 0.7), and every run of both ends at −598 to −601. The authors' offline runs need
# 9-14, so at the paper's scale, as at quick, the offline update is not the slow one here.
#
# The table above it says where the flat curves come from. The MLP policies (BNN+MLP and
# ME-TRPO) end their source runs saturated: at 21-100 % of the steps (44-100 % in 19 of the 20
# sources) a wheel's mean lies beyond 1 + 2σ, up to 5-11 where the bound is 1, so they drive as
# bang-bang controllers. Both ME-TRPO sources of seed 0 sat at one such controller (−1 342, every
# iteration) for all 15 iterations, and the BNN+MLP sources of seed 0 for their first 5-6; the
# other MLP sources found better ones (−599 to −917). The LSTM policies' means mostly stay
# within about 3.5 (0-9 % of the steps beyond), but seed 2's sources reach 4-5.6 (28 % and 39 %),
# online seed 3's 5.7 (56 %) and offline seed 4's 3.2 (46 %); offline seed 3's and online seed
# 4's sources end at −1 343 and −1 342 with their means within 1.6 and 2.9 (an LSTM source can
# stall unsaturated too), and their fresh targets still climb, to −614 and −684.
# A target starts from a fresh policy, which is why every BNN+MLP and ME-TRPO transfer climbs
# within a few iterations (0-5) even where its source did not: for these two methods the
# comparison measures a fresh search on the source's data more than a posterior carried over.
# Their targets end saturated too (67-76 % of the steps), at a controller that reaches the new
# goal: saturation does not make a policy bad, it keeps it where it is. And a stalled run need
# not be saturated: offline BNN+LSTM seed 1's target stays at −1 421 for its 15 iterations with
# its means within 1.2 (its models agree with the real return, −1 392 to −1 416; the search
# finds nothing better on them), while online BNN+LSTM
# seed 1's target, also stalled, ends beyond the bounds at 61 % of its steps.

# %% [markdown]
# ## Exercises
# Each takes seconds to a couple of minutes at `quick` (the transfer runs are re-used).
#
# **Exercise 1.** Forgetting without replay. After section 1's online update, fit the same
# chain on the new data alone, `naive = chain.fit(x_new, y_new)` (about half a minute), and
# print `naive.mse(x_back, y_back)` and `naive.mse(x_test, y_test)`. Expect the new region to be
# fitted as well as by the online update, and the old region's error to grow by orders of
# magnitude, far more than the online update's few-fold: the replayed half of each minibatch is
# what keeps the old fit.
#
# **Exercise 2.** The gradient identity does not depend on the fit. Set `steps = 200` in section
# 1 (a few seconds; the fit is poor) and re-run its first cell. Expect the printed relative
# gradient gap to stay at rounding level: it is algebra ($\sum_i w_i = 1$), not a property of a
# good posterior. The MSEs of the next cell get worse.
#
# **Exercise 3.** Another seed's picture. In section 4's first cell set `seed = seeds[1]` and
# re-run section 4 (about 1.5 minutes: six first iterations). Expect different paths and
# numbers but the same ordering: the BNN's endpoint spread far below its gap, the ensemble's
# several times wider.
#
# **Exercise 4.** A looser verdict. In section 3's first code cell, after the `analysis.compare`
# line, add `verdicts[name, method] = "ahead" if diff > se else "behind" if diff < -se else
# "tie"` (one standard error instead of two) and re-run it (seconds). Expect about a third of
# the nine pairs to leave "tie", towards "ahead": a hint in the paper's direction, but with no
# effect at all about a third of nine pairs would pass a one-SE bar by chance.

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
# # 04 · MuJoCo locomotion: does Bayes-adaptive policy optimisation save real samples?
#
# The paper's second question (docs/method.md §1): does planning with a posterior over
# dynamics (root sampling, notebook 02) and a history-based LSTM policy (recurrent TRPO,
# notebook 03) reduce the number of **real** environment steps a robot needs? This notebook
#
# 1. walks through **one outer iteration of RoMBRL by hand**, step by step, on a tiny budget;
# 2. runs the paper's methods on its four forward tasks (Swimmer, Hopper, Half Cheetah, Ant):
#    the online variants of its forward figure, and model-free TRPO and PPO;
# 3. compares them with the authors' curves at equal **training transitions** (the authors'
#    x-axis) and states, per task and method, how close we get;
# 4. checks how well the dynamics posterior knows what it does not know (BNN vs ensemble);
# 5. checks the paper's claim: **model-free methods need at least 10x more real steps.**

# %% tags=["parameters"]
profile: str = "quick"
seeds: list[int] | None = None  # None: by profile (smoke [0]; quick and paper [0, 1, 2])
tasks: list[str] = ["swimmer", "hopper", "half_cheetah", "ant"]
out_dir: str | None = None  # None: ../figures (smoke: _build/smoke/figures, git-ignored)
results_dir: str | None = None  # None: ../results (smoke: _build/smoke/results, git-ignored)
workers: int | None = None  # None: one single-thread worker per core
backend: str = "pool"  # "pool" (local processes), "serial" or "ray"
require_claim: bool | None = None  # None: by profile (see "The claim"); True/False: assert or not
require_fidelity: bool | None = None  # None/False: not asserted; True: ours/authors at least 0.8

# %%
from rombrl_lite.notebooks import notebook_dirs
from rombrl_lite.profiles import by_profile, check_profile

check_profile(profile)
out_dir, results_dir = notebook_dirs(profile, out_dir, results_dir)
if seeds is None:
    seeds = by_profile(profile, smoke=[0], quick=[0, 1, 2], paper=[0, 1, 2])
seeds = list(seeds)
if not seeds or not tasks:
    raise ValueError(f"need at least one seed and one task, got seeds={seeds!r}, tasks={tasks!r}")
# smoke (CI): ONE task (Hopper when it is in `tasks`), every method, one seed
smoke_task = "hopper" if "hopper" in tasks else tasks[0]
tasks = by_profile(profile, smoke=[smoke_task], quick=list(tasks), paper=list(tasks))
MB = ("online_bnn_lstm", "online_bnn_mlp", "online_me_trpo")  # the forward figure's variants
MF = ("trpo", "ppo")  # model-free, on the real env
ABLATION_TASK = "half_cheetah" if "half_cheetah" in tasks else tasks[0]
EXPERIMENT = f"forward-{profile}"  # results/<EXPERIMENT>/<task>/<method>/seed<N>
print(f"profile {profile}: tasks {tasks}, seeds {seeds}; 5x-samples ablation on {ABLATION_TASK}")

# %%
# ruff: noqa: E402  (a notebook: imports come after the papermill parameters cell)
import math
import time
from pathlib import Path

import matplotlib.pyplot as plt
import mujoco
import numpy as np
import torch
from IPython.display import Markdown, display

from rombrl_lite import analysis, plotting, set_threads
from rombrl_lite.algorithms import rombrl
from rombrl_lite.config import PAPER_TABLE, ExperimentConfig, resolve
from rombrl_lite.loop import Timer
from rombrl_lite.plotting import mean_std_curve, method_label, method_style, save_figure
from rombrl_lite.results import read_runs, write_table
from rombrl_lite.simulate import simulate
from rombrl_lite.sweep import sweep

VERSION_NOTE = (f"ours: rllab-style centre-of-mass envs on MuJoCo {mujoco.__version__}; "
                f"{plotting.REFERENCE_NOTE}")
set_threads(1)  # this kernel's own fits (by hand, the spread experiment): one core; the sweep's
#                 workers take one thread each on the others

# %% [markdown]
# ## The methods (docs/method.md §2)
#
# | method | dynamics posterior | policy | posterior update |
# |---|---|---|---|
# | `online_bnn_lstm` (RoMBRL) | 20 SGHMC samples (nb. 01) | LSTM $\pi(a\mid h_t, s_t)$ | online |
# | `online_bnn_mlp` (myopic RoMBRL) | 20 SGHMC samples | MLP $\pi(a\mid s_t)$ | online |
# | `online_me_trpo` (ME-TRPO) | 5 networks trained by Adam | MLP | online |
# | `trpo`, `ppo` | none: model-free on the real env | MLP | - |
#
# "Online" is the paper's continual posterior update (docs/method.md §5, notebook 05): each
# iteration starts from the previous samples and trains on half old, half new data. The
# `bnn_lstm`, `bnn_mlp` and `me_trpo` methods refit from the whole data set instead.

# %% [markdown]
# ## One outer iteration by hand
# Everything below is one call of `ModelBased.iterate()`, taken apart on a tiny (smoke)
# budget: Hopper, online BNN+LSTM, 100 training transitions. First, build the algorithm.

# %%
by_hand = rombrl(ExperimentConfig("hopper", "online_bnn_lstm", "smoke", seed=seeds[0]))
print(type(by_hand.dynamics).__name__, "dynamics,", type(by_hand.policy).__name__)
print("budget:", by_hand.cfg.budget)

# %% [markdown]
# **Step 1, collect.** Whole episodes with the original code's exploration noise
# $a = \mathrm{clip}(\mu(h, s) + \sigma\varepsilon)$, $\sigma = 3\,U(0, 1)$: the first `rollout`
# transitions become training data $D$, the next `holdout` transitions are held out to check
# the model.

# %%
held_out, explore_return = by_hand.collect_real_data()
print(f"D: x = [s, a] {tuple(by_hand.x.shape)}, y = s' {tuple(by_hand.y.shape)}; "
      f"start states {tuple(by_hand.starts.shape)}")
print(f"held out: {held_out.n_episodes} episode(s), {held_out.n_steps} transitions")
print(f"real steps so far {by_hand.real_steps}, training transitions {by_hand.train_transitions}")

# %% [markdown]
# **Step 2, fit the posterior** $p(\theta \mid D)$ by SGHMC (notebook 01), then check it on the
# held-out transitions: negative log predictive density, explained variance of the state
# change, and how far the samples spread compared with their error.

# %%
by_hand.models = by_hand.fit_dynamics()
checks = by_hand.check_models(held_out)
print(f"{len(by_hand.models)} posterior samples; held-out NLL {checks['model_nll']:.2f}, "
      f"explained variance {checks['ev1_mean']:.2f}, spread / error (1 step) "
      f"{checks['spread_ratio_h1']:.2f}")

# %% [markdown]
# **Step 3, root-sampled fictitious rollouts** (notebook 02). Each simulated trajectory starts
# from a real initial state and keeps the model drawn at its root: the model index is constant
# along every row.

# %%
T = by_hand.cfg.budget.horizon
sim = simulate(by_hand.models, by_hand.policy, by_hand.task, by_hand.starts.repeat(6, 1), T,
               "per_trajectory", generator=torch.Generator().manual_seed(0))
print("model index of 6 trajectories, first 8 steps:\n", sim.model_index[:, :8])
assert (sim.model_index == sim.model_index[:, :1]).all()
print("simulated return of each:", sim.batch.episode_returns().round(decimals=1).tolist())

# %% [markdown]
# **Step 3, continued: the policy search.** Up to `inner` TRPO updates (notebook 03) on such
# batches, the policy scored every few updates by its mean model return from fixed real start
# states, the best one kept.

# %%
search = by_hand.optimise_policy(by_hand.models, Timer())
print(search)

# %% [markdown]
# **Step 4, evaluate** the deterministic policy on the real environment. That is one outer
# iteration; `rombrl_lite.experiment.run` repeats it `outer` times, with a checkpoint after each.

# %%
print(by_hand.evaluate(by_hand.policy), "; real steps now", by_hand.real_steps)

# %% [markdown]
# ## The environments (docs/method.md §6)
# The paper uses ME-TRPO's rllab **centre-of-mass** envs: the observation holds the position
# and velocity of the robot's centre of mass, every reward is a function $r(s, a, s')$ of the
# observation, so the same function scores real and simulated steps. The authors ran them on
# MuJoCo 1.31; ours are gymnasium's models on MuJoCo 4, edited to rllab's settings where they
# differ (swimmer actuators, Ant contacts; docs/method.md §6.5). Contact and solver physics
# changed between the versions: **compare shapes and orderings, not absolute returns.**

# %% [markdown]
# ## Budgets of this profile (docs/method.md §7)
# `paper` is the appendix table exactly. `quick` runs the paper's data per iteration (2000
# training + 1000 held-out real transitions; Ant 4000 + 1000; the paper's simulated samples)
# for as many iterations as the authors' reference point needs (20k training transitions; Ant
# 50k), with at most 20 TRPO updates per policy search and 2x256 dynamics networks.

# %%
def budget_row(task: str) -> str:
    cfg = ExperimentConfig(task, "online_bnn_mlp", profile)
    b, d = cfg.budget, resolve(cfg).dynamics
    mf = ExperimentConfig(task, "trpo", profile).budget
    return (f"| {task} | {b.horizon} | {d.scale:g} | {b.rollout} + {b.holdout} | {b.outer} | "
            f"{b.samples} | {b.inner} | {'x'.join(map(str, d.hidden))} | {d.adam_steps} / "
            f"{d.burn_in} / {d.thinning} x {d.num_samples} | {mf.outer} x {mf.rollout} |")


display(Markdown("| task | T | scale | real / iteration (train + held out) | Outer | Samples | "
                 "Inner | dynamics net | Adam / burn-in / thinning x k | model-free |\n"
                 "|" + "---|" * 10 + "\n" + "\n".join(budget_row(t) for t in tasks)))

# %% [markdown]
# ## The sweep
# One single-thread worker per core (`rombrl_lite.sweep`); finished runs (`DONE`) are re-used,
# so re-running the notebook only plots. The 5x-samples ablation of online BNN+MLP runs on one
# task.

# %%
configs = {(task, method): [ExperimentConfig(task, method, profile, s, experiment=EXPERIMENT)
                            for s in seeds] for task in tasks for method in MB + MF}
configs[ABLATION_TASK, "online_bnn_mlp_x5"] = [
    ExperimentConfig(ABLATION_TASK, "online_bnn_mlp", profile, s, experiment=EXPERIMENT,
                     samples_multiplier=5) for s in seeds]
flat = [c for group in configs.values() for c in group]
start = time.perf_counter()
folders = iter(sweep(flat, results_dir, backend=backend, workers=workers))
runs = read_runs({key: [next(folders) for _ in group] for key, group in configs.items()},
                 expect_rows={key: group[0].budget.outer for key, group in configs.items()})
print(f"{len(flat)} runs ready in {time.perf_counter() - start:.0f} s; "
      f"{sum(rows[-1]['wall_s'] for g in runs.values() for rows in g) / 60:.0f} CPU-minutes")

# %% [markdown]
# ## 1. The model-based methods at equal training transitions
# Mean ± std over seeds of the evaluation return (deterministic policy, 5 real episodes from
# fixed start states) against the real **training** transitions, the authors' axis. Hollow
# markers, dotted: the authors' curves for the same variants (their online BNN+MLP is their
# 5x-samples run). Our runs also spent held-out and evaluation steps (table below).

# %%
fig, axes = plotting.panels(len(tasks))
for ax, task in zip(axes, tasks, strict=True):
    ys = []
    for method in MB:
        x, y = analysis.curve(runs[task, method])
        mean_std_curve(ax, x, y, method_label(method), **method_style(method))
        ys.append(y.mean(0))
    plotting.draw_reference(ax, "forward", task, only=set(MB))
    ax.set_xlim(0, max(x.max(), 2.2e4))
    authors = [np.array(p)[:, 1] for m, p in plotting.reference_points("forward", task).items()
               if m in MB]
    plotting.robust_ylim(ax, ys, extra=authors)
    ax.set(title=f"{task} (T = {PAPER_TABLE.get(task, (0,))[0]})", ylabel="evaluation return",
           xlabel="real training transitions")
    ax.grid(alpha=0.3)
fig.suptitle(f"Model-based methods: profile {profile}, seeds {seeds}", fontsize=11)
fig.tight_layout()
plotting.legend_below(fig, axes, VERSION_NOTE)
save_figure(fig, "04_model_based", out_dir)
plt.show()

# %% [markdown]
# **What to notice.** The three online variants against the authors' at equal training data.
# Where our curves lie below theirs, the table of the next section says by how much, at the
# authors' reference point.

# %% [markdown]
# ## 2. How close to the authors: ours / authors at their reference point
# Per task and variant: our mean return at 20k training transitions (Ant: 50k; the first
# iteration at or past it), the authors' value there, and the ratio. The rule, fixed before
# the runs: a variant reproduces when the ratio is at least **0.8**. Our BNN+MLP runs the
# paper's table's samples (1x), the authors' forward BNN+MLP curve is their 5x-samples run:
# that row is a stricter test, and the 5x ablation below compares like with like.

# %%
REFERENCE_X = {"ant": 50_000}
fidelity = []
for task in tasks:
    theirs = plotting.reference_points("forward", task)
    at = REFERENCE_X.get(task, 20_000)
    for method in MB:
        ours, std, reached = analysis.value_at(runs[task, method], at)
        real = analysis.value_at(runs[task, method], at, y="real_steps")[0]
        value = dict(theirs.get(method, [])).get(at, math.nan)
        fidelity.append(dict(task=task, method=method, train_transitions=reached,
                             real_steps=real, ours=round(ours, 1), ours_std=round(std, 1),
                             authors=value, ratio=round(ours / value, 2) if value else math.nan))
display(Markdown("| task | variant | training transitions (all real steps) | ours (± std) | "
                 "authors | ours / authors |\n|---|---|---|---|---|---|\n" + "\n".join(
                     f"| {r['task']} | {r['method']} | {r['train_transitions']:,.0f} "
                     f"({r['real_steps']:,.0f}) | {r['ours']} ± {r['ours_std']} | "
                     f"{r['authors']} | **{r['ratio']}** |" for r in fidelity)))
write_table(Path(out_dir) / "04_fidelity.csv", fidelity)
short = [f"{r['task']}/{r['method']} {r['ratio']}" for r in fidelity if not r["ratio"] >= 0.8]
print("below 0.8 of the authors:", ", ".join(short) or "none")
if require_fidelity:
    assert not short, f"ours / authors < 0.8: {short}"

# %% [markdown]
# ## 3. Does the posterior know what it does not know?
# Root sampling only adds robustness where the k sampled models disagree about their mistakes.
# Per outer iteration, on the held-out real episodes (`rombrl_lite.calibration`): the spread of
# the models' predictions divided by the error of their mean, after 1 and 10 steps from true
# states with the recorded actions (1 = calibrated, far below 1 = over-confident), and the
# explained variance of the reward's dimension (the centre-of-mass velocity).

# %%
fig, axes = plt.subplots(len(tasks), 3, figsize=(13, 2.6 * len(tasks)), squeeze=False)
for row, task in zip(axes, tasks, strict=True):
    for method in ("online_bnn_mlp", "online_me_trpo"):
        for ax, column in zip(row, ("spread_ratio_h1", "spread_ratio_h10", "ev1_reward"),
                              strict=True):
            x, y = analysis.curve(runs[task, method], y=column)
            mean_std_curve(ax, x, y, method_label(method), **method_style(method))
    for ax, title in zip(row, ("spread / error, 1 step", "spread / error, 10 steps",
                               "explained variance, reward dim."), strict=True):
        ax.set(title=f"{task}: {title}", xlabel="training transitions")
        ax.grid(alpha=0.3)
    row[0].axhline(1.0, color="k", lw=0.8, ls=":")
    row[1].axhline(1.0, color="k", lw=0.8, ls=":")
fig.tight_layout()
plotting.legend_below(fig, list(axes[0]), ncol=2)
save_figure(fig, "04_calibration", out_dir)
plt.show()

# %%
calib = []
for task in tasks:
    for method in MB:
        last = [rows[-1] for rows in runs[task, method]]
        calib.append({"task": task, "method": method} | {
            k: round(float(np.nanmean([r[k] for r in last])), 3) for k in (
                "ev1_mean", "ev1_reward", "err_h1", "err_h10", "spread_ratio_h1",
                "spread_ratio_h10", "sim_out_of_range")})
display(Markdown("Last iteration, mean over seeds:\n\n| task | method | EV | EV reward dim. | "
                 "err 1 | err 10 | spread/err 1 | spread/err 10 | sim. out of range |\n|"
                 + "---|" * 9 + "\n" + "\n".join("| " + " | ".join(str(v) for v in r.values())
                                                 + " |" for r in calib)))
write_table(Path(out_dir) / "04_calibration.csv", calib)

# %% [markdown]
# **What to notice.** If the spread / error ratios sit far below 1, the samples agree with each
# other much more than with the truth: root sampling then adds little robustness, whatever
# the paper's theory. The next cell measures which sampler settings move that ratio.

# %% [markdown]
# ### What changes the spread
# One fixed Hopper data set (exploration data of 4 iterations: 8000 training, 1000 held-out
# transitions) and the quick BNN, refitted with one setting changed at a time: the tempering
# `scale` (the chain samples $p(\theta|D)^{\text{scale}}$: smaller is wider), the thinning, the
# step size. (Cached in `results_dir`.)

# %%
from rombrl_lite.algorithms import transitions
from rombrl_lite.bnn import BNN
from rombrl_lite.calibration import calibration_metrics
from rombrl_lite.envs import get_task, make_env
from rombrl_lite.loop import new_policy
from rombrl_lite.results import read_metrics
from rombrl_lite.rollout import collect
from rombrl_lite.trajectories import split_steps

VARIANTS = {"quick defaults": {}, "scale 1": {"scale": 1.0}, "scale 0.2": {"scale": 0.2},
            "thinning 200": {"thinning": 200}, "step size 4e-3": {"sghmc_lr": 4e-3}}


def spread_experiment() -> list[dict]:
    env, task = make_env("hopper"), get_task("hopper")
    n_train = by_profile(profile, smoke=200, quick=8000, paper=8000)
    batch = collect(env, new_policy("mlp", task, 0), 100, min_steps=n_train + 1000,
                    exploration="paper", seed=7)
    train, held = split_steps(batch, n_train, 1000)
    base = resolve(ExperimentConfig("hopper", "online_bnn_mlp", profile)).dynamics
    rows = []
    for name, change in VARIANTS.items():
        models = BNN(14, 11, type(base)(**{**base.__dict__, **change}), seed=0).fit(
            *transitions(train))
        m = calibration_metrics(models, held, task.reward_dims)
        rows.append({"variant": name, **{k: round(m[k], 3) for k in (
            "ev1_mean", "ev1_reward", "spread_ratio_h1", "spread_ratio_h10")}})
    return rows


cache = Path(results_dir) / f"04_spread-{profile}" / "spread.csv"
if not cache.exists():
    cache.parent.mkdir(parents=True, exist_ok=True)
    write_table(cache, spread_experiment())
spread_rows = read_metrics(cache)
display(Markdown("| variant | EV | EV reward dim. | spread/err 1 step | spread/err 10 steps |\n"
                 "|---|---|---|---|---|\n" + "\n".join(
                     "| " + " | ".join(str(v) for v in r.values()) + " |" for r in spread_rows)))

# %% [markdown]
# **What to notice.** A smaller `scale` (a flatter, wider tempered posterior) is the lever that
# moves the spread towards the error; thinning and step size move it little. The paper's
# `scale` (5, Ant 25) makes the posterior *sharper*, not wider. *Try this:* rerun a task with
# `--option scale=1` and compare its spread ratio and return with the default.

# %% [markdown]
# ## 4. Ablation: 5x more simulated samples per TRPO iteration
# The paper reruns online BNN+MLP with 5x the simulated samples per TRPO update (50k instead
# of 10k on Half Cheetah) and finds it closes the gap to BNN+LSTM. Same real data; thin: 5x.
# The authors' values are at 80k training transitions, past our budget at `quick`.

# %%
fig, ax = plt.subplots(figsize=(6.5, 4))
for method in ("online_bnn_mlp", "online_bnn_mlp_x5", "online_bnn_lstm"):
    x, y = analysis.curve(runs[ABLATION_TASK, method])
    mean_std_curve(ax, x, y, method_label(method), **method_style(method))
plotting.draw_reference(ax, "ablation_samples", ABLATION_TASK)
plotting.draw_reference(ax, "forward", ABLATION_TASK, only={"online_bnn_mlp"})
ax.set(title=f"{ABLATION_TASK}: 1x vs 5x simulated samples", ylabel="evaluation return",
       xlabel="real training transitions")
ax.grid(alpha=0.3)
ax.legend(fontsize=8, loc="lower right")
fig.tight_layout()
save_figure(fig, "04_ablation_samples", out_dir)
plt.show()

# %% [markdown]
# ## 5. Model-based against model-free, and the claim
# The model-free methods are measured both ways: the deterministic policy on fixed start
# states (`eval_return_mean`, how every method here is judged) and rllab's `AverageReturn`, the
# mean return of the stochastic training episodes (`train_return_mean`, what the authors'
# model-free curves show). The claim, per task: $R^*$ = the best mean return of any model-based
# method, $S_{mb}$ = the training transitions at which it first reaches $R^*$, $S_{mf}$ = the
# training transitions at which a model-free method first reaches $R^*$ (if none does within
# its budget, its budget: a lower bound, "≥"); the claim holds if $S_{mf}/S_{mb} \ge 10$.

# %%
fig, axes = plotting.panels(len(tasks))
claims = []
for ax, task in zip(axes, tasks, strict=True):
    mb = {m: analysis.curve(runs[task, m]) for m in MB}
    for method, (x, y) in mb.items():
        mean_std_curve(ax, x, y, method_label(method), **method_style(method))
    for method in MF:
        for column, alpha in (("eval_return_mean", 0.2), ("train_return_mean", 0.0)):
            x, y = analysis.curve(runs[task, method], y=column)
            line = mean_std_curve(ax, x, y, method_label(method) + (
                "" if alpha else ", training batch"), alpha=alpha, **method_style(method))
            line.set_linestyle("-" if alpha else ":")
    plotting.draw_reference(ax, "model_free", task)
    theirs = plotting.reference_points("model_free", task)
    ours = analysis.sample_complexity(mb, {m: analysis.curve(runs[task, m]) for m in MF})
    batch = analysis.sample_complexity(mb, {m: analysis.curve(runs[task, m],
                                                              y="train_return_mean") for m in MF})
    authors = analysis.sample_complexity(mb, theirs)
    claims.append({"task": task, "R_star": round(ours["R_star"], 1), "best_mb": ours["best_mb"],
                   "S_mb": ours["S_mb"]} | {f"{k}_{n}": v[n] for k, v in (
                       ("ours", ours), ("ours_batch", batch), ("authors", authors))
                       for n in ("mf", "S_mf", "kind", "ratio", "holds")})
    ax.axhline(ours["R_star"], color="k", ls=":", lw=1)
    # model-free returns start far below (Hopper's training batch near -2300): cut the y axis
    # at the model-based curves' range (and the authors' points), so their shape stays legible
    if plotting.floor_ylim(ax, [y.mean(0) for _, y in mb.values()]
                           + [np.array(pts)[:, 1] for pts in theirs.values()]):
        ax.annotate("y axis cut: model-free curves start below", (0.98, 0.02),
                    xycoords="axes fraction", ha="right", fontsize=7, color="0.4")
    ax.set(title=f"{task}: S_mf/S_mb {analysis.ratio_text(ours['ratio'], ours['kind'])} "
                 f"(ours), {analysis.ratio_text(authors['ratio'], authors['kind'])} (authors')",
           xscale="log", xlabel="real training transitions (log)", ylabel="return")
    ax.grid(alpha=0.3, which="both")
fig.suptitle(f"Model-based vs model-free: profile {profile}, seeds {seeds}", fontsize=11)
fig.tight_layout()
plotting.legend_below(fig, axes, VERSION_NOTE)
save_figure(fig, "04_model_based_vs_free", out_dir)
plt.show()

# %%
def claim_cell(c: dict, source: str) -> str:
    return f"{c[f'{source}_mf']} {analysis.ratio_text(c[f'{source}_ratio'], c[f'{source}_kind'])}"


display(Markdown("| task | R* (method) | S_mb | vs our MF (deterministic) | vs our MF (training "
                 "batch) | vs the authors' MF |\n|---|---|---|---|---|---|\n" + "\n".join(
                     f"| {c['task']} | {c['R_star']} ({c['best_mb']}) | {c['S_mb']:,.0f} | "
                     + " | ".join(claim_cell(c, s) for s in ("ours", "ours_batch", "authors"))
                     + " |" for c in claims)))
write_table(Path(out_dir) / "04_sample_complexity.csv", claims)

# %% [markdown]
# **Rule.** `paper` asserts the claim against the authors' model-free curves and against ours
# on every task. `quick` prints the verdicts and asserts nothing: it was first written to assert
# the claim against the authors' curves, and at the authors' budget our Swimmer runs fail it
# (our best model-based Swimmer return is far below the authors', so their model-free curve
# reaches it early); a reproduction reports that, it does not hide it. Our PPO and TRPO on
# MuJoCo 4 are also much stronger than the authors' rllab baselines. `smoke` learns nothing;
# `require_claim` overrides every profile.

# %%
required = {"authors": profile == "paper", "ours": profile == "paper"}
if require_claim is not None:
    required = dict.fromkeys(required, bool(require_claim))
for source, needed in required.items():
    failed = [c["task"] for c in claims if c[f"{source}_holds"] is False]
    verdict = f"FAILS on {failed}" if failed else "holds on every task"
    print(f"vs {source} model-free: the 10x claim {verdict}" + ("" if needed else
                                                                " (not asserted here)"))
    assert not (needed and failed), f"10x claim vs {source} model-free fails on {failed}"

# %% [markdown]
# ## 6. `paper` and `quick` at equal x
# The first 10 outer iterations of the `paper` profile (2x1024 networks, the paper's 10 000-step
# fit, 100 TRPO updates) for online BNN+MLP on Hopper and Half Cheetah, seeds 0 and 1, beside
# `quick`: do the laptop runs tell the same story as the paper's settings at equal data? The
# paper runs' summaries are read from `results/forward-paper` and drawn when present (the
# dashed mean over the iterations every paper seed has, a thin line per seed). The rule,
# at the authors' reference x (10 000 and 20 000 training transitions): `quick` and `paper`
# are *not distinguishable* where the difference of their means is within two standard errors
# over the seeds (`analysis.compare`; with a single seed on either side the error is unknown:
# then no verdict). With 2 paper seeds against 3 quick ones this is weak evidence either way.

# %%
paper_runs = {}
for task in ("hopper", "half_cheetah"):
    folders_ = [Path(results_dir) / "forward-paper" / task / "online_bnn_mlp" / f"seed{s}"
                for s in (0, 1)]
    found = [f for f in folders_ if (f / "metrics.csv").exists()]
    if found and task in tasks:
        paper_runs[task] = read_runs({task: found})[task]
if paper_runs:
    fig, axes = plotting.panels(len(paper_runs))
    for ax, (task, group) in zip(axes, paper_runs.items(), strict=True):
        for name, g, style in (("quick", runs[task, "online_bnn_mlp"], "-"),
                               ("paper", group, "--")):
            x, y = analysis.curve(g)
            line = mean_std_curve(ax, x, y, f"online BNN+MLP, {name} ({len(g)} seeds)")
            line.set_linestyle(style)
        for i, rows in enumerate(group):  # each paper seed alone: one being resumed is shorter
            x, y = analysis.curve([rows])
            ax.plot(x, y[0], color=line.get_color(), lw=0.8, alpha=0.7,
                    label="paper, each seed" if i == 0 else None)
        plotting.draw_reference(ax, "forward", task, only={"online_bnn_mlp"})
        ax.set(title=task, xlabel="real training transitions", ylabel="evaluation return")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, "04_paper_vs_quick", out_dir)
    plt.show()
    for task, group in paper_runs.items():
        theirs = dict(plotting.reference_points("forward", task).get("online_bnn_mlp", []))
        for at in (10_000, 20_000):
            paper, reached = analysis.values_at(group, at)
            quick, quick_reached = analysis.values_at(runs[task, "online_bnn_mlp"], at)
            if paper is None or quick is None:
                alone = [f"{v[0]:.1f}" for v in (analysis.values_at([r], at)[0] for r in group)
                         if v is not None]
                print(f"{task} at {at:,}: not reached by every run (paper runs {reached:,.0f}, "
                      f"quick runs {quick_reached:,.0f}); the paper seeds that reach it: "
                      f"{', '.join(alone) or 'none'} (no verdict)")
                continue
            diff, se, verdict = analysis.compare(quick, paper)
            verdict = ("no verdict (1 seed)" if math.isnan(se) else
                       "not distinguishable" if verdict == "tie" else f"paper {verdict}")
            print(f"{task} at {at:,}: quick {quick.mean():.1f} (std {quick.std(ddof=1):.1f}, "
                  f"{quick.size} seeds), paper {paper.mean():.1f} ({paper.size} seed(s)), "
                  f"authors {theirs.get(at, math.nan):.0f}; paper − quick {diff:+.1f} "
                  f"± {se:.1f} (SE): {verdict}")
else:
    print("no paper-profile runs under", Path(results_dir) / "forward-paper")

# %% [markdown]
# ## Summary
# Final returns per task and method (mean ± std over seeds), with both x-axes: training
# transitions (the authors' axis) and all real steps (training, held-out, evaluation).
# Written to `04_summary.csv`.

# %%
summary = []
for (task, method), group in runs.items():
    final = np.array([rows[-1]["eval_return_mean"] for rows in group])
    summary.append(dict(task=task, method=method, seeds=len(group),
                        final_return_mean=round(float(final.mean()), 2),
                        final_return_std=round(float(final.std()), 2),
                        train_transitions=group[0][-1]["train_transitions"],
                        real_steps=round(float(np.mean([r[-1]["real_steps"] for r in group])))))
write_table(Path(out_dir) / "04_summary.csv", summary)
display(Markdown("| task | method | final return | training transitions | all real steps |\n"
                 "|---|---|---|---|---|\n" + "\n".join(
                     f"| {r['task']} | {r['method']} | {r['final_return_mean']} ± "
                     f"{r['final_return_std']} | {r['train_transitions']:,} | "
                     f"{r['real_steps']:,} |" for r in summary)))

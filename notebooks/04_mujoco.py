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
# The paper's second question (docs/method.md §1, Q2): does planning with a posterior over
# dynamics (root sampling, notebook 02) and a history-based LSTM policy (recurrent TRPO,
# notebook 03) reduce the number of **real** environment steps a robot needs? The paper answers
# with its MuJoCo experiments: learning curves of its variants on Swimmer, Hopper, Half Cheetah
# and Ant, a 5x-samples ablation, and a comparison with model-free TRPO and PPO. This notebook
# runs each of them at the `quick` profile and reads each result.
#
# ## The algorithm: the paper's Algorithm 2
# RoMBRL's outer loop (docs/method.md §2.2); the arrows say where each line runs below.
#
# ```
# D ← ∅;  π ← a fresh policy                        → by hand: make_algorithm(cfg)
# for l = 0, 1, …, Outer − 1:                       → "The sweep": experiment.run, every run
#   1. collect   π + exploration noise on the real  → by hand, step 1: collect_real_data()
#                env; D ← D ∪ new transitions
#   2. fit       θ_1..θ_k ~ p(θ | D) by SGHMC       → by hand, step 2: fit_dynamics();
#                (ME-TRPO: k nets trained by Adam)     checked in section 3
#   3. optimise  ≤ Inner TRPO steps, each on a      → by hand, step 3: simulate(...,
#                batch of simulated trajectories       "per_trajectory"), optimise_policy()
#                with a model drawn at each root;
#                every 5 steps score π on all k
#                models and keep the best
#   4. evaluate  the deterministic π on the real    → by hand, step 4: evaluate(); its rows
#                env: one metrics row                  are sections 1, 2, 4 and 5
# ```
#
# ME-TRPO (the paper's Algorithm 1, docs/method.md §2.3) is the same loop with k = 5
# independently trained networks in step 2.
#
# ## The quantities reported, as equations
# **In the paper:** its MuJoCo figures plot the return against real training transitions; the
# paper reports no other quantity, so every one below but the return is this package's.
# $\bar R_m(x)$ is method $m$'s evaluation return (deterministic policy, 5 real episodes),
# averaged over seeds, at the first outer iteration whose real **training** transitions reach
# $x$ (the authors' x-axis, docs/method.md §7.3).
#
# * **Fidelity** (section 2):
#   $\rho_m = \bar R_m(x_{\mathrm{ref}}) \,/\, R^{\mathrm{authors}}_m(x_{\mathrm{ref}})$ with
#   $x_{\mathrm{ref}}$ = 20 000 (Ant 50 000); a variant *reproduces* when $\rho_m \ge 0.8$.
# * **The 10x claim** (section 5): $R^* = \max_{m \in \mathrm{MB}} \max_l \bar R_m(x_l)$, reached
#   by the model-based method $m^*$; $S_{mb} = \min\{x_l : \bar R_{m^*}(x_l) \ge R^*\}$;
#   $S_{mf} = \min_{m \in \mathrm{MF}} \min\{x : \bar R_m(x) \ge R^*\}$ (a model-free method
#   that never reaches $R^*$ counts with its budget, a lower bound "≥"). The claim holds on a
#   task when $S_{mf} / S_{mb} \ge 10$.
# * **Spread / error** at horizon $H$ (section 3): from true held-out states, each of the $k$
#   models is run $H$ steps with the recorded actions to $\hat s^{(i)}_j$; with $\bar s_j$ their
#   mean, $s_j$ the truth and $\sigma_d^2$ the variance of the true $H$-step change,
#   $$\frac{\text{spread}}{\text{error}}\bigg|_H = \left(
#     \frac{\sum_d \mathbb{E}_j \operatorname{Var}_i \hat s^{(i)}_{jd} \,/\, \sigma_d^2}
#          {\sum_d \mathbb{E}_j (\bar s_{jd} - s_{jd})^2 \,/\, \sigma_d^2}\right)^{1/2}:$$
#   1 when the models disagree as much as they are wrong, far below 1 when over-confident.
# * **Explained variance** of the one-step state change $\Delta$:
#   $\mathrm{EV}_d = 1 - \operatorname{Var}(\Delta_d - \hat\Delta_d) / \operatorname{Var}(\Delta_d)$
#   (1: perfect; 0: no better than the mean change). **Out of range**: the fraction of
#   simulated states farther than twice the data range's half-width from its centre.
#
# Standard deviations over seeds are sample standard deviations (ddof = 1) everywhere.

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
from rombrl_lite.figures import notebook_dirs
from rombrl_lite.profiles import by_profile, check_profile, check_seeds

check_profile(profile)
out_dir, results_dir = notebook_dirs(profile, out_dir, results_dir)
if seeds is None:
    seeds = by_profile(profile, smoke=[0], quick=[0, 1, 2], paper=[0, 1, 2])
seeds = check_seeds(seeds)
if not tasks:
    raise ValueError(f"need at least one task, got tasks={tasks!r}")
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
from matplotlib.ticker import LogLocator, NullFormatter

from rombrl_lite import analysis, plotting, set_threads
from rombrl_lite.algorithms import Timer
from rombrl_lite.config import ExperimentConfig, resolve
from rombrl_lite.envs import get_task
from rombrl_lite.experiment import check_config, make_algorithm
from rombrl_lite.plotting import mean_std_curve, method_label, method_style, save_figure
from rombrl_lite.results import ConfigMismatch, check_same_config, read_runs, write_csv
from rombrl_lite.rollout import simulate
from rombrl_lite.sweep import sweep

VERSION_NOTE = (f"ours: rllab-style centre-of-mass envs on MuJoCo {mujoco.__version__}; "
                f"{plotting.REFERENCE_NOTE}")
set_threads(1)  # this kernel's own fits (by hand, the spread experiment): one core; the sweep's
#                 workers take one thread each on the others


def label(method: str) -> str:
    """'online BNN+MLP, 5x samples' for a method key (no '(ours)')."""
    return method_label(method).removesuffix(" (ours)")


def table(header: list[str], rows: list[list]) -> Markdown:
    """A Markdown table a person reads (rendered in Jupyter and on GitHub)."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return Markdown("\n".join(lines + ["| " + " | ".join(map(str, r)) + " |" for r in rows]))


# %% [markdown]
# ## The methods (docs/method.md §2.1)
# **In the paper:** the variants drawn in each of its MuJoCo figures: RoMBRL itself (a BNN
# posterior with a history-based LSTM policy, Algorithm 2), its myopic form with a memoryless
# MLP policy, and ME-TRPO (Algorithm 1, an ensemble in place of the posterior), each with the
# online posterior update; model-free TRPO and PPO on the real robot for the sample-cost claim.
#
# | method | dynamics posterior | policy | posterior update |
# |---|---|---|---|
# | `online_bnn_lstm` (RoMBRL) | 20 SGHMC samples (nb. 01) | LSTM $\pi(a\mid h_t, s_t)$ | online |
# | `online_bnn_mlp` (myopic RoMBRL) | 20 SGHMC samples | MLP $\pi(a\mid s_t)$ | online |
# | `online_me_trpo` (ME-TRPO) | 5 networks trained by Adam | MLP | online |
# | `trpo`, `ppo` | none: model-free on the real env | MLP | - |
#
# "Online" is the paper's continual posterior update (docs/method.md §5, notebook 05): each
# iteration starts from the previous samples and trains on half old, half new data. The paper's
# forward figure shows these online variants; `bnn_lstm`, `bnn_mlp` and `me_trpo` refit from the
# whole data set instead.

# %% [markdown]
# ## One outer iteration by hand
# **In the paper:** one pass of Algorithm 2's loop (docs/method.md §2.2). Everything below is
# one call of `ModelBased.iterate()`, taken apart on the tiny `smoke` budget (Hopper, online
# BNN+LSTM, 100 training transitions), so that it runs in seconds; the section after the sweep
# shows the same quantities at `quick` size. First, build the algorithm.

# %%
by_hand = make_algorithm(ExperimentConfig("hopper", "online_bnn_lstm", "smoke", seed=seeds[0]))
b, d = by_hand.cfg.budget, resolve(by_hand.cfg).dynamics
print(f"{type(by_hand.dynamics).__name__} dynamics, {type(by_hand.policy).__name__} policy")
display(table(["T", "real steps / iteration (train + held out)", "Outer", "Samples", "Inner",
               "dynamics net", "Adam / burn-in / thinning x k"],
              [[b.horizon, f"{b.transitions} + {b.holdout}", b.outer, b.sim_steps, b.inner,
                "x".join(map(str, d.hidden)),
                f"{d.adam_steps} / {d.burn_in} / {d.thinning} x {d.num_samples}"]]))

# %% [markdown]
# **Step 1, collect.** Whole episodes with the original code's exploration noise
# $a = \mathrm{clip}(\mu(h, s) + \sigma\varepsilon)$, $\sigma = 3\,U(0, 1)$ (docs/method.md §4.5):
# the first `transitions` become training data $D$, the next `holdout` transitions are
# held out to check the model.

# %%
held_out, explore_return = by_hand.collect_real_data()
print(f"D: x = [s, a] {tuple(by_hand.x.shape)}, y = s' {tuple(by_hand.y.shape)}; "
      f"start states {tuple(by_hand.starts.shape)}")
print(f"held out: {held_out.n_episodes} episode(s), {held_out.n_steps} transitions")
print(f"real steps so far {by_hand.real_steps}, training transitions {by_hand.train_transitions}")

# %% [markdown]
# **Step 2, fit the posterior** $p(\theta \mid D)$ by SGHMC (notebook 01, docs/method.md §3),
# then check it on the held-out transitions: negative log predictive density, explained variance
# of the state change, and how far the samples spread compared with their error (the equations
# above).

# %%
by_hand.models = by_hand.fit_dynamics()
checks = by_hand.check_models(held_out)
print(f"{len(by_hand.models)} posterior samples; held-out NLL {checks['model_nll']:.2f}, "
      f"explained variance {checks['ev1_mean']:.2f}, spread / error (1 step) "
      f"{checks['spread_ratio_h1']:.2f}")

# %% [markdown]
# **Step 3, root-sampled fictitious rollouts** (notebook 02, docs/method.md §2.4). Each simulated
# trajectory starts from a real initial state and keeps the model drawn at its root: the model
# index is constant along every row.

# %%
T = by_hand.cfg.budget.horizon
sim = simulate(by_hand.models, by_hand.policy, by_hand.task, by_hand.starts.repeat(6, 1), T,
               "per_trajectory", generator=torch.Generator().manual_seed(0))
print("model index of 6 trajectories, first 8 steps:\n", sim.model_index[:, :8].numpy())
assert (sim.model_index == sim.model_index[:, :1]).all()
sim_returns = sim.batch.episode_returns()
print("simulated return of each:", ", ".join(f"{r:.0f}" for r in sim_returns.tolist()))

# %% [markdown]
# **Step 3, continued: the policy search.** Up to `inner` TRPO updates (notebook 03) on such
# batches, the policy scored every few updates by its mean model return from fixed real start
# states, the best one kept (docs/method.md §4.4).

# %%
search = by_hand.optimise_policy(by_hand.models, Timer())
display(table(["TRPO updates", "best model return", "simulated states out of range"],
              [[search["policy_iters"], f"{search['best_model_return']:.0f}",
                f"{search['sim_out_of_range']:.0%}"]]))

# %% [markdown]
# **Step 4, evaluate** the deterministic policy on the real environment. That is one outer
# iteration; `rombrl_lite.experiment.run` repeats it `outer` times, with a checkpoint after each.

# %%
evaluation = by_hand.evaluate(by_hand.policy)
display(table(["real return (mean ± std over 5 episodes)", "real steps now"],
              [[f"{evaluation['eval_return_mean']:.0f} ± {evaluation['eval_return_std']:.0f}",
                by_hand.real_steps]]))
print(f"after one smoke iteration: explained variance {checks['ev1_mean']:.2f}; simulated "
      f"returns {float(sim_returns.min()):.0f} to {float(sim_returns.max()):.0f} against the "
      f"real {evaluation['eval_return_mean']:.0f}; {search['sim_out_of_range']:.0%} of the "
      f"simulated states out of range")

# %% [markdown]
# **Why an untrained model's numbers look like this.** At `smoke` the model has seen one
# episode of an untrained, noisy policy (100 transitions) and was fitted by a few hundred
# SGHMC steps of a 32x32 network: an explained variance near 0 means it predicts the state
# change barely better than its average. In simulation its errors compound for T = 100 steps and
# most simulated states leave the range of the data, where nothing constrains the network.
# Hopper's reward penalises a low body, a tilted body and any coordinate beyond 100 *on every
# step* (docs/method.md §6.1), so a model that wanders off makes the simulated return far worse
# than the real one, whose robot merely falls over once. The four samples also barely differ
# (spread / error near 0): a short chain has not moved away from its Adam start. None of this is
# a finding; the table after the sweep shows the same step at `quick` size.

# %% [markdown]
# ## The environments (docs/method.md §6)
# **In the paper:** ME-TRPO's rllab **centre-of-mass** envs. The observation holds the position
# and velocity of the robot's centre of mass and every reward is a function $r(s, a, s')$ of
# the observation, so the same function scores real and simulated steps. The authors ran them on
# MuJoCo 1.31; ours are gymnasium's models on MuJoCo 4, edited to rllab's settings where they
# differ (swimmer actuators, Ant contacts; docs/method.md §6.5). Contact and solver physics
# changed between the versions: **compare shapes and orderings, not absolute returns.**

# %% [markdown]
# ## Budgets of this profile (docs/method.md §7)
# **In the paper:** the appendix hyper-parameter table (docs/method.md §7.1). `paper` is that
# table exactly. `quick` runs the paper's data per iteration (2000 training + 1000 held-out real
# transitions; Ant 4000 + 1000; the paper's simulated samples) for as many iterations as the
# authors' reference point needs (20k training transitions; Ant 50k), with at most 20 TRPO
# updates per policy search and 2x256 dynamics networks.

# %%
def budget_row(task: str) -> list:
    cfg = ExperimentConfig(task, "online_bnn_mlp", profile)
    b, d = cfg.budget, resolve(cfg).dynamics
    mf = ExperimentConfig(task, "trpo", profile).budget
    return [task, b.horizon, f"{d.scale:g}", f"{b.transitions} + {b.holdout}", b.outer, b.sim_steps,
            b.inner, "x".join(map(str, d.hidden)),
            f"{d.adam_steps} / {d.burn_in} / {d.thinning} x {d.num_samples}",
            f"{mf.outer} x {mf.transitions}"]


display(table(["task", "T", "scale", "real / iteration (train + held out)", "Outer", "Samples",
               "Inner", "dynamics net", "Adam / burn-in / thinning x k", "model-free"],
              [budget_row(t) for t in tasks]))

# %% [markdown]
# ## The sweep
# **In the paper:** nowhere (the authors ran three seeds per variant; how is not said). One
# single-thread worker per core (`rombrl_lite.sweep`); finished runs (`DONE`) are re-used,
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
# ### The by-hand step at `quick` size
# The same quantities as the walk above, read from the sweep's online BNN+LSTM runs on the same
# task (2000 training transitions per iteration, a 2x256 network, 20 samples), mean over the
# seeds, at the first, second and last iteration.

# %%
walk = runs[smoke_task, "online_bnn_lstm"]
COLUMNS = {"ev1_mean": ("explained variance", "{:.2f}"),
           "spread_ratio_h1": ("spread / error, 1 step", "{:.3f}"),
           "best_model_return": ("model return", "{:.0f}"),
           "eval_return_mean": ("real return", "{:.0f}"),
           "sim_out_of_range": ("simulated out of range", "{:.1%}")}
display(table(["iteration", "training transitions"] + [n for n, _ in COLUMNS.values()],
              [[i + 1, f"{walk[0][i]['train_transitions']:,}"]
               + [fmt.format(np.mean([rows[i][k] for rows in walk]))
                  for k, (_, fmt) in COLUMNS.items()]
               for i in sorted({0, 1, len(walk[0]) - 1})]))

# %% [markdown]
# Compare the columns with the walk: with 2000 transitions the network explains most of the
# state change from the first iteration on, the policy's return on the models is of the same
# order as its real return, and few simulated states leave the data's range. One column does not
# improve with data: the spread of the 20 samples stays a small fraction of their error (section
# 3 measures it on every task).

# %% [markdown]
# ## 1. The model-based methods at equal training transitions
# **In the paper:** the forward-task figure, return against real training transitions of the
# online variants on the four tasks (docs/method.md §8 lists its values). It claims that the
# Bayes-adaptive variants learn faster than the ensemble (ME-TRPO): online BNN+LSTM ends best on
# Hopper, online BNN+MLP on Half Cheetah and Ant, all ≈ 36 on Swimmer.
#
# Ours: mean ± std over seeds of the evaluation return against the real **training**
# transitions, the authors' axis. Dotted with filled markers: the authors' curves for the same
# (online) variants; their online BNN+MLP is their 5x-samples run. Our runs also spent held-out
# and evaluation steps (table in section 2). The ranking below is taken at the reference point of
# section 2.

# %%
REFERENCE_X = {"ant": 50_000}  # else 20 000: the authors' points section 2 compares with


def at_reference(task: str, method: str) -> dict:
    """Ours (mean, std over seeds, x reached, all real steps) and the authors' value at the
    task's reference point (the first iteration at or past it)."""
    at = REFERENCE_X.get(task, 20_000)
    ours, std, reached = analysis.value_at(runs[task, method], at)
    real = analysis.value_at(runs[task, method], at, y="real_steps")[0]
    theirs = dict(plotting.reference_points("forward", task).get(method, [])).get(at, math.nan)
    return dict(task=task, method=method, train_transitions=reached, real_steps=real,
                ours=ours, ours_std=std, authors=theirs)


def ranking(values: dict) -> str:
    return " > ".join(f"{label(m)} {v:.1f}" for m, v in sorted(values.items(),
                                                                key=lambda kv: -kv[1]))


reference = {(t, m): at_reference(t, m) for t in tasks for m in MB}
ours_at = {t: {m: reference[t, m]["ours"] for m in MB} for t in tasks}
theirs_at = {t: {m: reference[t, m]["authors"] for m in MB} for t in tasks}
me_last = [t for t in tasks if min(ours_at[t], key=ours_at[t].get) == "online_me_trpo"]
me_first = [t for t in tasks if max(theirs_at[t], key=theirs_at[t].get) == "online_me_trpo"]

# %%
fig, axes = plotting.panels(len(tasks))
for ax, task in zip(axes, tasks, strict=True):
    ys = []
    for method in MB:
        x, y = analysis.curve(runs[task, method])
        mean_std_curve(ax, x, y, method_label(method), ddof=1, **method_style(method))
        ys.append(y.mean(0))
    plotting.draw_reference(ax, "forward", task, only=set(MB))
    ax.set_xlim(0, max(x.max(), 2.2e4))
    authors = [np.array(p)[:, 1] for m, p in plotting.reference_points("forward", task).items()
               if m in MB]
    lowest = plotting.robust_ylim(ax, ys, extra=authors)
    if lowest is not None:
        ax.annotate(f"y axis cut: the first iterations reach {lowest:,.0f}", (0.98, 0.02),
                    xycoords="axes fraction", ha="right", fontsize=7, color="0.4")
    ax.set(title=f"{task} (T = {get_task(task).horizon})", ylabel="evaluation return",
           xlabel="real training transitions")
    ax.grid(alpha=0.3)
fig.suptitle(f"Model-based methods: profile {profile}, seeds {seeds}", fontsize=11)
fig.tight_layout()
plotting.legend_below(fig, axes, VERSION_NOTE)
save_figure(fig, "04_model_based", out_dir)
plt.show()
for task in tasks:
    print(f"{task:>12} at {reference[task, MB[0]]['train_transitions']:,.0f}: ours "
          f"{ranking(ours_at[task])}; authors {ranking(theirs_at[task])}")
print(f"our ME-TRPO last of the three on {len(me_last)} of {len(tasks)} tasks "
      f"({', '.join(me_last) or 'none'}); the authors' ME-TRPO first on {len(me_first)} "
      f"({', '.join(me_first) or 'none'})")

# %% [markdown]
# **What to notice.** Read the lines under the figure: per task, the three variants ranked at
# the reference point, ours and the authors', then a count. The authors' three curves lie close
# together there, and their ensemble leads on the tasks the last line names; ours spread apart,
# and our ensemble (green) comes last on the tasks that line names, the reverse of the authors'
# order at equal data (on any remaining task the first lines show which variant is last
# instead). Our curves also lie below the authors' points wherever section 2's ratio is below 1.
# For the paper's claim: with our physics and budget the ensemble is the weakest variant on
# most tasks, as the paper's argument for a posterior expects, but the authors' own curves show
# no such gap this early (their BNN advantage appears by 80k, docs/method.md §8), so it is not
# their result reproduced. And section 3 finds our BNN samples *less* calibrated than the
# ensemble: whatever gives our BNN variants their edge, it is not the better uncertainty the
# paper proposes as the mechanism.

# %% [markdown]
# ## 2. How close to the authors: ours / authors at their reference point
# **In the paper:** the same forward-task figure, read at one x. Per task and variant: our mean
# return at 20k training transitions (Ant: 50k; the first iteration at or past it), the authors'
# value there, and the ratio $\rho$. The rule, fixed before the runs: a variant reproduces when
# $\rho \ge 0.8$. Our BNN+MLP runs the paper's table's samples (1x), the authors' forward BNN+MLP
# curve is their 5x-samples run: that column is a stricter test, and the 5x ablation (section 4)
# compares like with like.

# %%
fidelity = [r | {"ours": round(r["ours"], 1), "ours_std": round(r["ours_std"], 1),
                 "ratio": round(r["ours"] / r["authors"], 2) if r["authors"] else math.nan}
            for r in reference.values()]
write_csv(Path(out_dir) / "04_fidelity.csv", fidelity)
cell = {(r["task"], r["method"]): f"{r['ours']} ± {r['ours_std']} / {r['authors']} = "
        f"**{r['ratio']}**" for r in fidelity}
display(table(["task (training transitions; all real steps)"] + [label(m) for m in MB],
              [[f"{t} ({reference[t, MB[0]]['train_transitions']:,.0f}; "
                f"{reference[t, MB[0]]['real_steps']:,.0f})"] + [cell[t, m] for m in MB]
               for t in tasks]))
passed = [f"{r['task']}/{label(r['method'])} {r['ratio']}" for r in fidelity
          if r["ratio"] >= 0.8]
short = [f"{r['task']}/{r['method']} {r['ratio']}" for r in fidelity if not r["ratio"] >= 0.8]
ratios = [r["ratio"] for r in fidelity if np.isfinite(r["ratio"])]
print(f"ours ± std / authors = ratio. Reproduced (ratio ≥ 0.8): {len(passed)} of "
      f"{len(fidelity)} ({', '.join(passed) or 'none'}); median ratio "
      f"{np.median(ratios) if ratios else math.nan:.2f}")
if require_fidelity:
    assert not short, f"ours / authors < 0.8: {short}"

# %% [markdown]
# **Reading.** The printed line counts the variants that reproduce. Two things make the
# ratios uncertain: the seeds of one variant disagree by up to a factor of a few (the ± column),
# so a ratio near 0.8 could fall either side with other seeds; and the returns are measured on
# different physics (MuJoCo 4 vs 1.31), which moves absolute returns, so a ratio below 0.8 is
# not by itself a failure of the method.

# %% [markdown]
# ### Why the short variants fall short: the models' return beside the robot's
# **In the paper:** nowhere (the authors report no variant below their own curves). For each
# variant below 0.8, two logged columns at the same reference point tell apart two places where
# the return can be lost (a reading of what every run logs, not a new experiment, and a rule
# chosen after a first look at these columns, so a description rather than a test):
#
# * **the search falls short**: the policy's return *on the models* (`best_model_return`, the
#   policy search's own score) is below 0.8 of the authors as well, so the search does not find
#   a good policy even where it plans;
# * **the models over-promise**: the models' return reaches 0.8 of the authors but the robot's
#   does not, so the return is lost between the models and the real task;
#
# and, for either, whether the search **leaves the data** (more than 5 % of simulated states
# beyond twice the data's range, `sim_out_of_range`). docs/results.md §11 measures the causes
# further on Ant (evaluation episode lengths and how they ended) and tries to remove them.

# %%
def model_side(task: str, method: str) -> dict:
    """Models' return, out-of-range fraction and one-step explained variance at the reference
    point, with section 2's ratio: the quantities of the rule above."""
    r, at = reference[task, method], REFERENCE_X.get(task, 20_000)
    model, sim_out, ev1 = (analysis.value_at(runs[task, method], at, y=y)[0]
                           for y in ("best_model_return", "sim_out_of_range", "ev1_mean"))
    ratio, model_ratio = r["ours"] / r["authors"], model / r["authors"]
    why = ("no reference point" if not np.isfinite(ratio) else "reproduced" if ratio >= 0.8 else
           "no model score" if not np.isfinite(model_ratio) else
           "the search falls short" if model_ratio < 0.8 else "the models over-promise")
    return dict(task=task, method=method, ratio=round(ratio, 2),
                model_ratio=round(model_ratio, 3), sim_out_of_range=round(sim_out, 3),
                ev1_mean=round(ev1, 2), why=why + ("; leaves the data" if sim_out > 0.05 else ""))


mechanism = [model_side(t, m) for t in tasks for m in MB]
write_csv(Path(out_dir) / "04_mechanism.csv", mechanism)
fig, ax = plt.subplots(figsize=(6.4, 4.6))
MARKERS = {"swimmer": "o", "hopper": "s", "half_cheetah": "^", "ant": "D"}
for r in mechanism:
    ax.scatter(r["model_ratio"], r["ratio"], s=40 + 800 * r["sim_out_of_range"],
               color=method_style(r["method"])["color"], marker=MARKERS.get(r["task"], "o"),
               alpha=0.8)
    ax.annotate(f"{r['task']}", (r["model_ratio"], r["ratio"]), fontsize=6,
                xytext=(4, 3), textcoords="offset points")
top = max(1.4, np.nanmax([[r["model_ratio"], r["ratio"]] for r in mechanism] + [[0, 0]]) + 0.1)
ax.plot([0, top], [0, top], color="0.6", lw=0.8, ls=":", label="models' return = robot's")
ax.axhline(0.8, color="0.3", lw=0.8, ls="--", label="0.8 of the authors (the rule)")
ax.axvline(0.8, color="0.3", lw=0.8, ls="--")
for method in MB:
    ax.scatter([], [], color=method_style(method)["color"], label=method_label(method))
ax.set(xlim=(0, top), ylim=(0, top), xlabel="models' return / authors' (policy search score)",
       ylabel="real return / authors' (section 2's ratio)",
       title=f"Where the return is lost: profile {profile}, mean of seeds {seeds}")
ax.legend(fontsize=7, loc="upper left")
ax.grid(alpha=0.3)
fig.tight_layout()
save_figure(fig, "04_mechanism", out_dir)
plt.show()
display(table(["task", "variant", "ratio", "models' return / authors'", "simulated out of range",
               "explained variance", "reading by the rule"],
              [[r["task"], label(r["method"]), r["ratio"], r["model_ratio"],
                f"{r['sim_out_of_range']:.1%}", r["ev1_mean"], r["why"]] for r in mechanism]))
for why in ("the search falls short", "the models over-promise"):
    names = [f"{r['task']}/{label(r['method'])}" for r in mechanism if r["why"].startswith(why)]
    print(f"{why}: {len(names)} ({', '.join(names) or 'none'})")
print("leaves the data:", ", ".join(f"{r['task']}/{label(r['method'])}" for r in mechanism
                                    if "leaves" in r["why"]) or "none")

# %% [markdown]
# **Reading.** Each marker is one variant (colour: variant; shape: task; size: the fraction of
# simulated states outside the data). Above the dashed horizontal line a variant reproduces;
# right of the vertical one, its policy search found on the models what the authors got on the
# robot. The printed lines sort the short variants by the rule. With the committed seeds the
# short variants split about evenly. In the lower right (the models over-promise) lie BNN+LSTM
# and BNN+MLP on Ant, where the return is lost to the real robot's termination, which the models
# do not predict well enough (in the runs of docs/results.md §11, which log episode lengths, the
# evaluation episodes end by the done rule after 29-90 of their 100 steps while the models
# promise about twice the real return), BNN+MLP on Swimmer, whose search leaves the data, and
# ME-TRPO on Half Cheetah. In the lower left (the search falls short)
# lie ME-TRPO on every task but Half Cheetah and BNN+LSTM on Swimmer and Hopper: their policies
# are poor on their own models too, so better models alone would not lift them; a longer
# search was tried on Ant only (§11.9, a tie). None of the single changes §11 measured on Ant
# moved its markers above the line within twice quick's cost.
# %% [markdown]
# ## 3. Does the posterior know what it does not know?
# **In the paper:** its first question (docs/method.md §1, Q1): SGHMC samples of a BNN carry
# model uncertainty better than an ensemble, whose members agree far from the data. The paper
# shows this on the 1-D toy (notebook 01) and builds root sampling on it; it does not measure it
# on MuJoCo. We do. Root sampling only adds robustness where the k sampled models disagree about
# their mistakes. Per outer iteration, on the held-out real episodes (`rombrl_lite.models`):
# spread / error after 1 and 10 steps (the equation at the top), and the explained variance of
# the reward's dimension (the centre-of-mass velocity).

# %%
calib = []
for task in tasks:
    for method in MB:
        final = [rows[-1] for rows in runs[task, method]]
        calib.append({"task": task, "method": method} | {
            k: round(float(np.nanmean([r[k] for r in final])), 3) for k in (
                "ev1_mean", "ev1_reward", "err_h1", "err_h10", "spread_ratio_h1",
                "spread_ratio_h10", "sim_out_of_range")})
write_csv(Path(out_dir) / "04_calibration.csv", calib)  # every column, last iteration


def span(rows: list[dict], column: str, bnn: bool) -> str:
    values = [r[column] for r in rows if r["method"].startswith("online_bnn") == bnn]
    return f"{min(values):.3g}-{max(values):.3g}"

# %%
fig, axes = plt.subplots(len(tasks), 3, figsize=(13, 2.6 * len(tasks)), squeeze=False)
for row, task in zip(axes, tasks, strict=True):
    for method in ("online_bnn_mlp", "online_me_trpo"):
        for ax, column in zip(row, ("spread_ratio_h1", "spread_ratio_h10", "ev1_reward"),
                              strict=True):
            x, y = analysis.curve(runs[task, method], y=column)
            mean_std_curve(ax, x, y, method_label(method), ddof=1, **method_style(method))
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
below = [t for t in tasks if max(r["spread_ratio_h1"] for r in calib if r["task"] == t
                                 and r["method"].startswith("online_bnn"))
         < next(r["spread_ratio_h1"] for r in calib if r["task"] == t
                and r["method"] == "online_me_trpo")]
print(f"last iteration, spread / error: BNN samples (BNN+LSTM and BNN+MLP) "
      f"{span(calib, 'spread_ratio_h1', True)} after 1 step, "
      f"{span(calib, 'spread_ratio_h10', True)} after 10; the 5-network ensemble "
      f"{span(calib, 'spread_ratio_h1', False)} and {span(calib, 'spread_ratio_h10', False)}")
print(f"the BNN's 1-step ratio below the ensemble's on {len(below)} of {len(tasks)} tasks; "
      f"explained variance of the reward dimension {span(calib, 'ev1_reward', True)} (BNN), "
      f"{span(calib, 'ev1_reward', False)} (ensemble)")

# %% [markdown]
# **What to notice.** Every curve of the two spread/error columns lies far below the dotted 1:
# both posteriors are over-confident. The ensemble's samples (green) spread about half as far
# as they miss, the BNN's (orange) a small fraction: the printed ranges give the last
# iteration's values. That is **the reverse of notebook 01**, where on the 1-D toy the ensemble
# collapses and the SGHMC samples spread. With 2x256 networks, the paper's tempering
# `scale` (5) and short chains, the BNN samples agree on their mistakes, so root sampling over
# them adds little robustness. The explained-variance column shows both models about equally
# good in the mean: the difference is in the spread, not in the fit.

# %% [markdown]
# ### What changes the spread
# Our experiment, not the paper's. One fixed Hopper data set (exploration data of 4 iterations:
# 8000 training, 1000 held-out transitions) and the quick BNN, refitted with one setting changed
# at a time: the tempering `scale` (the chain samples $p(\theta|D)^{\text{scale}}$: smaller is
# wider, docs/method.md §3.6), the thinning, the step size. (Cached in `results_dir`.)

# %%
from rombrl_lite.algorithms import new_policy, transitions
from rombrl_lite.bnn import BNN
from rombrl_lite.envs import make_env
from rombrl_lite.models import calibration_metrics
from rombrl_lite.results import read_metrics
from rombrl_lite.rollout import collect
from rombrl_lite.trajectories import split_steps

VARIANTS = {"quick defaults": {}, "scale 1": {"scale": 1.0}, "scale 0.2": {"scale": 0.2},
            "thinning 200": {"thinning": 200}, "step size 4e-3": {"sghmc_lr": 4e-3}}


def spread_experiment() -> list[dict]:
    env, task = make_env("hopper"), get_task("hopper")
    n_train = by_profile(profile, smoke=200, quick=8000, paper=8000)
    settings = resolve(ExperimentConfig("hopper", "online_bnn_mlp", profile))
    batch = collect(env, new_policy("mlp", task, 0, init=settings.policy.policy_init), 100,
                    min_steps=n_train + 1000, exploration="random_std", seed=7)
    train, held = split_steps(batch, n_train, 1000)
    base = settings.dynamics
    rows = []
    for name, change in VARIANTS.items():
        models = BNN(14, 11, type(base)(**{**base.__dict__, **change}), seed=0).fit(
            *transitions(train))
        m = calibration_metrics(models, held, task.reward_dims)
        rows.append({"variant": name, **{k: round(m[k], 3) for k in (
            "ev1_mean", "ev1_reward", "spread_ratio_h1", "spread_ratio_h10")}})
    return rows

# %%
cache = Path(results_dir) / f"04_spread-{profile}" / "spread.csv"
if not cache.exists():
    cache.parent.mkdir(parents=True, exist_ok=True)
    write_csv(cache, spread_experiment())
spread_rows = read_metrics(cache)
display(table(["variant", "EV", "EV reward dim.", "spread/err 1 step", "spread/err 10 steps"],
              [list(r.values()) for r in spread_rows]))
base = spread_rows[0]["spread_ratio_h1"]
moved = sorted(spread_rows[1:], key=lambda r: -r["spread_ratio_h1"])
print("1-step spread / error against the defaults' "
      f"{base:.3f}: " + ", ".join(f"{r['variant']} {r['spread_ratio_h1']:.3f} "
                                   f"(x{r['spread_ratio_h1'] / base:.1f})" for r in moved))

# %% [markdown]
# **Reading.** The printed line orders the settings by how far they widen the 1-step spread.
# A smaller `scale` (a flatter, wider tempered posterior) and a larger step size (a chain that
# moves farther between samples) both widen it, while the mean fit (EV) barely changes; even
# the widest setting leaves the spread well below the error. The paper's `scale` (5, Ant 25)
# makes the posterior *sharper*, not wider: its choice works against the robustness root
# sampling is meant to add.

# %% [markdown]
# ## 4. Ablation: 5x more simulated samples per TRPO iteration
# **In the paper:** the 5x-samples ablation (docs/method.md §7.1 and §8): online BNN+MLP rerun
# with 5x the simulated samples per TRPO update (50k instead of 10k on Half Cheetah) ends above
# the 1x run on Hopper, Half Cheetah and Ant at the authors' last point, and the authors' forward
# BNN+MLP curve is that 5x run. Same real data; thin line: 5x. The authors' ablation points are
# at 80k training transitions, beyond our `quick` budget: the panel names them instead of
# stretching the axis.

# %%
fig, ax = plt.subplots(figsize=(6.5, 4))
for method in ("online_bnn_mlp", "online_bnn_mlp_x5", "online_bnn_lstm"):
    x, y = analysis.curve(runs[ABLATION_TASK, method])
    mean_std_curve(ax, x, y, method_label(method), ddof=1, **method_style(method))
xmax = 1.1 * x.max()
forward = plotting.reference_points("forward", ABLATION_TASK)  # their BNN+MLP is the 5x run
theirs = [p for p in forward.get("online_bnn_mlp", []) if p[0] <= xmax]
if theirs:
    ax.plot(*np.array(theirs).T, ":", marker="s", color=plotting.BASE_COLOR["bnn_mlp"],
            label="online BNN+MLP, 5x samples (authors' forward curve)")
far = {name: pts[-1] for name, pts in
       plotting.reference_points("ablation_samples", ABLATION_TASK).items()}
if far:  # e.g. online_bnn_mlp_10k: "BNN+MLP 1x"
    names = {n: plotting.split_method(n) for n in far}
    ax.annotate(f"the authors at {max(p[0] for p in far.values()):,.0f} (off the axis):\n"
                + ", ".join(f"{plotting.BASE_LABEL[b]}{f' {t}x' if b == 'bnn_mlp' else ''} "
                            f"{far[n][1]:g}" for n, (b, _, t) in names.items()),
                (0.02, 0.97), xycoords="axes fraction", va="top", fontsize=7, color="0.3")
ax.set(xlim=(0, xmax), title=f"{ABLATION_TASK}: 1x vs 5x simulated samples",
       ylabel="evaluation return", xlabel="real training transitions")
ax.grid(alpha=0.3)
ax.legend(fontsize=8, loc="lower right")
fig.tight_layout()
save_figure(fig, "04_ablation_samples", out_dir)
plt.show()
finals = {m: analysis.curve(runs[ABLATION_TASK, m])[1] for m in ("online_bnn_mlp",
                                                                  "online_bnn_mlp_x5")}
diff, se, verdict = analysis.compare(finals["online_bnn_mlp"][:, -1],
                                     finals["online_bnn_mlp_x5"][:, -1])
under = int((finals["online_bnn_mlp_x5"].mean(0) < finals["online_bnn_mlp"].mean(0)).sum())
print(f"at {x[-1]:,.0f}: 5x − 1x = {diff:+.1f} ± {se:.1f} (SE over seeds): 5x {verdict}; "
      f"the 5x mean lies below the 1x mean at {under} of {x.size} iterations")

# %% [markdown]
# **What to notice.** The thin orange curve (5x) lies *below* the thick one (1x) at most
# iterations (the printed count), the opposite of the paper's direction, although by the last
# iteration the difference is within two standard errors over three seeds (the printed verdict).
# More simulated samples per TRPO step give a more accurate gradient *of the model's return*;
# when the models agree on their mistakes (section 3), a better step on the models is not a
# better step on the robot. The authors' 5x gain is measured at 80k, four times our budget, so
# this is no refutation, only no support at 20k.

# %% [markdown]
# ## 5. Model-based against model-free, and the claim
# **In the paper:** the model-free comparison of the MuJoCo experiments (docs/method.md §8):
# TRPO and PPO need 25-100x more real steps than the model-based variants. We test the weaker
# form written before the runs, **at least 10x** ($S_{mf}/S_{mb} \ge 10$, the equations at the
# top). The model-free methods are measured both ways: the deterministic policy on fixed start
# states (`eval_return_mean`, how every method here is judged) and rllab's `AverageReturn`, the
# mean return of the stochastic training episodes (`train_return_mean`, what the authors'
# model-free curves show).

# %%
claims = []
for task in tasks:
    mb = {m: analysis.curve(runs[task, m]) for m in MB}
    theirs = plotting.reference_points("model_free", task)
    ours = analysis.sample_complexity(mb, {m: analysis.curve(runs[task, m]) for m in MF})
    batch = analysis.sample_complexity(mb, {m: analysis.curve(runs[task, m],
                                                              y="train_return_mean") for m in MF})
    authors = analysis.sample_complexity(mb, theirs)
    claims.append({"task": task, "R_star": round(ours["R_star"], 1), "best_mb": ours["best_mb"],
                   "S_mb": ours["S_mb"]} | {f"{k}_{n}": v[n] for k, v in (
                       ("ours", ours), ("ours_batch", batch), ("authors", authors))
                       for n in ("mf", "S_mf", "kind", "ratio", "holds")})
write_csv(Path(out_dir) / "04_sample_complexity.csv", claims)


def claim_cell(c: dict, source: str) -> str:
    return f"{c[f'{source}_mf']} {analysis.ratio_text(c[f'{source}_ratio'], c[f'{source}_kind'])}"


display(table(["task", "R* (method)", "S_mb", "S_mf/S_mb vs our MF (deterministic)",
               "vs our MF (training batch)", "vs the authors' MF"],
              [[c["task"], f"{c['R_star']} ({label(c['best_mb'])})", f"{c['S_mb']:,.0f}"]
               + [claim_cell(c, s) for s in ("ours", "ours_batch", "authors")] for c in claims]))

# %%
fig, axes = plotting.panels(len(tasks))
for ax, task, claim in zip(axes, tasks, claims, strict=True):
    mb = {m: analysis.curve(runs[task, m]) for m in MB}
    for method, (x, y) in mb.items():
        mean_std_curve(ax, x, y, method_label(method), ddof=1, **method_style(method))
    for method in MF:
        for column, alpha in (("eval_return_mean", 0.2), ("train_return_mean", 0.0)):
            x, y = analysis.curve(runs[task, method], y=column)
            line = mean_std_curve(ax, x, y, method_label(method) + (
                "" if alpha else ", training batch"), alpha=alpha, ddof=1, **method_style(method))
            line.set_linestyle("-" if alpha else ":")
    plotting.draw_reference(ax, "model_free", task)
    ax.axhline(claim["R_star"], color="k", ls=":", lw=1)
    # model-free returns start far below (Hopper's training batch near -2300): cut the y axis
    # at the model-based curves' range (and the authors' points), so their shape stays legible
    if plotting.floor_ylim(ax, [y.mean(0) for _, y in mb.values()] + [np.array(pts)[:, 1] for
                                pts in plotting.reference_points("model_free", task).values()]):
        ax.annotate("y axis cut: model-free curves start below", (0.98, 0.02),
                    xycoords="axes fraction", ha="right", fontsize=7, color="0.4")
    ax.set(title=f"{task}: S_mf/S_mb {claim_cell(claim, 'ours').split(' ', 1)[1]} (ours), "
                 f"{claim_cell(claim, 'authors').split(' ', 1)[1]} (authors')",
           xscale="log", xlabel="real training transitions (log)", ylabel="return")
    ax.xaxis.set_major_locator(LogLocator(base=10, numticks=6))
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.grid(alpha=0.3, which="both")
fig.suptitle(f"Model-based vs model-free: profile {profile}, seeds {seeds}", fontsize=11)
fig.tight_layout()
plotting.legend_below(fig, axes, VERSION_NOTE)
save_figure(fig, "04_model_based_vs_free", out_dir)
plt.show()
for source in ("authors", "ours_batch", "ours"):
    held = [c["task"] for c in claims if c[f"{source}_holds"]]
    print(f"10x vs {source.replace('_', ' ')} model-free: holds on {len(held)} of {len(claims)} "
          f"({', '.join(held) or 'none'})")

# %% [markdown]
# **What to notice.** The dotted horizontal line is $R^*$, the best model-based mean. The
# model-based curves (left, blue/orange/green) reach it within 20k transitions (Ant 50k); the
# question is how far right a model-free curve first crosses it. Against the authors' rllab
# baselines (dotted, open markers) the claim holds where the first printed line says; against
# our own TRPO and PPO on MuJoCo 4, which are far stronger than theirs, it holds on fewer tasks
# (the other two lines), and our PPO crosses $R^*$ within a few times $S_{mb}$ on the tasks it
# does not. So the paper's 25-100x gap is a statement about its baselines as much as about its
# method.

# %% [markdown]
# **Rule.** `paper` asserts the claim against the authors' model-free curves and against ours
# on every task. `quick` prints the verdicts and asserts nothing: it was first written to assert
# the claim against the authors' curves, and at the authors' budget our Swimmer runs fail it
# (our best model-based Swimmer return is far below the authors', so their model-free curve
# reaches it early); a reproduction reports that, it does not hide it. `smoke` learns nothing;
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
# ## 6. The forward figure at the paper's scale: the runs so far
# **In the paper:** the forward-task figure of section 1, at the appendix table's settings
# (`paper`: 2x1024 networks, the 10 000-step fit, 100 TRPO updates per iteration). The package's
# own paper-profile runs of the 12 variants (`results/forward-paper/<task>/<method>/seed<N>`,
# seeds 0-2, each to the reference point: 10 outer iterations, Ant 13) take 1-5 hours of one
# core each, 75-100 core-hours in all on a CPU without bf16 units, so they are run in pieces
# across sessions (`--stop-at`; the schedule is in results/README.md). This section reads them
# when the notebook runs at another profile; nothing is run. A run counts only if its
# config.json is the paper profile's run as the package defines it now
# (`results.check_same_config`), and it counts at the iterations it has. Section 2's rule,
# fixed before the runs: a variant reproduces when the mean of its 3 seeds at the reference
# point (20k training transitions, Ant the first iteration past 50k) is ≥ 0.8 of the authors'.
# A variant with fewer than 3 seeds there gets no verdict yet.

# %%
PAPER_SEEDS = (0, 1, 2)
paper_fw, not_counted = {}, []
if profile != "paper":  # at paper, sections 1-2 are these runs
    for task in tasks:
        for method in MB:
            for seed in PAPER_SEEDS:
                folder = Path(results_dir) / "forward-paper" / task / method / f"seed{seed}"
                if not (folder / "metrics.csv").exists():
                    continue
                record = check_config(ExperimentConfig(task, method, "paper", seed,
                                                       experiment="forward-paper"))
                try:
                    check_same_config(folder, record)
                except ConfigMismatch as err:
                    not_counted.append(str(err))
                    continue
                paper_fw.setdefault((task, method), []).extend(
                    read_runs({0: [folder]}).get(0, []))


def paper_reference(task: str, method: str) -> dict:
    """Per variant: the seeds that reach the reference point, their values there, the furthest
    x any seed has, and the rule's verdict."""
    at, group = REFERENCE_X.get(task, 20_000), paper_fw.get((task, method), [])
    there = [v[0][0] for v in (analysis.values_at([rows], at) for rows in group)
             if v[0] is not None]
    authors = reference[task, method]["authors"]
    mean = float(np.mean(there)) if there else math.nan
    ratio = mean / authors if there and authors else math.nan
    verdict = (f"pending ({len(there)} of {len(PAPER_SEEDS)} seeds there)"
               if len(there) < len(PAPER_SEEDS) else
               "reproduces" if ratio >= 0.8 else "short")
    furthest = max((rows[-1]["train_transitions"] for rows in group), default=0)
    return dict(task=task, method=method, seeds_started=len(group), seeds_at_reference=len(there),
                furthest=furthest, ours=round(mean, 1), ours_std=round(analysis.seed_std(there), 1)
                if there else math.nan, authors=authors, ratio=round(ratio, 2), verdict=verdict)


paper_table = [paper_reference(t, m) for t in tasks for m in MB]
for line in not_counted:
    print("not counted:", line)
if paper_fw:
    write_csv(Path(out_dir) / "04_paper_fidelity.csv", paper_table)
    cells = {(r["task"], r["method"]): (
        f"{r['ours']} ± {r['ours_std']} / {r['authors']} = **{r['ratio']}** ({r['verdict']})"
        if r["seeds_at_reference"] else
        f"{r['seeds_started']} seed(s) started, furthest {r['furthest']:,}" if r["seeds_started"]
        else "not started") for r in paper_table}
    display(table(["task (reference point)"] + [label(m) for m in MB],
                  [[f"{t} ({REFERENCE_X.get(t, 20_000):,})"] + [cells[t, m] for m in MB]
                   for t in tasks]))
    for verdict in ("reproduces", "short"):
        names = [f"{r['task']}/{label(r['method'])} {r['ratio']}" for r in paper_table
                 if r["verdict"] == verdict]
        print(f"{verdict}: {len(names)} ({', '.join(names) or 'none'})")
    print(f"no verdict yet: {sum(r['verdict'].startswith('pending') for r in paper_table)} of "
          f"{len(paper_table)} variants")
else:
    print("no paper-profile forward runs under", Path(results_dir) / "forward-paper")

# %% [markdown]
# The figure, for the variants with paper runs: each seed a thin line in the variant's colour
# and the mean of the iterations every seed has a thick one with dots; quick's mean (section 1)
# in the same colour, light and dash-dotted; the authors' points dotted with markers.

# %%
if paper_fw:
    drawn = [t for t in tasks if any((t, m) in paper_fw for m in MB)]
    fig, axes = plotting.panels(len(drawn))
    for ax, task in zip(axes, drawn, strict=True):
        for method in MB:
            colour = method_style(method)["color"]
            x, y = analysis.curve(runs[task, method])
            ax.plot(x, y.mean(0), color=colour, lw=1.0, ls="-.", alpha=0.5,
                    label=f"{label(method)}, quick (mean of {len(y)})")
            if (task, method) not in paper_fw:
                continue
            group = paper_fw[task, method]
            for rows in group:
                x, y = analysis.curve([rows])
                ax.plot(x, y[0], color=colour, lw=0.7, alpha=0.6)
            x, y = analysis.curve(group)
            ax.plot(x, y.mean(0), color=colour, lw=2.0, marker="o", ms=4,
                    label=f"{label(method)}, paper ({len(group)} seed{'s' * (len(group) > 1)})")
        xmax = 1.1 * max(REFERENCE_X.get(task, 20_000),
                         max(rows[-1]["train_transitions"] for m in MB
                             for rows in paper_fw.get((task, m), [])))
        plotting.draw_reference(ax, "forward", task, only=set(MB), xmax=xmax)
        ax.axvline(REFERENCE_X.get(task, 20_000), color="0.6", lw=0.8, ls=":")
        ax.set(title=f"{task} at the paper profile", xlabel="real training transitions",
               ylabel="evaluation return", xlim=(0, xmax))
        ax.grid(alpha=0.3)
    fig.suptitle("The forward figure at the paper's scale: the runs so far, beside quick",
                 fontsize=11)
    fig.tight_layout()
    plotting.legend_below(fig, axes, VERSION_NOTE)
    save_figure(fig, "04_model_based_paper", out_dir)
    plt.show()

# %% [markdown]
# **What to notice.** The table is section 2's at the paper's settings: the 12 variants, each
# with the seeds that have reached the reference point. On 2026-12-24 the campaign has begun
# (online BNN+LSTM on Swimmer, seeds 0 and 1, two and one of their ten iterations) and no
# variant has a verdict: read the "no verdict yet" line, and the thin lines, for where each run
# stands. The vertical dotted line is the reference point; a run that stops short of it is
# being resumed across sessions.

# %% [markdown]
# ### The paper table with its earlier defaults, beside quick
# Before the paper profile took its speed defaults (counter-noise SGHMC, bf16 products where
# the CPU has bf16 units) and the original code's remaining rules (docs/method.md §9), the
# first 10 outer iterations of online BNN+MLP on Hopper and Half Cheetah, seeds 0 and 1, were
# run at the paper table with the settings of then (their config.json names them as options;
# `results/forward-paper-earlier-defaults`). They do not count for the figure above, but they
# are the first look at the paper's settings: do the laptop runs tell the same story at equal
# data? The rule, at the authors' reference x (10 000 and 20 000 training transitions):
# `quick` and `paper` are *not distinguishable* where the difference of their means is within two
# standard errors over the seeds (`analysis.compare`; with a single seed on either side the error
# is unknown: then no verdict). With 2 paper seeds against 3 quick ones this is weak evidence
# either way.

# %%
paper_runs = {}
for task in ("hopper", "half_cheetah"):
    folders_ = [Path(results_dir) / "forward-paper-earlier-defaults" / task / "online_bnn_mlp"
                / f"seed{s}" for s in (0, 1)]
    found = [f for f in folders_ if (f / "metrics.csv").exists()]
    if found and task in tasks:
        paper_runs[task] = read_runs({task: found})[task]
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
        print(f"{task} at {at:,}: quick {quick.mean():.1f} (std {analysis.seed_std(quick):.1f}, "
              f"{quick.size} seeds), paper {paper.mean():.1f} ({paper.size} seed(s)), "
              f"authors {theirs.get(at, math.nan):.0f}; paper − quick {diff:+.1f} "
              f"± {se:.1f} (SE): {verdict}")
if not paper_runs:
    print("no earlier paper-profile runs under",
          Path(results_dir) / "forward-paper-earlier-defaults")

# %% [markdown]
# The figure: online BNN+MLP in its colour, `quick` solid, `paper` dashed in a darker shade
# (a thin line per paper seed: one being resumed is shorter), the authors' forward BNN+MLP
# curve (their 5x-samples run) black and dotted, cropped to our range.

# %%
PAPER_SHADE = "#8c3d00"  # a darker orange: the same method at the paper's settings
if paper_runs:
    fig, axes = plotting.panels(len(paper_runs))
    for ax, (task, group) in zip(axes, paper_runs.items(), strict=True):
        for name, g, kw in (("quick", runs[task, "online_bnn_mlp"], {}),
                            ("paper", group, {"color": PAPER_SHADE, "ls": "--"})):
            x, y = analysis.curve(g)
            mean_std_curve(ax, x, y, f"online BNN+MLP, {name} ({len(g)} seeds)", ddof=1,
                           **{**method_style("online_bnn_mlp"), **kw})
        for i, rows in enumerate(group):
            x, y = analysis.curve([rows])
            ax.plot(x, y[0], color=PAPER_SHADE, lw=0.8, alpha=0.7,
                    label="paper, each seed" if i == 0 else None)
        xmax = 1.1 * max(r["train_transitions"] for g in (group, runs[task, "online_bnn_mlp"])
                         for rows in g for r in rows)
        pts = [p for p in plotting.reference_points("forward", task).get("online_bnn_mlp", [])
               if p[0] <= xmax]
        if pts:
            ax.plot(*np.array(pts).T, "k:", marker="s", label="online BNN+MLP, 5x (authors)")
        ax.set(title=task, xlabel="real training transitions", ylabel="evaluation return",
               xlim=(0, xmax))
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, "04_paper_vs_quick", out_dir)
    plt.show()

# %% [markdown]
# **What to notice.** The verdict lines above the figure compare the dashed mean (paper) with
# the solid one (quick) at 10k and 20k. Where a line says "not distinguishable", the gap between
# the two profiles is within seed noise; where the dashed curve lies above the solid one and the
# black points, the paper's bigger networks and longer searches learn faster at equal real data.
# For the reproduction this says how much of section 2's shortfall the `quick` shrinkage may
# explain: two paper seeds cannot settle it.

# %% [markdown]
# ## Summary
# **In the paper:** the right-hand ends of the forward-task figure's curves. Final returns per task
# and method (mean ± std over seeds), with training transitions at the last iteration; all real
# steps (training, held-out, evaluation) are in `04_summary.csv`.

# %%
summary = []
for (task, method), group in runs.items():
    final = np.array([rows[-1]["eval_return_mean"] for rows in group])
    summary.append(dict(task=task, method=method, seeds=len(group),
                        final_return_mean=round(float(final.mean()), 2),
                        final_return_std=round(analysis.seed_std(final), 2),
                        train_transitions=group[0][-1]["train_transitions"],
                        real_steps=round(float(np.mean([r[-1]["real_steps"] for r in group])))))
write_csv(Path(out_dir) / "04_summary.csv", summary)
cells = {(r["task"], r["method"]): f"{r['final_return_mean']:.1f} ± {r['final_return_std']:.1f}"
         for r in summary}
display(table(["task (training transitions: model-based / model-free)"]
              + [label(m) for m in MB + MF],
              [[f"{t} ({runs[t, MB[0]][0][-1]['train_transitions']:,} / "
                f"{runs[t, MF[0]][0][-1]['train_transitions']:,})"]
               + [cells[t, m] for m in MB + MF] for t in tasks]))
print(f"{label('online_bnn_mlp_x5')} on {ABLATION_TASK}: "
      f"{cells[ABLATION_TASK, 'online_bnn_mlp_x5']}")

# %% [markdown]
# ## Exercises
# Each re-uses the committed runs or costs at most a few minutes of one core at `quick`.
#
# **Exercise 1.** The walk at a size where its numbers mean something. In the first by-hand cell
# replace `"smoke"` by `"quick"` and re-run the by-hand cells (about a minute: one iteration
# with 2000 training transitions, a 2x256 network, 20 samples, up to 20 TRPO updates). Expect
# the explained variance to jump from near 0 to about the first row of the `quick`-size table
# (a mean over the seeds of the same configuration), the simulated and real returns to be of
# the same order, and only a few percent of simulated states or fewer out of range.
#
# **Exercise 2.** Move the reference point. In section 1 set `REFERENCE_X = {"ant": 20_000}` and
# replace the default 20 000 by 10 000 (the authors' first points), then re-run sections 1 and 2
# (seconds). Expect Hopper's ratios to fall steeply (our Hopper runs start far below zero and
# catch up late), Half Cheetah's to stay near 1, and about as many variants to pass 0.8 as
# before, but not the same ones.
#
# **Exercise 3.** Widen the posterior on a real run (the one MuJoCo run here, about 4-5 minutes
# of one core): `rombrl-lite run --task hopper --method online_bnn_mlp --profile quick --seed 0
# --option scale=1 --experiment scale1-quick`, then compare the `spread_ratio_h1` column of its
# `metrics.csv` with the committed `results/forward-quick/hopper/online_bnn_mlp/seed0`. Expect
# the ratio to rise by roughly the factor the spread table gives for `scale 1`, still far below
# 1, and the final return to stay within the range of the three committed seeds (section 2): one
# seed cannot show an effect on the return.
#
# **Exercise 4.** Longer horizons. In section 3's printed reading replace `spread_ratio_h1` by
# `spread_ratio_h10` in the `below` test (seconds). Expect both posteriors' ratios to be larger
# after 10 steps (the figure's middle column) and the BNN's still below the ensemble's on every
# task: the ordering is not an artefact of the one-step check.

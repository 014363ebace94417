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
# # 02 · The BAMDP, a belief made of posterior samples, and root sampling
#
# Notebook 01 gave us $k$ posterior samples $\theta_1..\theta_k$ of a dynamics network. This
# notebook is the second step of the paper (docs/method.md §1, question Q2, and §2.4): how
# RoMBRL *plans* with them. It
#
# 1. states the Bayes-adaptive MDP (BAMDP) the paper optimises, and why a **history-based**
#    policy $\pi(a \mid h_t, s_t)$ can act Bayes-optimally in it;
# 2. shows **root sampling** (Guez et al., 2012), the paper's way to simulate the BAMDP with the
#    $k$ samples, next to two alternatives: the original code's one-model-per-batch and a
#    fresh-model-every-step strawman, on the differential-drive robot
#    (`rombrl_lite.envs.diff_drive`, no physics engine, 6-D state: the uncertainty is easy to
#    see in the plane);
# 3. measures what a history-based policy can exploit: under root sampling the generating model
#    is identifiable from the simulated history, under per-step sampling it is not;
# 4. shows what the original code's per-batch sampling does to a TRPO policy gradient.
#
# **Where in the paper.** The paper casts model-based policy optimisation as a Bayes-adaptive
# MDP (its problem formulation, after Guez et al.), represents the belief by the SGHMC samples,
# simulates it by root sampling in step 3 of its Algorithm 2, and trains a history-based policy
# on the simulated histories because "beliefs are encoded in visited histories" (its abstract).
# The claim: planning in the BAMDP this way lets the policy account for model uncertainty
# (docs/method.md §2.2, §2.4). The setting is the paper's goal-switching robot (its appendix
# table row: Rollout 400, Samples 4000, Inner 50, scale 1; docs/method.md §7.1).
#
# **How to read it.** The setup cells (down to "What every section uses") fit the posterior
# once. After them, sections 2 to 5 each start from the setup alone: each opens with a
# `needs(...)` line naming what it takes from the setup, so a section can be re-run on its own
# (or after changing one of the setup's constants). The last section collects every number.

# %% tags=["parameters"]
profile: str = "quick"
seeds: list[int] | None = None  # one seed notebook: the first is used (None: [0])
out_dir: str | None = None  # None: ../figures (smoke: _build/smoke/figures, git-ignored)
results_dir: str | None = None  # None: ../results (smoke: _build/smoke/results, git-ignored)

# %%
from rombrl_lite.figures import notebook_dirs
from rombrl_lite.profiles import by_profile, check_profile, check_seeds

check_profile(profile)
out_dir, results_dir = notebook_dirs(profile, out_dir, results_dir)
seed = check_seeds([0] if seeds is None else seeds)[0]
# The BNN schedule is the paper's (docs/method.md §3.8 and §7.1, goal switching): Adam 3000,
# SGHMC burn-in 3000, one sample every 200 steps until k = 20, on the 2 real episodes (Rollout
# 400) of one outer iteration; a TRPO batch is 4000 simulated steps (Samples) = 20 trajectories
# of T = 200.
budget = by_profile(
    profile,
    smoke=dict(episodes=2, adam_steps=150, burn_in=150, thinning=10, k=5, n_sim=50,
               n_real=20, n_grad_batches=3, n_ref=100, trpo_iters=1, eval_every=1),
    quick=dict(episodes=2, adam_steps=3000, burn_in=3000, thinning=200, k=20, n_sim=400,
               n_real=100, n_grad_batches=40, n_ref=2000, trpo_iters=25, eval_every=5),
    paper=dict(episodes=2, adam_steps=3000, burn_in=3000, thinning=200, k=20, n_sim=2000,
               n_real=400, n_grad_batches=200, n_ref=10_000, trpo_iters=50, eval_every=5),
)
print(profile, budget)

# %%
# ruff: noqa: E402  (a notebook: imports come after the papermill parameters cell)
import csv
import math
import textwrap
import time
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import torch
from matplotlib.collections import LineCollection
from matplotlib.colors import to_rgb
from matplotlib.lines import Line2D

from rombrl_lite import set_threads
from rombrl_lite.bnn import BNN, BNNConfig
from rombrl_lite.envs import get_task, make_env
from rombrl_lite.models import SampledModels
from rombrl_lite.plotting import save_figure
from rombrl_lite.policies import GaussianLSTMPolicy, GaussianMLPPolicy, gaussian_log_prob
from rombrl_lite.rollout import ROOT_SAMPLING, collect, model_returns, simulate
from rombrl_lite.trajectories import Trajectories
from rombrl_lite.trpo import TRPOConfig, advantages, flat_grad, surrogate, update

set_threads(1)
torch.manual_seed(seed)
t_start = time.perf_counter()


def needs(where: str, *names: str) -> None:
    """Stop with a clear message if a name this section uses has not been defined yet."""
    missing = [name for name in names if name not in globals()]
    if missing:
        raise NameError(f"run {where} first: {', '.join(missing)} not defined")


def say(*paragraphs: str) -> None:
    """Print a figure's reading: sentences whose numbers come from this run."""
    print("\n".join(textwrap.fill(text, 100) for text in paragraphs))


# %% [markdown]
# ## 1. The Bayes-adaptive MDP
# **Where in the paper:** its formulation of policy optimisation as a BAMDP (after Guez et al.,
# 2012; docs/method.md §2.4). The claim: the Bayes-optimal policy of this MDP trades
# exploration against exploitation under the posterior, and it is a function of the history.
#
# The real dynamics $p(s' \mid s, a, \theta)$ are unknown; after the real data $D$ we hold a
# posterior $p(\theta \mid D)$. Planning under that uncertainty is an MDP over **hyper-states**
# $(s_t, h_t)$, where $h_t = (s_0, a_0, s_1, \dots, a_{t-1}, s_t)$ is the history of the current
# (simulated) episode. The history carries information about $\theta$: by Bayes' rule the
# **belief** at time $t$ is
#
# $$b(\theta \mid h_t) \;\propto\; p(\theta \mid D)\,\prod_{i=0}^{t-1} p(s_{i+1} \mid s_i, a_i,
#   \theta),$$
#
# and the hyper-state transition is the belief-averaged dynamics
# $p(s_{t+1} \mid h_t, a_t) = \int p(s_{t+1} \mid s_t, a_t, \theta)\, b(\theta \mid h_t)\,
# d\theta$, after which $h_{t+1} = (h_t, a_t, s_{t+1})$. The Bayes-optimal value satisfies
#
# $$V^*(s_t, h_t) = \max_{a}\Big[\,\mathbb E_{\theta \sim b(\cdot \mid h_t)}\,
#   \mathbb E_{s' \sim p(\cdot \mid s_t, a, \theta)}\big[r(s_t, a, s') +
#   V^*(s', h_t a\, s')\big]\Big],$$
#
# which trades exploration for exploitation optimally *with respect to the prior* $p(\theta|D)$:
# an action is worth more if what it reveals about $\theta$ improves later actions.
#
# **Why a history-based policy.** The hyper-state $(s_t, h_t)$ is a sufficient statistic for the
# belief, so a policy $\pi(a \mid h_t, s_t)$ can represent the Bayes-optimal one; a Markov policy
# $\pi(a \mid s_t)$ cannot (it must act the same whatever the history revealed). RoMBRL uses an
# LSTM on $[s_t, a_{t-1}]$ (docs/method.md §4.1): its hidden state summarises $h_t$. Its
# objective is the expected return *under the prior over worlds*,
# $J(\pi) = \mathbb E_{\theta \sim p(\theta|D)}\big[\mathbb E_{\pi, \theta}[\sum_t r_t]\big]$,
# which is the BAMDP value of $\pi$ at the root.
#
# **The belief as samples.** With $k$ SGHMC samples $\theta_1..\theta_k \sim p(\theta|D)$
# (notebook 01), the prior is the empirical measure $\frac1k\sum_j \delta_{\theta_j}$ and the
# belief is a weight vector over the samples:
#
# $$b_t(j) = \frac{\exp \ell_j(h_t)}{\sum_{i=1}^k \exp \ell_i(h_t)}, \qquad
#   \ell_j(h_t) = \sum_{i=0}^{t-1} \log \mathcal N\big(s_{i+1};\ \mu_{\theta_j}(s_i, a_i),\
#   Q_j\big),$$
#
# with $\mu_{\theta_j}$ the network's mean prediction ($s + \Delta$, residual dynamics,
# docs/method.md §3.1) and $Q_j$ its learned noise variance (`SampledModels.log_likelihood`).

# %% [markdown]
# ## The small task and its posterior (setup)
# **Where in the paper:** the goal-switching experiment's robot and its appendix row
# (docs/method.md §6.2, §7.1); the posterior is step 2 of Algorithm 2, as in notebook 01.
#
# The differential-drive robot of the paper's goal-switching experiment (docs/method.md §6.2):
# state $(x, y, \vartheta, \dot x, \dot y, \dot\vartheta)$, command $v \in [0, 1]$,
# $\omega \in [-1, 1]$, Euler steps of 0.05 s, start $(3, 0, \pi)$, $T = 200$. It is small
# enough to fit in seconds and its state is a position in the plane, so a trajectory is a path
# we can draw.
#
# **Policies.** Root sampling is about the *model* side, so the policies here are fixed:
# constant commands with Gaussian action noise of std 0.1, written as the package's
# `GaussianMLPPolicy` with its output layer set to the constant (so `simulate` and `collect` run
# them unchanged).

# %%
task = get_task("diff_drive")
T = task.horizon
# policy actions in [-1, 1]^2: v = (a_0 + 1)/2 = 0.75, omega = a_1
DATA_COMMAND = (0.5, 0.3)  # the policy that collected the real data (with exploration noise)
COMMAND = (0.5, 0.2)  # the candidate policy simulated on the models
ACTION_STD = 0.1
start_state = torch.tensor([[3.0, 0.0, math.pi, 0.0, 0.0, 0.0]])


def constant_policy(action: tuple[float, float], std: float) -> GaussianMLPPolicy:
    """The paper's MLP policy with its output layer set to a constant mean ``action``."""
    policy = GaussianMLPPolicy(task.obs_dim, task.act_dim, init_std=std)
    with torch.no_grad():
        policy.mean_net[-1].weight.zero_()
        policy.mean_net[-1].bias.copy_(torch.tensor(action))
    return policy


# %% [markdown]
# **Real data.** One outer iteration's worth (goal switching: Rollout = 400 steps,
# docs/method.md §7.1): 2 episodes of the paper's exploration,
# $a = \mathrm{clip}(\mu + \sigma\varepsilon)$, $\sigma = 3\,U(0, 1)$ redrawn every step
# (docs/method.md §4.5), around the *previous* policy's command $v = 0.75,\ \omega = 0.3$.

# %%
real_data = collect(make_env("diff_drive"), constant_policy(DATA_COMMAND, ACTION_STD), T,
                    n_episodes=budget["episodes"], exploration="random_std", seed=seed)
flat = real_data.flatten()
x_real = torch.cat([flat["obs"], flat["actions"]], 1)  # stored actions are the clipped ones
y_real = flat["next_obs"]
print(f"{real_data.n_steps} real transitions; heading range in the data "
      f"[{float(flat['obs'][:, 2].min()):.2f}, {float(flat['obs'][:, 2].max()):.2f}] rad")

# %% [markdown]
# **Posterior.** The paper's differential-drive BNN (docs/method.md §3.1, §3.6-§3.8): 2x100
# tanh, residual, scale 1, SGHMC $\varepsilon = 2\cdot10^{-3}$, and the schedule printed above.

# %%
bnn_config = BNNConfig(hidden=(100, 100), activation="tanh", scale=1.0,
                       adam_steps=budget["adam_steps"], burn_in=budget["burn_in"],
                       thinning=budget["thinning"], num_samples=budget["k"])
t0 = time.perf_counter()
models: SampledModels = BNN(task.obs_dim + task.act_dim, task.obs_dim, bnn_config,
                            seed=seed).fit(x_real, y_real)
k = len(models)
print(f"BNN fit: k = {k} samples in {time.perf_counter() - t0:.1f} s; training MSE of the "
      f"mean model {models.mse(x_real, y_real):.2e}")

# %% [markdown]
# **The question asked of the models** is the inner loop's: how does a *new* candidate policy
# do? Its command is $v = 0.75,\ \omega = 0.2$ (a left-hand arc of radius 3.75 m), whose path
# runs where the data are thin: that is where the posterior samples disagree. The real robot
# under that policy (`real_runs`) is the reference for every simulated figure.

# %%
policy = constant_policy(COMMAND, ACTION_STD)
real_runs = collect([make_env("diff_drive") for _ in range(4)], policy, T,
                    n_episodes=budget["n_real"], exploration="policy", seed=seed + 1)

# %% [markdown]
# ### What every section uses
# The objects above (`task`, `T`, `start_state`, `real_data`, `models`, `k`, `policy`,
# `real_runs`) and the constants below. Change a constant here and re-run a section to see
# its effect; nothing below this cell draws random numbers.

# %%
SETUP = "the setup cells (down to 'What every section uses')"
starts = start_state.repeat(budget["n_sim"], 1)  # n_sim simulated trajectories from the start
batch_size = 20  # one TRPO batch of the paper: 4000 steps = 20 trajectories of 200
chance = 1.0 / k  # identifying one of k equally likely models by guessing
trpo_cfg = TRPOConfig()  # delta = 0.01, the paper's TRPO (docs/method.md §4.2)
styles = {"per_trajectory": "tab:blue", "per_batch": "tab:olive", "per_step": "tab:purple"}
colours = plt.get_cmap("tab20" if k > 10 else "tab10")  # one colour per posterior sample

# %% [markdown]
# ## 2. Root sampling and its two alternatives
# **Where in the paper:** Algorithm 2, step 3 ("sample a model, simulate a trajectory with it").
# The claim: drawing one posterior sample at the root of each simulated trajectory gives the
# BAMDP's distribution of histories, without ever computing a belief.
#
# Simulating the BAMDP exactly would mean sampling $s_{t+1}$ from the belief-averaged dynamics
# and updating $b(\theta|h_t)$ at every step. **Root sampling** (Guez et al., 2012) gets the
# same distribution of histories far more cheaply: draw $\theta \sim p(\theta|D)$ **once, at the
# root** of each simulated trajectory, and keep it. Marginally over the draw,
#
# $$p(h_T) = \int p(\theta|D) \prod_{t} \pi(a_t|h_t)\, p(s_{t+1}|s_t, a_t, \theta)\, d\theta ,$$
#
# which is exactly the BAMDP's history distribution: conditioning on the history and
# marginalising over a $\theta$ drawn at the root *is* the Bayesian belief update, done
# implicitly. `rombrl_lite.rollout.simulate` has three modes (`root_sampling=`,
# docs/method.md §2.4):
#
# * `per_trajectory` (the paper's Algorithm 2; the default): $m_{n,t} = m_n$, drawn once per
#   trajectory. The batch holds histories of the BAMDP, from $k$ worlds side by side.
# * `per_batch` (the original code): $m_{n,t} = m$, one draw for the whole batch. One world per
#   TRPO batch.
# * `per_step` (a strawman): a fresh draw $m_{n,t}$ at every step. The MDP of a per-step
#   "mixture" model: no single world is consistent with any history.
#
# ($m_{n,t}$ is the index of the model that predicts step $t$ of trajectory $n$; `simulate`
# returns it as `model_index`.)
#
# Below: from the one real start state, `n_sim` trajectories under the fixed policy in each mode.

# %%
needs(SETUP, "models", "policy", "task", "starts", "T", "k")
sims = {mode: simulate(models, policy, task, starts, T, root_sampling=mode,
                       generator=torch.Generator().manual_seed(seed + 10 + i))
        for i, mode in enumerate(ROOT_SAMPLING)}

# invariants of the three modes (asserted at every profile)
idx = {mode: sim.model_index for mode, sim in sims.items()}
assert all(sim.batch.mask.all() for sim in sims.values()), "no simulated trajectory diverged"
assert (idx["per_trajectory"] == idx["per_trajectory"][:, :1]).all(), \
    "per_trajectory: the model must stay the same along every row"
assert len(idx["per_trajectory"][:, 0].unique()) == k, "per_trajectory: every model is used"
counts = torch.bincount(idx["per_trajectory"][:, 0], minlength=k)
assert counts.max() - counts.min() <= 1, f"per_trajectory draws are balanced: {counts.tolist()}"
assert (idx["per_batch"] == idx["per_batch"][0, 0]).all(), "per_batch: one model everywhere"
switches = (idx["per_step"][:, 1:] != idx["per_step"][:, :-1]).float().mean()
assert switches > 0.5 * (1 - 1 / k), f"per_step: the model must change along rows ({switches:.2f})"
print(f"per_step: the model changes at {float(switches):.0%} of steps "
      f"(i.i.d. draws: {1 - 1 / k:.0%}); per_batch drew model {int(idx['per_batch'][0, 0])}")

# %% [markdown]
# ### Trajectory fans
# Every path is the robot's $(x, y)$ over $T = 200$ steps; colour = the model that predicted the
# step. Grey: the 2 real episodes the posterior was fitted to. Black: the real robot under the
# candidate policy. Under root sampling each path is one coherent world; per batch, the whole batch
# is one world (one colour); per step, every path is a patchwork of all $k$ worlds.

# %%
def draw_paths(ax, obs: torch.Tensor, model_index: torch.Tensor | None, n_max: int = 100):
    """Paths [n, T, ·] in the plane, each segment coloured by its model (black if None)."""
    paths = obs[:n_max, :, :2].numpy()
    segments = np.stack([paths[:, :-1], paths[:, 1:]], 2).reshape(-1, 2, 2)
    if model_index is None:
        lc = LineCollection(segments, colors="k", linewidths=0.6, alpha=0.35, rasterized=True)
    else:
        seg_models = model_index[:n_max, :-1].reshape(-1).numpy()
        lc = LineCollection(segments, colors=colours(seg_models % colours.N), linewidths=0.7,
                            alpha=0.6, rasterized=True)  # a small PDF despite 20k segments
    ax.add_collection(lc)


def draw_data(ax):
    """The real episodes the posterior was fitted to (grey) and the start (triangle)."""
    for ep in real_data.obs:
        ax.plot(ep[:, 0], ep[:, 1], color="0.7", lw=1.0, zorder=0)
    ax.plot(*start_state[0, :2], "k^", ms=8, zorder=5)


# %%
panels = [("real robot (candidate policy)", real_runs.next_obs, None)]
panels += [(f"{mode}", sims[mode].batch.next_obs, idx[mode]) for mode in ROOT_SAMPLING]
all_xy = torch.cat([p[1][..., :2].reshape(-1, 2) for p in panels] + [flat["obs"][:, :2]])
lo, hi = all_xy.amin(0).numpy() - 0.5, all_xy.amax(0).numpy() + 0.5
fig, axes = plt.subplots(1, 4, figsize=(16, 4.6), sharex=True, sharey=True)
for ax, (title, obs, mi) in zip(axes, panels, strict=True):
    draw_data(ax)
    draw_paths(ax, obs, mi)
    ax.set_title(title)
    ax.set(xlim=(lo[0], hi[0]), ylim=(lo[1], hi[1]), xlabel="x (m)", aspect="equal")
axes[0].set_ylabel("y (m)")
axes[0].plot([], [], color="0.7", label=f"{budget['episodes']} real data episodes")
axes[0].plot([], [], color="k", label="real robot, candidate policy")
axes[0].legend(loc="lower left", fontsize=8)
fig.suptitle(f"up to 100 trajectories per panel from the start (3, 0, π); colour = the model "
             f"that predicted the step (k = {k}) [profile {profile}, seed {seed}]", fontsize=11)
fig.tight_layout()
save_figure(fig, "02_trajectory_fans", out_dir)
plt.show()
end_offset = {m: float((sims[m].batch.next_obs[:, -1, :2].mean(0)
                        - real_runs.next_obs[:, -1, :2].mean(0)).norm()) for m in ROOT_SAMPLING}
say(f"per_trajectory: each path keeps one model, all {k} models used; per_batch: every path is "
    f"model {int(idx['per_batch'][0, 0])}; per_step: the model changes at {float(switches):.0%} "
    f"of steps (i.i.d. draws over {k}: {1 - 1 / k:.0%}). Mean end point of each fan, distance "
    "from the real robot's: " + ", ".join(f"{m} {d:.2f} m" for m, d in end_offset.items()) + ".")

# %% [markdown]
# **What to notice** (the numbers are printed under the figure). Under `per_trajectory` every path
# keeps one colour and the $k$ worlds fan out side by side; under `per_batch` the whole batch is
# one colour, one world, and the fan is narrow; under `per_step` every path is a patchwork (the
# model changes at almost every step, as i.i.d. draws would) and its fan is narrower than
# per_trajectory's (measured below). The fans also end away from the real robot's endpoints (the
# printed distances): the candidate arc runs where the two real episodes are thin, so the samples
# disagree there and are, on average, off. That is the setting of the paper's claim: the spread of
# the fan is the posterior's uncertainty, and only root sampling shows it whole in every batch.

# %% [markdown]
# ### The spread of the predicted final states
# The final position $p_T = (x_T, y_T)$ of each trajectory. The spread is the RMS distance to
# the mean, $S = \sqrt{\frac1n\sum_n \|p_T^n - \bar p_T\|^2}$. Under `per_trajectory` it splits
# exactly (law of total variance over the $n_j$ trajectories of each model $j$) into the spread
# **within** a model (the policy's action noise) and **between** models (the epistemic
# uncertainty): $S^2 = S_\text{within}^2 + S_\text{between}^2$ with
# $S_\text{within}^2 = \sum_j \frac{n_j}{n} S_j^2$ and
# $S_\text{between}^2 = \sum_j \frac{n_j}{n}\|\bar p_T^{\,j} - \bar p_T\|^2$.

# %%
def spread(points: torch.Tensor) -> float:
    return float((points - points.mean(0)).pow(2).sum(1).mean().sqrt())


final = {mode: sims[mode].batch.next_obs[:, -1, :2] for mode in ROOT_SAMPLING}
final_real = real_runs.next_obs[:, -1, :2]
m_traj = idx["per_trajectory"][:, 0]
share = torch.bincount(m_traj, minlength=k).float() / len(m_traj)  # n_j / n
model_means = torch.stack([final["per_trajectory"][m_traj == j].mean(0) for j in range(k)])
within = float((share * torch.stack([(final["per_trajectory"][m_traj == j] - model_means[j])
                                     .pow(2).sum(1).mean() for j in range(k)])).sum().sqrt())
between = float((share * (model_means - final["per_trajectory"].mean(0)).pow(2).sum(1)).sum()
                .sqrt())

# %% [markdown]
# `per_batch` shows only one model's within-spread per batch; its between-model spread appears
# only across batches: the diamonds below are the mean final positions of `n_grad_batches`
# separate per-batch batches of 20 trajectories (one TRPO batch of the paper's 4000 steps
# each), and each sits near its own world's mean. `per_step` averages
# the models' errors along every path, so its fan is barely wider than one model's: the
# simulated future looks more certain than the belief is (checked at the quick and paper
# budgets: the per-step spread is at least 15 % below the per-trajectory spread).

# %%
batch_means = torch.stack([
    simulate(models, policy, task, start_state.repeat(batch_size, 1), T,
             root_sampling="per_batch", generator=torch.Generator().manual_seed(seed + 100 + r)
             ).batch.next_obs[:, -1, :2].mean(0)
    for r in range(budget["n_grad_batches"])])
spreads = {"real": spread(final_real), **{m: spread(final[m]) for m in ROOT_SAMPLING},
           "per_trajectory_within": within, "per_trajectory_between": between,
           "per_batch_across_batches": spread(batch_means)}
bias = {m: float((final[m].mean(0) - final_real.mean(0)).norm()) for m in ROOT_SAMPLING}
for name, value in spreads.items():
    print(f"spread of p_T, {name:>26s}: {value:.3f} m")
print("distance of the mean predicted p_T from the real mean: "
      + ", ".join(f"{m} {v:.3f} m" for m, v in bias.items()))
assert abs(within**2 + between**2 - spreads["per_trajectory"] ** 2) < 1e-3 * (
    spreads["per_trajectory"] ** 2 + 1e-6), "law of total variance"
if profile != "smoke":  # the claim of the markdown above, with its margin
    assert spreads["per_step"] <= 0.85 * spreads["per_trajectory"], \
        f"per_step should shrink the spread of p_T by >= 15 % vs per_trajectory: {spreads}"

# %%
def draw_final_scatter(axes) -> None:
    """Three panels of final positions p_T: per_trajectory, per_batch (+ batch means), per_step."""
    scatter_panels = [
        ("per_trajectory (colour = model)", final["per_trajectory"],
         colours(m_traj.numpy() % colours.N)),
        ("per_batch: one batch (squares),\nmeans of 20-trajectory batches (diamonds)",
         final["per_batch"], "tab:olive"),
        ("per_step", final["per_step"], "tab:purple"),
    ]
    for ax, (title, points, colour) in zip(axes, scatter_panels, strict=True):
        ax.scatter(*final_real.T, s=14, c="k", marker="x", label="real robot", zorder=4)
        ax.scatter(*points.T, s=10, c=colour, alpha=0.6, marker="s" if "batch" in title else "o")
        ax.set(xlabel="$x_T$ (m)", title=title)
        ax.title.set_fontsize(9)
    axes[1].scatter(*batch_means.T, s=40, c="tab:olive", marker="D", edgecolors="k", zorder=5)
    axes[0].set_ylabel("$y_T$ (m)")
    axes[0].legend(fontsize=8, loc="lower right")
    for ax in axes[1:]:
        ax.sharex(axes[0])
        ax.sharey(axes[0])


def draw_spread_bars(ax) -> None:
    """The spreads of p_T as horizontal bars, per_trajectory split into within and between."""
    names = ["real", "per_trajectory", "per_trajectory_within", "per_trajectory_between",
             "per_batch", "per_batch_across_batches", "per_step"]
    labels = ["real robot", "per_trajectory\n(total)", "  within\n  a model",
              "  between\n  models", "per_batch\n(one batch)", "per_batch\n(across batches)",
              "per_step"]
    bar_colours = ["k", "tab:blue", "lightsteelblue", "steelblue", "tab:olive",
                   "darkolivegreen", "tab:purple"]
    ax.barh(range(len(names)), [spreads[n] for n in names], color=bar_colours)
    ax.set_yticks(range(len(names)), labels, fontsize=8)
    ax.invert_yaxis()
    ax.set(xlabel="RMS spread of $p_T$ (m)", title="spread of the final position")


# %%
fig, axes = plt.subplots(1, 4, figsize=(17, 4.2), gridspec_kw={"width_ratios": [1, 1, 1, 1.1]})
draw_final_scatter(axes[:3])
draw_spread_bars(axes[3])
fig.suptitle(f"where the simulated robot ends after T = {T} steps [profile {profile}]",
             fontsize=11)
fig.tight_layout()
save_figure(fig, "02_final_state_spread", out_dir)
plt.show()
S, S_step = spreads["per_trajectory"], spreads["per_step"]
say(f"per_trajectory: S = {S:.3f} m = sqrt({within:.3f}² within + {between:.3f}² between); the "
    f"between-model (epistemic) part is {'larger' if between > within else 'smaller'} than the "
    f"within-model part. One per_batch batch: {spreads['per_batch']:.3f} m; its batch means "
    f"across {len(batch_means)} batches: {spreads['per_batch_across_batches']:.3f} m. per_step: "
    f"{S_step:.3f} m, {1 - S_step / S:.0%} below per_trajectory. Real robot: "
    f"{spreads['real']:.3f} m; the modes' mean p_T miss the real mean by "
    f"{min(bias.values()):.2f}-{max(bias.values()):.2f} m.")

# %% [markdown]
# **What to notice** (numbers printed under the figure). The per-trajectory spread of $p_T$ splits
# exactly into a within-model part (the policy's action noise) and a between-model part (the
# posterior's disagreement, the epistemic uncertainty): the bars and the printed sum of squares.
# One per-batch batch shows only one world's within-spread, yet its batch means (the diamonds)
# jump across batches (compare their printed spread with the between-model part): the
# between-model spread is still there, spread out over time. Per step shrinks the fan (checked: by
# at least 15 % against per trajectory), towards one model's within-spread: the mixture averages
# the worlds' errors along every path and hides their disagreement. So a per-step simulator would
# make the simulated future look more certain than the belief is, which is what the paper's root
# sampling avoids. The real robot's own spread (the black bar) is well below the per-trajectory
# fan's: the simulated fans are wider than reality because the posterior is uncertain, and offset
# from it (the printed misses) because it is wrong where the data are thin.

# %% [markdown]
# ## 3. Is the world identifiable from the history?
# **Where in the paper:** the reason it gives for a history-based policy, "beliefs are encoded
# in visited histories" (abstract; docs/method.md §2.4). The claim, tested here: a root-sampled
# history tells which world generated it, so a policy of the history can adapt to that world.
#
# A history-based policy can only act Bayes-adaptively if the history tells it something about
# the world it is in. We compute the belief $b_t(j)$ of section 1 for every simulated history,
# with each model's own likelihood, and ask at each $t$: does the most probable model,
# $\hat\jmath_t = \arg\max_j b_t(j)$, equal the model that will generate the **next** step,
# $m_{n,t}$? That is exactly what a policy needs (a prediction of what its action will do).
#
# * `per_trajectory`: the next step's model is the trajectory's model, so the accuracy should
#   rise from chance $1/k$ at $t = 0$ towards 1 as evidence accumulates.
# * `per_step`: the next step's model is a fresh draw, independent of the history: the accuracy
#   is $1/k$ whatever the history, and no single model explains the history.
# * `per_batch`: identifiable too (one world), but every history of the batch is the same world.
#
# For the belief to be a genuine inference the simulated transitions here include each model's
# learned noise $\mathcal N(0, Q_j)$ (`sample_noise=True`); with the mean predictions of the
# paper's rollouts (`sample_noise=False`, docs/method.md §3.10) the generating model has zero
# residual, which makes identification easier still (printed below as well).

# %%
def history_log_likelihoods(models: SampledModels, batch: Trajectories) -> torch.Tensor:
    """[k, n, T]: ℓ_j(h_t) = Σ_{i<t} log N(s_{i+1}; μ_j(s_i, a_i), Q_j) (ℓ_j(h_0) = 0)."""
    n, horizon = batch.obs.shape[:2]
    x = torch.cat([batch.obs, batch.actions.clamp(-1.0, 1.0)], -1).reshape(n * horizon, -1)
    with torch.no_grad():
        ll = models.log_likelihood(x, batch.next_obs.reshape(n * horizon, -1))
    ll = ll.view(len(models), n, horizon) * batch.mask
    return torch.cat([torch.zeros(len(models), n, 1), ll.cumsum(-1)[..., :-1]], -1), ll


def identification(models: SampledModels, sim, name: str) -> dict:
    cum, step_ll = history_log_likelihoods(models, sim.batch)
    truth = sim.model_index  # [n, T]: the model of step t (what h_t must predict)
    belief = torch.softmax(cum, 0)  # b_t(j) over the k samples, [k, n, T]
    accuracy = (cum.argmax(0) == truth).float().mean(0)  # [T]
    mass = belief.gather(0, truth[None]).squeeze(0).mean(0)  # b_t(m_{n,t}), mean over n
    # nats per step by which the best single model falls short of the generating sequence
    generating = step_ll.gather(0, truth[None]).squeeze(0).sum(-1)  # [n]
    best_single = step_ll.sum(-1).max(0).values  # [n]
    gap = float((generating - best_single).mean()) / T
    late = slice(T // 2, T)  # histories of at least T/2 steps
    return {"mode": name, "accuracy": accuracy, "mass": mass,
            "accuracy_late": float(accuracy[late].mean()), "mass_late": float(mass[late].mean()),
            "gap_per_step": gap, "belief": belief, "truth": truth}


def identified_from(mode: str, level: float = 0.9) -> str:
    """The history length from which the next model is identified >= ``level`` of the time."""
    ok = (ident[mode]["accuracy"] >= level).flip(0).cumprod(0).flip(0)  # 1 from there to T - 1
    return (f"identified >= {level:.0%} of the time from t = {int(T - ok.sum())} on" if ok.any()
            else f"never identified {level:.0%} of the time up to t = {T - 1}")


# %%
needs(SETUP, "models", "policy", "task", "starts", "T", "chance")
ident, ident_mean = {}, {}
for i, mode in enumerate(ROOT_SAMPLING):
    for noisy, store in ((True, ident), (False, ident_mean)):
        sim = simulate(models, policy, task, starts, T, root_sampling=mode, sample_noise=noisy,
                       generator=torch.Generator().manual_seed(seed + 20 + i))
        store[mode] = identification(models, sim, mode)
print(f"chance = 1/k = {chance:.3f}")
for mode in ROOT_SAMPLING:
    a, b = ident[mode], ident_mean[mode]
    print(f"{mode:>15s}: next-step model identified {a['accuracy_late']:.1%} of the time for "
          f"t >= T/2 (learned noise) / {b['accuracy_late']:.1%} (mean predictions); belief on it "
          f"{a['mass_late']:.3f}; generating sequence beats the best single model by "
          f"{a['gap_per_step']:.3f} nats/step")

# %%
fig, axes = plt.subplots(1, 2, figsize=(12, 3.8), sharex=True)
for mode, colour in styles.items():
    axes[0].plot(ident[mode]["accuracy"].numpy(), color=colour, label=mode)
    axes[1].plot(ident[mode]["mass"].numpy(), color=colour, label=mode)
for ax in axes:
    ax.axhline(chance, color="k", ls=":", lw=1, label=f"chance 1/k = {chance:.2f}")
    ax.set(xlabel="history length t (steps)", ylim=(-0.02, 1.02))
    ax.grid(alpha=0.3)
axes[0].set(ylabel="P(argmax$_j\\, b_t(j)$ = next model)",
            title="the model of the next step, identified from $h_t$")
axes[1].set(ylabel="$b_t(m_{n,t})$", title="belief on the model that generates the next step")
axes[0].legend(fontsize=8, loc="center right")
fig.suptitle(f"identifiability of the world from the simulated history, {len(starts)} "
             f"histories per mode, k = {k} [profile {profile}]", fontsize=11)
fig.tight_layout()
save_figure(fig, "02_identifiability", out_dir)
plt.show()
say(*[f"{mode}: {identified_from(mode)}; for t >= T/2 identified {ident[mode]['accuracy_late']:.1%}"
      f" of the time (chance {chance:.1%}), belief on the next step's model "
      f"{ident[mode]['mass_late']:.3f}, generating sequence ahead of the best single model by "
      f"{ident[mode]['gap_per_step']:.3f} nats/step." for mode in ROOT_SAMPLING])

# %% [markdown]
# **What to notice** (numbers printed under the figure). Under `per_trajectory` and
# `per_batch` the curves climb from chance to (nearly) 1 within the first few steps of history
# (the printed $t$) and stay there: after a short history the belief sits on the model that will
# generate the next step. Under `per_step` the curve stays at chance at every history length,
# and the generating *sequence* of models explains the history better than any single model by
# the printed nats per step: no single world explains a per-step history. For the paper: under
# root sampling a history-based policy has something to infer, under per-step sampling it has
# nothing; that is what makes the LSTM policy of RoMBRL worth its cost (the checks below hold
# the claim to numbers).

# %% [markdown]
# ### One history, its belief
# The belief $b_t(j)$ over the $k$ samples for the first simulated history of each mode, after
# $t$ steps. Coloured bar: the model that generates step $t$. Root sampling: the belief collapses on
# the trajectory's own world within a few dozen steps. Per step: the belief also concentrates
# (on whichever sample best explains a patchwork history), but the next step's model is a fresh
# draw, so it is right only by chance.

# %%
SNAPSHOTS = [t for t in (0, 5, 20, 100, T - 1) if t < T]


def belief_reading(mode: str, history: int = 0) -> str:
    """Per snapshot: the belief on the next step's model, and the largest belief if elsewhere."""
    belief, truth = ident[mode]["belief"][:, history], ident[mode]["truth"][history]
    parts = []
    for t in SNAPSHOTS:
        b, top = belief[:, t], int(belief[:, t].argmax())
        on_next = f"{float(b[int(truth[t])]):.2f}"
        parts.append(on_next if top == int(truth[t]) or t == 0
                     else f"{on_next} (largest: sample {top}, {float(b[top]):.2f})")
    return (f"{mode}: belief on the next step's model at t = "
            f"{', '.join(map(str, SNAPSHOTS))}: " + "; ".join(parts))


# %%
fig, axes = plt.subplots(len(ROOT_SAMPLING), len(SNAPSHOTS), figsize=(14, 6), sharex=True,
                         sharey=True)
for row, mode in enumerate(ROOT_SAMPLING):
    belief, truth = ident[mode]["belief"][:, 0], ident[mode]["truth"][0]
    for col, t in enumerate(SNAPSHOTS):
        ax = axes[row, col]
        bar_colour = ["0.75"] * k
        bar_colour[int(truth[t])] = styles[mode]
        ax.bar(range(k), belief[:, t].numpy(), color=bar_colour)
        ax.set_ylim(0, 1.05)
        if row == 0:
            ax.set_title(f"after t = {t} steps")
        if col == 0:
            ax.set_ylabel(f"{mode}\n$b_t(j)$")
        if row == len(ROOT_SAMPLING) - 1:
            ax.set_xlabel("sample j")
fig.suptitle(f"the belief over the k = {k} posterior samples along one simulated history "
             f"(coloured: the model of the next step) [profile {profile}]", fontsize=11)
fig.tight_layout()
save_figure(fig, "02_belief_example", out_dir)
plt.show()
say(*[belief_reading(mode) for mode in ROOT_SAMPLING])


# %% [markdown]
# **What to notice** (the beliefs printed under the figure). In the top two rows the
# coloured bar, the next step's model, gains the belief within the first few steps and keeps
# all of it from then on. In the bottom row the belief is just as sharp, but mostly on a grey
# bar: the sample that happens to explain the patchwork history best, which changes from
# snapshot to snapshot, while the next step's model gets almost no weight. A sharp belief is
# not a correct one: only under root sampling is the world the history points to the world the
# policy will act in.

# %% [markdown]
# **Explore (interactive).** Slide the history length $t$ and pick the mode to watch the belief
# of any simulated history evolve. Headless runs build the widget but never fire it; where the
# widget cannot run (GitHub shows it as a line of text), the figure above is its static
# version: the widget's three modes by five history lengths, for history 0. Other histories
# behave alike: the accuracy curves of the figure before it average over all of them.

# %%
def show_belief(mode="per_trajectory", history=0, t=20):
    fig, ax = plt.subplots(figsize=(6, 2.8))
    bar_colour = ["0.75"] * k
    bar_colour[int(ident[mode]["truth"][history, t])] = styles[mode]
    ax.bar(range(k), ident[mode]["belief"][:, history, t].numpy(), color=bar_colour)
    ax.set(ylim=(0, 1.05), xlabel="sample j", ylabel="$b_t(j)$",
           title=f"{mode}, history {history}, t = {t}")
    plt.show()


try:
    import ipywidgets as widgets

    explorer = widgets.interactive(
        show_belief, mode=widgets.Dropdown(options=list(ROOT_SAMPLING)),
        history=widgets.IntSlider(value=0, min=0, max=len(starts) - 1),
        t=widgets.IntSlider(value=20, min=0, max=T - 1),
    )
    display(explorer)  # noqa: F821 (IPython's display)
except ImportError:
    print("ipywidgets not installed: the interactive view is skipped")

# %% [markdown]
# **The claim, checked** (at the quick and paper budgets): for histories of at least $T/2$
# steps, root sampling lets the next step's model be identified at least **0.8** of the time and
# at least **5x** chance; per-step sampling stays within **1.5x** chance (it cannot beat chance
# in expectation: the next model is independent of the history).

# %%
for mode in ROOT_SAMPLING:
    assert torch.isfinite(ident[mode]["accuracy"]).all() and math.isfinite(
        ident[mode]["gap_per_step"]), mode
if profile != "smoke":
    acc_traj, acc_step = ident["per_trajectory"]["accuracy_late"], ident["per_step"][
        "accuracy_late"]
    assert acc_traj >= 0.8 and acc_traj >= 5 * chance, \
        f"per_trajectory: model identified {acc_traj:.3f} of the time, need >= 0.8 and 5/k"
    assert acc_step <= 1.5 * chance, \
        f"per_step: identification {acc_step:.3f} should be near chance {chance:.3f} (<= 1.5x)"
    assert ident["per_step"]["gap_per_step"] > ident["per_trajectory"]["gap_per_step"], \
        "per_step: no single model explains the history as well as per_trajectory's own"
    print("identifiability claim holds")

# %% [markdown]
# ## 4. What per-batch sampling does to the policy gradient
# **Where in the paper:** nowhere: the paper's Algorithm 2 samples per trajectory, its code per
# batch (docs/method.md §2.4, §9). This section measures what the difference does to one TRPO
# step of Algorithm 2, step 3.
#
# **A recap of TRPO's pieces** (notebook 03 builds each and checks it; docs/method.md §4.2-§4.3).
# From a batch of trajectories, the *advantage* $\hat A_t$ of each step is its reward-to-go
# minus a *baseline*: GAE with $\gamma = \lambda = 1$, and the baseline is rllab's linear
# feature baseline, a least-squares fit of the reward-to-go on features of $(s_t, t)$. The
# advantages are then *standardised* to mean 0 and std 1 over the batch. The *surrogate*
# $L(\phi) = \frac{1}{|\mathcal V|}\sum \frac{\pi_\phi(a_t|h_t)}{\pi_{\text{old}}(a_t|h_t)}
# \hat A_t$ has, at $\phi_{\text{old}}$, the policy gradient as its gradient; TRPO then steps
# along the natural gradient, inside a trust region of mean KL $\delta = 0.01$. This section
# needs only the gradient $\hat g$ of $L$; section 5 runs the whole update.
#
# TRPO improves $J(\pi) = \frac1k\sum_j J_j(\pi)$, $J_j$ the return in world $\theta_j$, with the
# surrogate gradient of one batch, $\hat g = \frac{1}{|\mathcal V|}\sum_{(n,t)}
# \nabla_\phi \log\pi_\phi(a_t|h_t)\, \hat A_t$ (notebook 03).
#
# * **per trajectory**: the 20 trajectories of a batch come from many worlds (all 20 when
#   $k = 20$, the balanced draw deals one trajectory to each); $\hat g$
#   estimates $\nabla J$ of the BAMDP in *every* batch, and the histories of different worlds
#   sit side by side in one batch: a recurrent policy is rewarded, within one update, for acting
#   differently in worlds it can tell apart.
# * **per batch** (the original code): a batch is one world $j$, so $\hat g$ estimates
#   $\nabla J_j$. Over many iterations the worlds average out (unbiased over the draw of $j$),
#   and *within* a batch the returns vary less: the spread between worlds is gone, so the
#   (standardised) advantages reflect only the policy's own action noise. But each TRPO step,
#   held in its trust region, moves towards one world's optimum, the batch means jump from world
#   to world across iterations, and **no batch ever contains two worlds**: a history-based policy
#   gets no signal, within an update, to act differently in worlds it could tell apart (no
#   within-batch belief).
# * **per step**: $\hat g$ is the gradient of another objective, the MDP whose dynamics are the
#   per-step mixture of the models: the average world, not the Bayesian objective.
#
# We measure it on the part of the gradient a student can read: the derivative of the surrogate
# with respect to the policy's mean command $\mu = (\mu_v, \mu_\omega)$ (the output bias of
# the constant policy), a 2-D vector "which way should the command move". For each mode,
# `n_grad_batches` independent batches of 20 trajectories (the paper's 4000 steps) give
# $\hat g_r$; the reference $g^*$ of the BAMDP objective comes from one large independent
# `per_trajectory` batch (`n_ref` trajectories).

# %%
needs(SETUP, "models", "policy", "task", "start_state", "T", "batch_size", "trpo_cfg")


def command_gradient(policy: GaussianMLPPolicy, batch: Trajectories) -> torch.Tensor:
    """∂ surrogate / ∂ mean command at θ_old (standardised GAE advantages, linear baseline)."""
    adv, _, _ = advantages(batch, trpo_cfg)
    with torch.no_grad():
        old_logp = gaussian_log_prob(batch.actions,
                                     *policy.distribution(batch.obs, batch.prev_actions))
    surr = surrogate(policy.distribution(batch.obs, batch.prev_actions), batch, adv, old_logp)
    return flat_grad(surr, [policy.mean_net[-1].bias])


# %%
reference = simulate(models, policy, task, start_state.repeat(budget["n_ref"], 1), T,
                     generator=torch.Generator().manual_seed(seed + 999)).batch
g_ref = command_gradient(policy, reference)
grad_rows = []
for i, mode in enumerate(ROOT_SAMPLING):
    for r in range(budget["n_grad_batches"]):
        batch = simulate(models, policy, task, start_state.repeat(batch_size, 1), T,
                         root_sampling=mode,
                         generator=torch.Generator().manual_seed(seed + 1000 * (i + 1) + r)).batch
        g = command_gradient(policy, batch)
        returns = batch.episode_returns()
        grad_rows.append({"mode": mode, "g": g,
                          "cosine": float(g @ g_ref / (g.norm() * g_ref.norm())),
                          "batch_return": float(returns.mean()),
                          "within_batch_std": float(returns.std())})

# %%
grad_summary = {}
for mode in ROOT_SAMPLING:
    rows = [r for r in grad_rows if r["mode"] == mode]
    gs = torch.stack([r["g"] for r in rows])
    grad_summary[mode] = {
        "grad_cosine_mean": float(np.mean([r["cosine"] for r in rows])),
        "grad_norm_ratio": float(gs.norm(dim=1).mean() / g_ref.norm()),
        "within_batch_return_std": float(np.mean([r["within_batch_std"] for r in rows])),
        "across_batch_return_std": float(np.std([r["batch_return"] for r in rows])),
    }
    print(f"{mode:>15s}: cos(ĝ, g*) = {grad_summary[mode]['grad_cosine_mean']:.3f}, "
          f"‖ĝ‖/‖g*‖ = {grad_summary[mode]['grad_norm_ratio']:.2f}; return std within a "
          f"batch {grad_summary[mode]['within_batch_return_std']:.2f}, of the batch mean "
          f"across batches {grad_summary[mode]['across_batch_return_std']:.2f}")
print(f"g* = ({float(g_ref[0]):.4f}, {float(g_ref[1]):.4f}) (d surrogate / d (mu_v, mu_omega))")

# %% [markdown]
# **The figure.** Top row, one panel per mode on the same axes: each dot is one batch's
# $\hat g$ in the plane of the mean command, the black arrow is $g^*$ and the coloured arrow the
# mode's mean $\hat g$ (the title gives the printed cosine and length ratio). Bottom row, one
# column per mode: the length of each batch's $\hat g$ relative to $g^*$, the return spread
# inside each batch, and the batch-mean returns (their spread across batches is what a
# sequence of TRPO steps sees).

# %%
def mode_values(value) -> list[np.ndarray]:
    """One array per mode (in ROOT_SAMPLING order) of ``value(row)`` over the rows of grad_rows."""
    return [np.array([value(r) for r in grad_rows if r["mode"] == m]) for m in ROOT_SAMPLING]


def strip(ax, values: list[np.ndarray], note: str, fmt: str = ".2f") -> None:
    """Per mode: a violin (enough batches), the batches as jittered dots, and above them the
    ``note`` ("mean" or "std") of the mode's values."""
    if min(len(v) for v in values) >= 5:
        parts = ax.violinplot(values, positions=range(len(values)), showextrema=False)
        for body, mode in zip(parts["bodies"], ROOT_SAMPLING, strict=True):
            body.set(facecolor=styles[mode], alpha=0.25)
    for i, (v, mode) in enumerate(zip(values, ROOT_SAMPLING, strict=True)):
        jitter = np.random.default_rng(i).uniform(-0.12, 0.12, len(v))
        ax.scatter(i + jitter, v, s=12, color=styles[mode], alpha=0.8, lw=0)
        value = np.std(v) if note == "std" else np.mean(v)
        ax.text(i, 0.97, f"{note} {value:{fmt}}", transform=ax.get_xaxis_transform(),
                ha="center", va="top", fontweight="bold",
                color=0.7 * np.array(to_rgb(styles[mode])))  # the mode's colour, darker
    top = max(float(v.max()) for v in values)
    ax.set_ylim(top=top + 0.22 * (top - min(float(v.min()) for v in values) or 1.0))
    ax.set_xlim(-0.6, len(values) - 0.4)
    ax.set_xticks(range(len(values)), [m.replace("_", "\n", 1) for m in ROOT_SAMPLING])
    ax.grid(axis="y", alpha=0.3)


# %%
def gradient_panel(ax, mode: str, g_star: np.ndarray) -> None:
    """One mode's batch gradients ĝ_r as dots; g* (black) and the mean ĝ (colour) as arrows."""
    gs = torch.stack([r["g"] for r in grad_rows if r["mode"] == mode]).numpy()
    ax.axhline(0, color="0.6", lw=0.6)
    ax.axvline(0, color="0.6", lw=0.6)
    ax.scatter(gs[:, 0], gs[:, 1], s=16, color=styles[mode], alpha=0.55, lw=0,
               label=f"one batch's $\\hat g$ ({batch_size} trajectories)")
    for tip, colour, width, z in ((gs.mean(0), styles[mode], 3.0, 3), (g_star, "k", 1.4, 4)):
        ax.annotate("", xy=tuple(tip), xytext=(0, 0), zorder=z,
                    arrowprops=dict(arrowstyle="-|>", color=colour, lw=width, shrinkA=0,
                                    shrinkB=0))
    ax.scatter(*gs.mean(0), s=70, color=styles[mode], edgecolors="k", zorder=5,
               label="mean $\\hat g$ of the mode")
    ax.scatter(*g_star, s=220, marker="*", color="k", zorder=6,
               label=f"$g^*$ ({budget['n_ref']} per_trajectory trajectories)")
    row = grad_summary[mode]
    ax.set_title(f"{mode}\ncos($\\hat g$, $g^*$) = {row['grad_cosine_mean']:.2f},  "
                 f"‖$\\hat g$‖/‖$g^*$‖ = {row['grad_norm_ratio']:.2f}")
    ax.set_xlabel("$\\partial L / \\partial \\mu_v$ (speed)")
    ax.grid(alpha=0.3)


# %%
def gradient_reading(mode: str) -> str:
    """One mode's gradient numbers, for the figure's reading."""
    row = grad_summary[mode]
    gs = torch.stack([r["g"] for r in grad_rows if r["mode"] == mode]).numpy()
    return (f"{mode}: mean cos(ĝ, g*) {row['grad_cosine_mean']:.3f}, ‖ĝ‖/‖g*‖ "
            f"{row['grad_norm_ratio']:.2f}, 'turn more' in {int((gs[:, 1] > 0).sum())} of "
            f"{len(gs)} batches; return std within a batch {row['within_batch_return_std']:.1f},"
            f" of the batch means across batches {row['across_batch_return_std']:.1f}.")


FONTS = {"font.size": 10, "axes.titlesize": 10, "axes.labelsize": 10, "legend.fontsize": 9,
         "xtick.labelsize": 9, "ytick.labelsize": 9}
KEY = [Line2D([], [], ls="", marker="o", ms=5, color="0.5", label="one batch's $\\hat g$"),
       Line2D([], [], ls="", marker="o", ms=8, mfc="0.5", mec="k",
              label="mean $\\hat g$ of the mode (arrow)"),
       Line2D([], [], ls="", marker="*", ms=14, color="k",
              label=f"$g^*$, {budget['n_ref']} per_trajectory\ntrajectories (black arrow)")]


# %%
with plt.rc_context(FONTS):
    fig, axes = plt.subplots(2, 3, figsize=(14, 8.6), gridspec_kw={"height_ratios": [1.2, 1]})
    for ax, mode in zip(axes[0], ROOT_SAMPLING, strict=True):
        gradient_panel(ax, mode, g_ref.numpy())
    # the same limits in the three panels: every gradient, g* and the origin
    points = np.vstack([torch.stack([r["g"] for r in grad_rows]).numpy(), g_ref.numpy()[None],
                        np.zeros((1, 2))])
    pad = 0.08 * (points.max(0) - points.min(0))
    for ax in axes[0]:
        ax.set(xlim=(points[:, 0].min() - pad[0], points[:, 0].max() + pad[0]),
               ylim=(points[:, 1].min() - pad[1], points[:, 1].max() + pad[1]))
    for ax in axes[0, 1:]:
        ax.tick_params(labelleft=False)
    axes[0, 0].set_ylabel("$\\partial L / \\partial \\mu_\\omega$ (turn rate)")
    axes[0, 2].legend(handles=KEY, loc="upper left", bbox_to_anchor=(1.03, 1.0))
    strip(axes[1, 0], mode_values(lambda r: float(r["g"].norm() / g_ref.norm())), "mean")
    axes[1, 0].axhline(1.0, color="k", ls=":", lw=1)
    axes[1, 0].set(ylabel="‖$\\hat g$‖ / ‖$g^*$‖ (dotted: 1)", title="length of one batch's "
                   "gradient")
    strip(axes[1, 1], mode_values(lambda r: r["within_batch_std"]), "mean", ".1f")
    axes[1, 1].set(ylabel="return std inside the batch", title="return spread within a batch")
    strip(axes[1, 2], mode_values(lambda r: r["batch_return"]), "std", ".1f")
    axes[1, 2].set(ylabel="batch-mean return", title="batch means, one dot per batch")
    fig.suptitle(f"{budget['n_grad_batches']} TRPO batches of {batch_size} x {T} simulated "
                 f"steps per mode [profile {profile}, seed {seed}]", fontsize=11)
    fig.tight_layout()
    save_figure(fig, "02_policy_gradient", out_dir)
    plt.show()
say(*[gradient_reading(mode) for mode in ROOT_SAMPLING])

# %% [markdown]
# **What to notice** (numbers printed under the figure). All three modes agree on the
# direction: the mean cosines with $g^*$ are all close to 1, and (nearly) every batch says "turn
# more" ($\partial L/\partial\mu_\omega > 0$). They differ in the length of $\hat g$ and in
# where the return variance sits. Within a batch the returns spread more under root sampling
# than per batch (checked below); across batches it is the other way round for per batch, whose
# batch means jump (checked: at least twice root sampling's spread). Each per-batch batch is one
# world, and a different world each time.
#
# **Why.** With the between-world spread absent from their returns, the standardised
# advantages of a per-batch (or per-step) batch correlate more with the actions, hence the
# longer gradients. Under root sampling part of the return variance is the *world*, which no
# baseline of $s_t$ alone can explain; that variance is the price of having all worlds in every
# batch. The cost of per-batch sampling is not a noisier step on a Markov policy like this one:
# it is that each step serves one world, and that a history-based policy never sees two worlds
# side by side.
#
# **Checked** (at the quick and paper budgets): within a per-batch batch the return spread is
# smaller than under root sampling, while the batch means jump from world to world across
# batches (their std at least twice root sampling's).

# %%
for mode, row in grad_summary.items():
    assert all(math.isfinite(v) for v in row.values()), (mode, row)
if profile != "smoke":
    pb, pt = grad_summary["per_batch"], grad_summary["per_trajectory"]
    assert pb["within_batch_return_std"] < pt["within_batch_return_std"], \
        f"per_batch: one world per batch, less spread within the batch: {grad_summary}"
    assert pb["across_batch_return_std"] >= 2 * pt["across_batch_return_std"], \
        f"per_batch: batch means should jump between worlds (>= 2x): {grad_summary}"
    print("per-batch claims hold")

# %% [markdown]
# ## 5. A short TRPO run per mode
# **Where in the paper:** the inner loop of Algorithm 2, step 3 (TRPO on root-sampled
# histories, Inner = 50 for goal switching in its appendix; docs/method.md §2.2, §7.1). The
# claim: policy search on the posterior samples improves the policy on the real system.
#
# Finally the three modes drive an actual policy search: the history-based LSTM policy
# $\pi(a|h_t, s_t)$ (32 units, docs/method.md §4.1) trained by TRPO ($\delta = 0.01$,
# docs/method.md §4.2) on batches of 20 simulated trajectories (the paper's 4000 Samples) for
# `trpo_iters` iterations (the paper's Inner = 50 for goal switching), all on the same $k$
# samples, from the same initial policy, one seed. The task's reward is the paper's,
# $-\|(6, -6) - p'\|$ minus a small control cost. Every `eval_every` iterations we record
#
# * the BAMDP objective estimated on the samples, $\hat J = \frac1k\sum_j R_j(\pi)$, the return
#   of the deterministic policy in each world (`model_returns`, the original code's validation
#   score, docs/method.md §4.4);
# * the real robot's return under the deterministic policy (one episode: the robot and the
#   policy mean are deterministic).
#
# This is one inner loop of one outer iteration, on 400 real steps that never came near the
# goal: expect $\hat J$ to rise in every mode and the real return to rise less. The gap is the
# posterior's error far from its data, where the samples agree with each other more than with
# the real robot; the outer loop's next real rollout is what shrinks it. Whether one mode beats
# another cannot be decided from one seed and one iteration; the paper's sample-efficiency
# claim is about the whole loop (notebooks 04 and 05).

# %%
needs(SETUP, "models", "task", "start_state", "T", "batch_size", "trpo_cfg")
env = make_env("diff_drive")


def evaluate(lstm: GaussianLSTMPolicy) -> tuple[float, float]:
    j_hat = float(model_returns(models, lstm, task, start_state, T).mean())
    real = float(collect(env, lstm, T, n_episodes=1, exploration="deterministic")
                 .episode_returns()[0])
    return j_hat, real


def trpo_run(mode: str, i: int) -> list[dict]:
    """TRPO on ``mode``'s simulated batches from a fresh LSTM (seeded): the evaluation rows."""
    torch.manual_seed(seed)
    lstm = GaussianLSTMPolicy(task.obs_dim, task.act_dim)
    gen = torch.Generator().manual_seed(seed + 5000 + i)
    rows = [{"iteration": 0, "max_kl": 0.0, **dict(zip(("j_hat", "real"), evaluate(lstm),
                                                       strict=True))}]
    max_kl = 0.0
    for it in range(1, budget["trpo_iters"] + 1):
        batch = simulate(models, lstm, task, start_state.repeat(batch_size, 1), T,
                         root_sampling=mode, generator=gen).batch
        max_kl = max(max_kl, update(lstm, batch, trpo_cfg)["mean_kl"])
        if it % budget["eval_every"] == 0 or it == budget["trpo_iters"]:
            rows.append({"iteration": it, "max_kl": max_kl,
                         **dict(zip(("j_hat", "real"), evaluate(lstm), strict=True))})
    return rows


# %%
def trpo_reading(mode: str) -> str:
    """Ĵ and the real return of one mode: start, the real return's peak, end."""
    rows = trpo_curves[mode]
    peak = max(range(len(rows)), key=lambda i: rows[i]["real"])
    first, best, last = rows[0], rows[peak], rows[-1]
    text = (f"{mode}: Ĵ {first['j_hat']:.0f} -> {last['j_hat']:.0f}; real return "
            f"{first['real']:.0f} -> peak {best['real']:.0f} at iteration {best['iteration']} -> "
            f"{last['real']:.0f} at {last['iteration']}; gap Ĵ - real at the end "
            f"{last['j_hat'] - last['real']:.0f}.")
    if peak < len(rows) - 1 and last["j_hat"] > best["j_hat"] and last["real"] < best["real"]:
        text += (f" Exploitation: after the real peak Ĵ rose by {last['j_hat'] - best['j_hat']:.0f}"
                 f" while the real return fell by {best['real'] - last['real']:.0f}.")
    else:
        text += " No exploitation seen: the real return did not fall while Ĵ rose."
    return text


# %%
trpo_curves = {}
for i, mode in enumerate(ROOT_SAMPLING):
    t0 = time.perf_counter()
    trpo_curves[mode] = rows = trpo_run(mode, i)
    print(f"{mode:>15s}: Ĵ {rows[0]['j_hat']:7.1f} -> {rows[-1]['j_hat']:7.1f}, real return "
          f"{rows[0]['real']:7.1f} -> {rows[-1]['real']:7.1f} "
          f"({time.perf_counter() - t0:.0f} s for {budget['trpo_iters']} TRPO iterations)")

# %%
fig, axes = plt.subplots(1, 2, figsize=(12, 3.8), sharey=True)
for mode, rows in trpo_curves.items():
    its = [r["iteration"] for r in rows]
    axes[0].plot(its, [r["j_hat"] for r in rows], "o-", ms=3, color=styles[mode], label=mode)
    axes[1].plot(its, [r["real"] for r in rows], "o-", ms=3, color=styles[mode], label=mode)
axes[0].set(xlabel="TRPO iteration", ylabel="return (T = 200)",
            title="$\\hat J$: mean return over the k posterior samples")
axes[1].set(xlabel="TRPO iteration", title="the real robot")
for ax in axes:
    ax.grid(alpha=0.3)
axes[0].legend(fontsize=8)
fig.suptitle(f"LSTM policy, TRPO on simulated batches of {batch_size} x {T} steps, one seed "
             f"[profile {profile}, seed {seed}]", fontsize=10)
fig.tight_layout()
save_figure(fig, "02_trpo_modes", out_dir)
plt.show()
say(*[trpo_reading(mode) for mode in ROOT_SAMPLING])

# %% [markdown]
# **What to notice** (numbers printed under the figure). On the models (left) $\hat J$ climbs in
# every mode (checked below). On the real robot (right) the return rises less; the printed lines
# give, per mode, where it peaked and whether it then fell while $\hat J$ went on rising (marked
# *Exploitation*). Where $\hat J$ keeps rising while the real return falls, TRPO is improving the
# policy on what the samples get wrong: far from the 400 real steps the samples agree with each
# other more than with the robot, and the policy heads there. This is **model exploitation**, the
# failure the paper is about: an ensemble (ME-TRPO) or a posterior (RoMBRL) is there to make the
# models disagree where they do not know, and the outer loop's next real rollout, taken with this
# policy, puts real data exactly where the models were wrong. Scoring the policy on the same
# models (docs/method.md §4.4) cannot see it; only the real evaluation does. The gap between $\hat
# J$ and the real return at the end is the posterior's error far from its data. The order of the
# modes is one seed's and means nothing.
#
# **Checked**: every accepted TRPO step kept the mean KL within $\delta$; at the quick and paper
# budgets, $\hat J$ rose in every mode by at least 10 % of $|\hat J_0|$ (TRPO works on the
# models; nothing is claimed about the modes' order).

# %%
for mode, rows in trpo_curves.items():
    assert rows[-1]["max_kl"] <= trpo_cfg.max_kl + 1e-9, f"{mode}: KL above δ"
    assert all(math.isfinite(r["j_hat"]) and math.isfinite(r["real"]) for r in rows), mode
    if profile != "smoke":
        gain = rows[-1]["j_hat"] - rows[0]["j_hat"]
        assert gain >= 0.1 * abs(rows[0]["j_hat"]), \
            f"{mode}: Ĵ rose by {gain:.1f}, less than 10 % of |Ĵ_0| = {abs(rows[0]['j_hat']):.1f}"

# %% [markdown]
# ## Numbers
# Everything measured above goes to `out_dir/02_root_sampling.csv` (one row per quantity): the
# spreads and biases of section 2, the identification of section 3, the gradient summary of
# section 4 and the TRPO curves of section 5.

# %%
needs("sections 2-5", "spreads", "bias", "ident", "ident_mean", "grad_summary", "trpo_curves",
      "chance")
summary_rows = [{"quantity": f"spread_pT_{name}", "value": v} for name, v in spreads.items()]
summary_rows += [{"quantity": f"bias_pT_{m}", "value": v} for m, v in bias.items()]
for mode in ROOT_SAMPLING:
    summary_rows += [
        {"quantity": f"ident_accuracy_late_{mode}", "value": ident[mode]["accuracy_late"]},
        {"quantity": f"ident_accuracy_late_mean_pred_{mode}",
         "value": ident_mean[mode]["accuracy_late"]},
        {"quantity": f"ident_belief_late_{mode}", "value": ident[mode]["mass_late"]},
        {"quantity": f"ident_gap_nats_per_step_{mode}", "value": ident[mode]["gap_per_step"]},
    ]
    summary_rows += [{"quantity": f"{key}_{mode}", "value": v}
                     for key, v in grad_summary[mode].items()]
for mode, rows in trpo_curves.items():
    summary_rows += [{"quantity": f"trpo_j_hat_{when}_{mode}", "value": rows[i]["j_hat"]}
                     for when, i in (("start", 0), ("end", -1))]
    summary_rows += [{"quantity": f"trpo_real_return_{when}_{mode}", "value": rows[i]["real"]}
                     for when, i in (("start", 0), ("end", -1))]
summary_rows.append({"quantity": "chance_1_over_k", "value": chance})
out = Path(out_dir)
out.mkdir(parents=True, exist_ok=True)
tmp = out / ".02_root_sampling.csv.tmp"
with tmp.open("w", newline="") as fh:
    writer = csv.DictWriter(fh, fieldnames=["quantity", "value"])
    writer.writeheader()
    writer.writerows({"quantity": r["quantity"], "value": f"{r['value']:.4f}"}
                     for r in summary_rows)
tmp.replace(out / "02_root_sampling.csv")
print(f"notebook body ran in {time.perf_counter() - t_start:.0f} s")

# %% [markdown]
# ## Exercises
# Each re-runs one section after changing one thing (the `needs(...)` line of a section says
# what it takes from the setup); each takes one to two minutes at the quick profile.
#
# **Exercise 1** (section 2). The policy's own noise. Set `ACTION_STD = 0.3` in a new cell,
# re-run the cell that defines `policy` and `real_runs` (under "The question asked of the
# models"), then section 2. *Expect:* the within-model part of the per-trajectory spread of
# $p_T$ more than doubles (it is the policy's action noise), while the between-model part,
# the posterior's disagreement along the mean path, does not grow with it: the epistemic share
# of the fan shrinks. The width of a fan is a measure of the posterior's uncertainty only
# together with that split.
#
# **Exercise 2** (section 3). Fewer worlds. Set `models = models.subset(range(5))`,
# `k = len(models)` and `chance = 1 / k`, then re-run section 3. *Expect:* chance rises to 0.2;
# under root sampling the world is still identified almost always, and from a slightly shorter
# history than with $k = 20$ (fewer worlds to tell apart); under per-step sampling the accuracy
# sits at the new chance, 0.2. (Re-run the setup to restore $k = 20$.)
#
# **Exercise 3** (section 4). Longer batches. Set `batch_size = 100` in "What every section
# uses" and re-run section 4 (five times its time). *Expect:* the across-batch std of the
# `per_trajectory` batch means shrinks two- to threefold: the balanced draw already deals
# every world into every batch, and five times as many trajectories average the action noise
# down. `per_batch`'s stays about as large as printed above: each of its batches is still a
# single world, however long it is, and what it varies by is the world.
#
# **Exercise 4** (section 5). Let TRPO run for the paper's Inner = 50 iterations on one mode:
# `budget["trpo_iters"] = 50`, then `rows = trpo_run("per_trajectory", 0)` and print
# `[(r["iteration"], round(r["j_hat"]), round(r["real"])) for r in rows]` (about two minutes).
# *Expect:* $\hat J$ goes on climbing to iteration 50, while the real return stays below its
# early peak: the gap between them at the end is wider than after 25 iterations. More
# optimisation on the same models is more exploitation of their errors; only new real data
# (the next outer iteration) closes the gap.

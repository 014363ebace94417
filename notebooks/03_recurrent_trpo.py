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
# # 03 · Recurrent TRPO: from the policy gradient to a history-based policy
#
# RoMBRL (docs/method.md §4) improves its policy by **TRPO** on simulated histories, and its
# policy is **history-based**: an LSTM reads $[s_t, a_{t-1}]$, so it can act on what the history
# reveals about the unknown dynamics. This notebook builds TRPO from its pieces with the
# package's own functions (`rombrl_lite.trpo`), checks each piece against a direct computation,
# then
#
# 1. shows TRPO learn a real MuJoCo task (gymnasium `InvertedPendulum-v5`);
# 2. shows why the paper needs the history: with the velocities removed from the observation,
#    a memoryless MLP policy cannot balance the pole, the LSTM policy can, at equal samples.
#
# **Where in the paper.** Step 3 of the paper's Algorithm 2 (and of Algorithm 1, ME-TRPO):
# the policy is improved by TRPO on simulated trajectories, with the constants of the paper's
# appendix (δ = 0.01, 10 conjugate-gradient iterations, backtracking 0.8, 15 tries; docs/method.md
# §4.2). The paper's claim for this part: since the belief over the dynamics is encoded in the
# visited history, a history-based (recurrent) policy trained end to end by recurrent TRPO can
# act on it, where a policy of the current state alone cannot (docs/method.md §2.4, §4.3).
# Notebook 02 uses these pieces on simulated histories; here they are built and tested on a
# real task.

# %% tags=["parameters"]
profile: str = "quick"
seeds: list[int] | None = None  # None: by profile (smoke [0], quick and paper [0, 1, 2])
out_dir: str | None = None  # None: ../figures (smoke: _build/smoke/figures, git-ignored)
results_dir: str | None = None  # None: ../results (smoke: _build/smoke/results, git-ignored)

# %%
from rombrl_lite.figures import notebook_dirs
from rombrl_lite.profiles import by_profile, check_profile, check_seeds

check_profile(profile)
out_dir, results_dir = notebook_dirs(profile, out_dir, results_dir)
if seeds is None:
    seeds = by_profile(profile, smoke=[0], quick=[0, 1, 2], paper=[0, 1, 2])
seeds = check_seeds(seeds)[: by_profile(profile, smoke=1, quick=len(seeds), paper=len(seeds))]
budget = by_profile(
    profile,
    smoke=dict(iterations=3, steps_per_iter=300, horizon=50),
    quick=dict(iterations=40, steps_per_iter=2000, horizon=100),
    paper=dict(iterations=150, steps_per_iter=5000, horizon=200),
)
print(profile, seeds, budget)

# %%
# ruff: noqa: E402  (a notebook: imports come after the papermill parameters cell)
import json
import math
import textwrap
from pathlib import Path

import gymnasium as gym
import matplotlib.pyplot as plt
import numpy as np
import torch
from gymnasium.wrappers import RescaleAction, TransformObservation

from rombrl_lite import set_threads
from rombrl_lite.baselines import train_trpo
from rombrl_lite.config import BEFORE_ORIGINAL_RULES
from rombrl_lite.plotting import mean_std_curve, save_figure
from rombrl_lite.policies import GaussianLSTMPolicy, GaussianMLPPolicy, gaussian_log_prob, mean_kl
from rombrl_lite.records import added_since, diff_dicts
from rombrl_lite.results import atomic_write_text, read_metrics, write_config, write_csv
from rombrl_lite.rollout import collect
from rombrl_lite.trpo import (
    TRPOConfig,
    advantages,
    conjugate_gradient,
    fisher_vector_product,
    flat_grad,
    flat_params,
    set_flat_params,
    surrogate,
    update,
)

set_threads(1)


def say(text: str) -> None:
    """Print a reading (its numbers come from this run), each line wrapped for the page."""
    print("\n".join(textwrap.fill(line, 100, subsequent_indent="  ")
                    for line in text.split("\n")))


# %% [markdown]
# ## The task
# **Where in the paper:** nowhere: the paper trains on its models' simulated histories. This
# small real task lets the TRPO of Algorithm 2, step 3 be checked on its own, in seconds.
#
# `InvertedPendulum-v5`: a cart moves on a rail to keep a pole upright; reward 1 per step, the
# episode terminates when the pole tips over (|angle| > 0.2 rad). Observation
# $s = (x, \vartheta, \dot x, \dot\vartheta)$, one action rescaled to $[-1, 1]$ as in the
# paper's environments. The partially observed version keeps only the positions $(x,\vartheta)$:
# the velocities must then be inferred from the history.


# %%
def inverted_pendulum() -> gym.Env:
    return RescaleAction(gym.make("InvertedPendulum-v5"), np.float32(-1), np.float32(1))


def inverted_pendulum_no_velocity() -> gym.Env:
    env = inverted_pendulum()
    space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float64)
    return TransformObservation(env, lambda obs: obs[:2], space)  # keep (x, angle)


# %% [markdown]
# ## 1. Policy gradient
# **Where in the paper:** Algorithm 2, step 3: the policy gradient of the surrogate on a batch
# of (simulated) histories, with the appendix's choices γ = λ = 1, standardised advantages and
# rllab's linear baseline (docs/method.md §4.2). The paper takes TRPO from Schulman et al. (2015)
# and changes one thing: the policy reads the history, so every term below conditions on $h_t$.
#
# With advantages $A_t$ (reward-to-go minus a baseline; GAE with $\gamma=\lambda=1$, then
# standardised), the **surrogate** of a new policy $\pi_\theta$ against the data-collecting
# $\pi_{\text{old}}$ is
# $$L(\theta) = \frac{1}{|\mathcal V|}\sum_{(n,t)\in\mathcal V}
#   \frac{\pi_\theta(a_t\mid h_t)}{\pi_{\text{old}}(a_t\mid h_t)}\,A_t ,$$
# averaged over the valid steps $\mathcal V$ of the padded batch. At $\theta=\theta_{\text{old}}$,
# $g=\nabla_\theta L$ is the policy gradient $\mathbb E[\nabla_\theta\log\pi_\theta(a|h)\,A]$.
# The baseline is rllab's linear feature baseline on
# $\phi=[\mathrm{clip}(s,\pm10), \mathrm{clip}(s,\pm10)^2, t/100, (t/100)^2, (t/100)^3, 1]$.
#
# We use a small MLP (2x8) here so the Fisher matrix below can be written out in full.

# %%
torch.manual_seed(0)
small = GaussianMLPPolicy(4, 1, hidden=(8, 8))
demo_env = [inverted_pendulum() for _ in range(4)]
batch = collect(demo_env, small, horizon=50, min_steps=1000, exploration="policy", seed=0)
small, batch = small.double(), batch.to(torch.float64)  # float64: exact checks below
cfg = TRPOConfig()
adv, returns, values = advantages(batch, cfg)
with torch.no_grad():
    old = tuple(t.detach().clone() for t in small.distribution(batch.obs, batch.prev_actions))
old_logp = gaussian_log_prob(batch.actions, *old)
params = list(small.parameters())
L = surrogate(small.distribution(batch.obs, batch.prev_actions), batch, adv, old_logp)
g = flat_grad(L, params)
print(f"{batch.n_episodes} episodes, {batch.n_steps} real steps, {g.numel()} parameters; "
      f"L(θ_old) = {float(L.detach()):.2e} (= mean A = 0), |g| = {float(g.norm()):.3f}")
assert abs(float(L.detach())) < 1e-8, "at θ_old: ratio 1, standardised advantages average 0"

# %% [markdown]
# ## 2. Natural gradient and the Fisher matrix
# **Where in the paper:** the TRPO update of Algorithm 2, step 3, with its trust region
# δ = 0.01 (docs/method.md §4.2-§4.3). The claim (TRPO's, which the paper relies on): a step
# held inside a small KL ball around the data-collecting policy improves the surrogate without
# wrecking the policy.
#
# TRPO maximises $L$ subject to a trust region on the mean KL divergence,
# $$\overline{\mathrm{KL}}(\theta)=\frac1{|\mathcal V|}\sum_{(n,t)\in\mathcal V}
#   \mathrm{KL}\big(\pi_{\text{old}}(\cdot|h_t)\,\|\,\pi_\theta(\cdot|h_t)\big)\le\delta,
#   \qquad \delta=0.01 .$$
# To second order
# $\overline{\mathrm{KL}}(\theta_{\text{old}}+\Delta)\approx\frac12\Delta^\top F\Delta$,
# $F$ the Fisher matrix (the Hessian of $\overline{\mathrm{KL}}$ at $\theta_{\text{old}}$). For a
# Gaussian $\mathcal N(\mu_\theta(h),\mathrm{diag}\,\sigma^2)$ it is
# $$F=\frac1{|\mathcal V|}\sum_t J_t^\top\mathrm{diag}(\sigma^{-2})J_t\;+\;2\,I_{\log\sigma},
#   \qquad J_t=\partial\mu_\theta(h_t)/\partial\theta .$$
# The linearised problem is solved by the natural direction $s=F^{-1}g$ scaled to the boundary,
# $\Delta=\beta s$ with $\tfrac12\beta^2 s^\top F s=\delta$.
#
# TRPO never forms $F$ (thousands of parameters): it only needs products $Fv$, and gets them by
# differentiating twice, $Fv=\nabla_\theta\big(\nabla_\theta\overline{\mathrm{KL}}\cdot v\big)$.
# Below: the explicit $F$ from per-step Jacobians against `fisher_vector_product`.

# %%
valid_obs = batch.obs[batch.mask]
net_params = dict(small.mean_net.named_parameters())
jac = torch.func.jacrev(lambda p: torch.func.functional_call(small.mean_net, p, (valid_obs,)))(
    net_params)  # {name: [n, A, *shape]}
J = torch.cat([jac[name].flatten(2) for name, _ in small.mean_net.named_parameters()], -1).detach()
inv_var = torch.exp(-2 * old[1])
F_net = torch.einsum("nap,a,naq->pq", J, inv_var, J) / J.shape[0]
P = g.numel()
F = torch.zeros(P, P, dtype=torch.float64)
F[:1, :1] = 2.0  # log σ comes first in the parameter vector
F[1:, 1:] = F_net
fvp = fisher_vector_product(small, batch, old, cfg)  # includes the damping 1e-5·v
v = torch.randn(P, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
err = float((fvp(v) - cfg.damping * v - F @ v).norm() / (F @ v).norm())
print(f"relative error of the double-backprop Fv against the explicit Fisher: {err:.1e}")
assert err < 1e-8, f"Fisher-vector product differs from the explicit Fisher: {err:.1e}"

# %% [markdown]
# ## 3. Conjugate gradient
# **Where in the paper:** the appendix's "10 conjugate-gradient iterations, damping 1e-5"
# (docs/method.md §4.2): the paper never solves $Fs = g$ exactly, and claims it need not.
#
# CG solves $(F+\epsilon I)s=g$ ($\epsilon=10^{-5}$) with one $Fv$ per iteration; the paper uses
# 10 iterations. Against the direct solve, the error falls fast along the directions that carry
# most of the KL (the energy norm $\|s_k-s^*\|_F$), which is what the step needs.

# %%
A = F + cfg.damping * torch.eye(P, dtype=torch.float64)
s_star = torch.linalg.solve(A, g)
iters = list(range(1, 26))
energy = [float(((conjugate_gradient(fvp, g, k, 0.0) - s_star) @ A
                 @ (conjugate_gradient(fvp, g, k, 0.0) - s_star)) / (s_star @ A @ s_star))
          for k in iters]
step_dir = conjugate_gradient(fvp, g, cfg.cg_iters, cfg.cg_residual_tol)
cos = float(step_dir @ s_star / (step_dir.norm() * s_star.norm()))
cos_g = float(g @ s_star / g.norm() / s_star.norm())  # the plain vs the natural gradient
print(f"after {cfg.cg_iters} CG iterations: relative energy error {energy[cfg.cg_iters - 1]:.1e}, "
      f"cos(s_10, s*) = {cos:.3f}, cos(g, s*) = {cos_g:.3f}")
assert energy[cfg.cg_iters - 1] < 0.05, "10 CG iterations should capture >95 % of the F-energy"
assert abs(cos_g) < 0.3, "the reading below: the natural direction is far from the plain gradient"

# %% [markdown]
# ## 4. Maximal step and backtracking line search
# **Where in the paper:** the appendix's line search (ratio 0.8, at most 15 tries; docs/method.md
# §4.2). The claim: scaling the natural direction to the trust region's boundary by the quadratic
# model and then backtracking finds a step that both improves the surrogate and keeps the true
# mean KL within δ.
#
# $\beta=\sqrt{2\delta/(s^\top F s)}$, then fractions $1, 0.8, 0.8^2,\dots$ (15 tries) until the
# true surrogate improves and the true mean KL is $\le\delta$; otherwise $\theta_{\text{old}}$ is
# restored. The quadratic model of the KL holds for short steps only; further out the network's
# own curvature makes the true KL grow faster, which is why the search is needed.

# %%
shs = float(step_dir @ fvp(step_dir))
beta = math.sqrt(2 * cfg.max_kl / shs)
theta_old = flat_params(small)
# the 15 tries, then shorter steps (only to show where the quadratic model becomes exact)
fractions = [cfg.backtrack_ratio**k for k in range(3 * cfg.max_backtracks)]
gains, kls, kl_model = [], [], []
with torch.no_grad():
    for frac in fractions:
        set_flat_params(small, theta_old + frac * beta * step_dir)
        new = small.distribution(batch.obs, batch.prev_actions)
        gains.append(float(surrogate(new, batch, adv, old_logp) - L.detach()))
        kls.append(float(mean_kl(old, new, batch.mask)))
        kl_model.append(0.5 * (frac * beta) ** 2 * shs)
set_flat_params(small, theta_old)
first_ok = next(k for k, (gn, kl) in enumerate(zip(gains, kls, strict=True))
                if gn > 0 and kl <= cfg.max_kl)
ratio_small = kls[-1] / kl_model[-1]
print(f"true KL / quadratic model: {kls[0] / kl_model[0]:.1f} at the full step, "
      f"{ratio_small:.3f} at fraction {fractions[-1]:.1e}")
assert abs(ratio_small - 1) < 0.05, "for short steps the mean KL must be ½ΔᵀFΔ"
diag = update(small, batch, cfg)
print("update():", ", ".join(f"{k} {v:.5g}" if isinstance(v, float) else f"{k} {v}"
                            for k, v in diag.items()))
assert diag["accepted"] and diag["ls_tries"] == first_ok + 1, "update() follows the same search"
assert diag["mean_kl"] <= cfg.max_kl and diag["surr_gain"] > 0
assert kls[0] > 2 * kl_model[0], "at the full step the true KL should exceed the quadratic model's"


# %%
def pieces_reading() -> str:
    """The figure's numbers, as the sentence the reading below points to."""
    positive = all(gain > 0 for gain in gains[:cfg.max_backtracks])
    return (f"CG: after the paper's {cfg.cg_iters} iterations the F-energy error is "
            f"{energy[cfg.cg_iters - 1]:.1e}; the natural direction s* and the plain gradient g "
            f"have cos(g, s*) = {cos_g:.3f}.\nTrust region: at the full step β·s the true mean "
            f"KL is {kls[0]:.3f}, {kls[0] / kl_model[0]:.1f}x the quadratic model's "
            f"{kl_model[0]:.3f} (= δ); the search accepted try {first_ok + 1}, fraction "
            f"{fractions[first_ok]:.3f}, true KL {kls[first_ok]:.4f} <= δ, surrogate gain "
            f"{gains[first_ok]:.4f}.\nSurrogate gain over the 15 tries: "
            + ("positive at every try" if positive else "not positive at every try"))


# %%
fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
axes[0].semilogy(iters, energy, marker="o", ms=3)
axes[0].axvline(cfg.cg_iters, color="k", ls=":", label="paper: 10 iterations")
axes[0].set(xlabel="CG iteration", ylabel=r"$\|s_k-s^*\|_F^2/\|s^*\|_F^2$",
            title="conjugate gradient vs direct solve")
axes[0].legend()
tries = slice(0, cfg.max_backtracks)
axes[1].plot(fractions, kls, "-", color="C0", alpha=0.5)
axes[1].plot(fractions[tries], kls[tries], "o", color="C0", label="true mean KL (the 15 tries)")
axes[1].plot(fractions, kl_model, "--", color="C1",
             label=r"quadratic model $\frac{1}{2} \Delta^\top F \Delta$")
axes[1].axhline(cfg.max_kl, color="k", ls=":", label=r"$\delta = 0.01$")
axes[1].set(xlabel="step fraction", ylabel="KL(old || new)", title="trust region",
            xscale="log", yscale="log")
axes[1].legend(loc="lower right", fontsize=8)
axes[2].plot(fractions[tries], gains[tries], "o-")
axes[2].axhline(0, color="k", lw=0.5)
axes[2].axvline(fractions[first_ok], color="g", ls=":", label="accepted")
axes[2].set(xlabel="step fraction", ylabel=r"$L(\theta)-L(\theta_{old})$", title="surrogate gain")
axes[2].legend()
fig.suptitle(f"TRPO pieces on one InvertedPendulum-v5 batch ({batch.n_steps} steps, MLP 2x8)")
fig.tight_layout()
save_figure(fig, "03_trpo_pieces", out_dir)
plt.show()
say(pieces_reading())

# %% [markdown]
# **What to notice** (the numbers are the lines printed under the figure, from this run). *Left:*
# the CG error falls in uneven steps; at the paper's 10 iterations it is a few per cent of the
# F-energy, enough for a step direction. *Printed:* the natural direction is almost orthogonal to
# the plain gradient (their cosine is close to 0). $F$ re-weights every direction by how fast it
# changes the policy's distribution, so the steepest ascent per unit of KL points somewhere quite
# different from the steepest ascent per unit of parameter (checked: $|\cos| < 0.3$). *Middle:*
# for short steps the true mean KL lies on the quadratic model $\frac12\Delta^\top F\Delta$
# (checked: ratio within 5 % of 1 at the shortest fraction), but at the full step, which the model
# puts exactly on the boundary δ, the true KL is many times larger (the printed ratio; checked >
# 2). A step scaled by the quadratic model alone would leave the trust region by that factor:
# **this is why TRPO has a line search**. *Right:* where the surrogate gain is positive at every
# try (the printed line), the search stops at the first fraction inside the trust region (green):
# the KL constraint, not the surrogate, decides the step.
#
# For the paper this is the inner loop's brake: each TRPO update on the sampled models moves the
# policy by at most δ in mean KL, however attractive a model's error makes a long step look
# (notebook 02, section 5).

# %% [markdown]
# ## 5. TRPO on the real task, and with the velocities hidden
# **Where in the paper:** the history-based policy of the paper's method (docs/method.md §2.4,
# §4.1) and its recurrent TRPO (§4.3). The claim tested here in miniature: when the observation
# does not tell the policy all it needs (in the BAMDP: which world it is in), a recurrent policy
# can recover the missing part from the history and a memoryless one cannot. (In the paper the
# missing part is the dynamics model; here it is the velocities.)
#
# Each iteration collects at least `steps_per_iter` real steps of whole episodes by sampling the
# policy, takes **one** `trpo.update` and evaluates the mean action. The MLP is the paper's
# 2x32 tanh policy on $s_t$; the LSTM is its history-based policy (32 units on $[s_t,a_{t-1}]$,
# zero state at each episode start, full backpropagation through time). Runs are cached under
# `results_dir`: a re-run reads finished runs back.

# %%
TASKS = {"full": inverted_pendulum, "no_velocity": inverted_pendulum_no_velocity}
RUNS = [("full", "mlp"), ("no_velocity", "mlp"), ("no_velocity", "lstm")]


def run_dir(task: str, kind: str, seed: int) -> Path:
    return Path(results_dir) / f"03_recurrent_trpo-{profile}" / task / kind / f"seed{seed}"


# The committed quick runs were made with torch's policy initialisation and the baseline fitted
# on the batch it scores; quick keeps both, as the quick profile of every run does
# (rombrl_lite.config.BEFORE_ORIGINAL_RULES); smoke and paper use the original code's rules.
kept = BEFORE_ORIGINAL_RULES if profile == "quick" else {}
run_trpo = TRPOConfig(**{k: v for k, v in kept.items() if k == "baseline_fit"})
policy_init = kept.get("policy_init", "xavier")


def trained(task: str, kind: str, seed: int) -> list[dict]:
    """The metrics of one run, trained now or read back from its finished folder."""
    folder = run_dir(task, kind, seed)
    config = {"task": task, "policy": kind, "seed": seed, **budget, "policy_init": policy_init,
              "trpo": vars(run_trpo)}
    done = folder / "DONE"
    if done.exists():  # the same settings (its provenance aside: which code, CPU, libraries;
        # a TRPO setting added since the run, at the default it then had, is the same too)
        stored = json.loads((folder / "config.json").read_text())
        stored = {k: v for k, v in stored.items() if k != "provenance"}
        if not [d for d in diff_dicts(stored, config) if not added_since(*d[1:], d[0])]:
            return read_metrics(folder / "metrics.csv")
    folder.mkdir(parents=True, exist_ok=True)
    env_fn = TASKS[task]
    obs_dim = env_fn().observation_space.shape[0]
    torch.manual_seed(seed)
    policy = (GaussianMLPPolicy if kind == "mlp" else GaussianLSTMPolicy)(obs_dim, 1,
                                                                         init=policy_init)
    rows = train_trpo(env_fn, policy, cfg=run_trpo, seed=seed, progress=False, **budget)
    write_config(folder, config)  # with its provenance (and the diff of a dirty tree)
    write_csv(folder / "metrics.csv", rows)
    atomic_write_text(done, "")
    return rows


results = {}
for task, kind in RUNS:
    for seed in seeds:
        rows = trained(task, kind, seed)
        results[task, kind, seed] = rows
        print(f"{task:>12} {kind:>4} seed {seed}: final train return "
              f"{rows[-1]['train_return_mean']:6.1f}, eval {rows[-1]['eval_return_mean']:6.1f}, "
              f"{rows[-1]['real_steps']} real steps, {rows[-1]['wall_s']:.0f} s")


# %%
def curves(task: str, kind: str, key: str):
    runs = [results[task, kind, s] for s in seeds]
    x = np.mean([[r["real_steps"] for r in rows] for rows in runs], 0)
    return x, np.array([[r[key] for r in rows] for rows in runs])


def first_reach(task: str, kind: str, key: str, level: float) -> str:
    """Real steps at which the seed-mean curve first reaches ``level`` ("never" if not)."""
    x, y = curves(task, kind, key)
    hit = np.flatnonzero(y.mean(0) >= level)
    return f"{x[hit[0]]:,.0f} real steps" if len(hit) else "never"


def curves_reading() -> str:
    level = 0.9 * H
    last = {(t, k, key): float(curves(t, k, key)[1][:, -1].mean())
            for t, k in RUNS for key in ("train_return_mean", "eval_return_mean")}
    return (f"Seed means, first reaching {level:.0f} of {H}: full state, MLP mean action "
            f"{first_reach('full', 'mlp', 'eval_return_mean', level)}, sampled actions "
            f"{first_reach('full', 'mlp', 'train_return_mean', level)}; velocities hidden, LSTM "
            f"(sampled) {first_reach('no_velocity', 'lstm', 'train_return_mean', level)}, MLP "
            f"(sampled) {first_reach('no_velocity', 'mlp', 'train_return_mean', level)}.\n"
            f"Last iteration, sampled actions: velocities hidden, MLP "
            f"{last['no_velocity', 'mlp', 'train_return_mean']:.1f} vs LSTM "
            f"{last['no_velocity', 'lstm', 'train_return_mean']:.1f}; full state, MLP "
            f"{last['full', 'mlp', 'train_return_mean']:.1f}.")


# %%
H = budget["horizon"]
fig, axes = plt.subplots(1, 2, figsize=(12, 4), sharey=True)
x, y = curves("full", "mlp", "train_return_mean")
mean_std_curve(axes[0], x, y, "MLP, sampled actions")
x, y = curves("full", "mlp", "eval_return_mean")
mean_std_curve(axes[0], x, y, "MLP, mean action")
axes[0].set(title=r"InvertedPendulum-v5, full state $(x,\vartheta,\dot x,\dot\vartheta)$",
            xlabel="real steps", ylabel=f"return (T = {H}, max {H})")
for kind, color in (("mlp", "C3"), ("lstm", "C2")):
    x, y = curves("no_velocity", kind, "train_return_mean")
    label = "MLP π(a|s)" if kind == "mlp" else "LSTM π(a|h, s)"
    mean_std_curve(axes[1], x, y, label, color=color)
axes[1].set(title=r"velocities hidden: observation $(x,\vartheta)$ only", xlabel="real steps")
axes[0].legend(loc="lower right")  # the upper left is where the mean-action curve rises
axes[1].legend(loc="upper left")
for ax in axes:
    ax.grid(alpha=0.3)
fig.suptitle(f"TRPO (δ = 0.01, CG 10, linear baseline), mean ± std over seeds {seeds}, "
             f"profile {profile}; gymnasium 1.4 / MuJoCo {__import__('mujoco').__version__}")
fig.tight_layout()
save_figure(fig, "03_mlp_vs_lstm", out_dir)
plt.show()
say(curves_reading())

# %% [markdown]
# **What to notice** (numbers printed under the figure). *Left:* with the full state, TRPO
# learns to balance the pole: the mean action (orange) gets there long before the sampled
# actions (blue), whose exploration noise keeps knocking the pole over until TRPO has shrunk
# the policy's std. *Right:* hide the velocities and the same MLP, the paper's memoryless
# policy, stays near the bottom: from $(x, \vartheta)$ alone it cannot tell a pole that is
# falling from one that is recovering. The LSTM, fed $[s_t, a_{t-1}]$, recovers the velocities
# from the history and climbs to the horizon too, somewhat later than the full-state MLP (the
# printed first-reach steps): it has to learn what to remember as well as how to act (checked
# below: it beats the MLP by at least 25 % of the horizon, at the quick and paper budgets).
#
# For the paper: this is the argument for RoMBRL's history-based policy in its smallest form.
# In the BAMDP what the state does not show is the world $\theta$; notebook 02 (section 3)
# shows that a simulated history identifies it. Whether the LSTM's advantage carries over to
# the MuJoCo tasks, where the state is complete and only $\theta$ is hidden, is notebook 04's
# question.

# %% [markdown]
# ## Checks
# * every update kept the mean KL within δ;
# * (quick/paper) TRPO learns the full-state task: the mean-action policy balances the pole for
#   at least 90 % of the horizon by the end;
# * (quick/paper) with the velocities hidden, the LSTM beats the MLP by at least 25 % of the
#   horizon in the sampled-action return, averaged over the last 5 iterations and the seeds.

# %%
all_rows = [r for rows in results.values() for r in rows]
assert all(r["mean_kl"] <= TRPOConfig().max_kl + 1e-9 for r in all_rows), "KL above δ"
assert all(np.isfinite(r["train_return_mean"]) for r in all_rows)


def final(task: str, kind: str, key: str = "train_return_mean") -> float:
    return float(curves(task, kind, key)[1][:, -5:].mean())


summary = {f"{t}/{k}": round(final(t, k), 1) for t, k in RUNS}
summary["full/mlp (mean action)"] = round(final("full", "mlp", "eval_return_mean"), 1)
print(f"final returns (last 5 iterations, mean over seeds {seeds}, horizon {H}):")
for name, value in summary.items():
    print(f"  {name:<24s} {value:6.1f}")
if profile != "smoke":
    assert final("full", "mlp", "eval_return_mean") >= 0.9 * H, \
        f"TRPO should balance the full-state pendulum (>= {0.9 * H}): {summary}"
    margin = final("no_velocity", "lstm") - final("no_velocity", "mlp")
    assert margin >= 0.25 * H, \
        f"LSTM should beat MLP by >= {0.25 * H} without velocities, got {margin:.1f}: {summary}"

# %% [markdown]
# ## Exercises
# Each is a new cell at the end of the notebook; the first two take seconds, the third minutes.
#
# **Exercise 1.** Fewer CG iterations. Run `set_flat_params(small, theta_old)` (back to
# $\theta_{\text{old}}$ of section 4), then `update(small, batch, TRPOConfig(cg_iters=3))`.
# *Expect:* with 3 iterations the direction is still close to the plain gradient, along which
# the quadratic KL model is nearly exact, so the full step is accepted on the first try
# (`ls_tries` 1, `step_fraction` 1.0, against the several tries printed in section 4). A
# less "natural" step is not a worse one on this batch: the line search is what the exact
# natural direction needs.
#
# **Exercise 2.** A wider trust region. Again from $\theta_{\text{old}}$, run
# `update(small, batch, TRPOConfig(max_kl=0.05))`. *Expect:* the accepted mean KL close to (and
# below) the new δ, a surrogate gain about twice section 4's, and a smaller accepted fraction
# (the true KL outgrows the quadratic model faster on the longer step).
#
# **Exercise 3.** Does the history hurt when it is not needed? Train the LSTM on the full state:
# `torch.manual_seed(0)`, then
# `rows = train_trpo(inverted_pendulum, GaussianLSTMPolicy(4, 1), seed=0, progress=False, **budget)`
# (one to three minutes at quick), and plot `[r["train_return_mean"] for r in rows]` against
# `[r["real_steps"] for r in rows]` beside the full-state MLP. *Expect:* the LSTM learns the
# full-state task too, at about the MLP's pace in real steps, and ends near the horizon: a
# history-based policy can represent a memoryless one, so on a fully observed task it costs
# compute per iteration (several times the MLP's wall time), not the result.

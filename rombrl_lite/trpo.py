"""TRPO and recurrent TRPO from first principles (docs/method.md §4; Schulman et al., 2015).

One :func:`update` serves flat (MLP) batches and padded sequence (LSTM) batches alike: every
average runs over the valid steps of :class:`~rombrl_lite.trajectories.Trajectories`, and the LSTM
is unrolled over whole sequences from a zero state (full BPTT). Reading order, as in the paper:

1. advantages: reward-to-go, the linear feature baseline, GAE(γ, λ), standardisation;
2. the surrogate L(θ) = mean_t [π_θ(a_t|h_t) / π_old(a_t|h_t) · A_t] and its gradient g;
3. the natural direction s ≈ F⁻¹ g by conjugate gradient, F the Fisher matrix, seen only through
   Fisher-vector products F v = ∇_θ (∇_θ KL̄ · v) (the Hessian of the mean KL at θ_old);
4. the largest step β s with ½ β² sᵀF s = δ, then a backtracking line search that accepts only
   if L improves and the mean KL(old || new) ≤ δ, else restores θ_old.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor

from .checks import check_choice
from .policies import Policy, gaussian_log_prob, masked_mean, mean_entropy, mean_kl
from .trajectories import Trajectories

FVP_MODES = ("exact", "finite_difference")
BASELINE_FITS = ("this_batch", "previous_batch")


@dataclass(frozen=True)
class TRPOConfig:
    """TRPO hyper-parameters; defaults are the paper's (docs/method.md §4)."""

    max_kl: float = 0.01
    """δ, the trust region: mean KL(old || new) over valid steps may not exceed it. Paper 0.01."""
    cg_iters: int = 10
    """Conjugate-gradient iterations for s ≈ F⁻¹ g. Paper 10."""
    cg_residual_tol: float = 1e-10
    """CG stops early once the squared residual rᵀr is below this (rllab's value)."""
    damping: float = 1e-5
    """Tikhonov damping: CG solves (F + damping·I) s = g. Paper 1e-5 (rllab reg_coeff)."""
    backtrack_ratio: float = 0.8
    """Line search tries step fractions 1, r, r², ... of the maximal step. Paper 0.8."""
    max_backtracks: int = 15
    """Line-search tries before giving up and restoring θ_old. Paper 15."""
    gamma: float = 1.0
    """Discount γ of the returns and of GAE. Paper 1 (finite horizon T)."""
    gae_lambda: float = 1.0
    """GAE λ; with γ = λ = 1 the advantage is reward-to-go minus baseline. Paper 1."""
    standardize_advantages: bool = True
    """Shift and scale the advantages to mean 0, std 1 over valid steps. Paper: yes."""
    baseline_ridge: float = 1e-5
    """Ridge coefficient of the linear feature baseline's least squares. Paper 1e-5."""
    baseline_fit: str = "previous_batch"
    """Which fit of the linear baseline V scores a batch: "previous_batch" (the original code's
    rllab order: one baseline for the whole run, predicting with the fit of the previous batch,
    V = 0 before the first, then refitted on this batch) or "this_batch" (fitted on the batch it
    scores: this package before 2026-12-21, which the quick profile keeps for now)."""
    fvp: str = "exact"
    """Fisher-vector product: "exact" (double backprop of the mean KL) or "finite_difference"
    (gradient differences, rllab's FiniteDifferenceHvp, which the original code used for the
    LSTM). Default "exact": same quantity without the truncation error."""
    fd_step: float = 1e-3
    """Finite-difference step: θ ± h·v/‖v‖ with h = fd_step·(1 + ‖θ‖). rllab instead steps
    ε·v with ε = 1e-5/‖θ‖ on the unnormalised v, which in float32 is below the resolution of the
    weights (measured ~100 % error on a 15k-step batch; h here gives ~1e-4)."""

    def __post_init__(self) -> None:
        checks = {
            "max_kl": self.max_kl > 0, "cg_iters": self.cg_iters >= 1,
            "cg_residual_tol": self.cg_residual_tol >= 0, "damping": self.damping >= 0,
            "backtrack_ratio": 0 < self.backtrack_ratio < 1,
            "max_backtracks": self.max_backtracks >= 1,
            "gamma": 0 < self.gamma <= 1, "gae_lambda": 0 <= self.gae_lambda <= 1,
            "baseline_ridge": self.baseline_ridge > 0, "fd_step": self.fd_step > 0,
        }
        for name, ok in checks.items():
            if not ok:
                raise ValueError(f"TRPOConfig: bad {name}={getattr(self, name)!r}")
        check_choice("fvp", self.fvp, FVP_MODES, where="TRPOConfig: ")
        check_choice("baseline_fit", self.baseline_fit, BASELINE_FITS, where="TRPOConfig: ")


# ----------------------------------------------------------------------------- advantages
def reward_to_go(rewards: Tensor, mask: Tensor, gamma: float) -> Tensor:
    """R_t = Σ_{l≥0} γ^l r_{t+l} over the valid steps of each episode; 0 on padding."""
    r = rewards * mask
    out = torch.zeros_like(r)
    running = torch.zeros_like(r[:, 0])
    for t in range(r.shape[1] - 1, -1, -1):
        running = r[:, t] + gamma * running
        out[:, t] = running
    return out * mask


def gae(rewards: Tensor, values: Tensor, mask: Tensor, gamma: float, lam: float) -> Tensor:
    """Generalised advantage estimation over padded sequences (Schulman et al., 2016):

    δ_t = r_t + γ V(s_{t+1}) − V(s_t),  A_t = Σ_l (γλ)^l δ_{t+l},
    with V = 0 after an episode's last valid step (rllab: no bootstrap at the horizon).
    """
    m = mask.to(rewards.dtype)
    v = values * m
    v_next = torch.cat([v[:, 1:], torch.zeros_like(v[:, :1])], 1)
    delta = (rewards + gamma * v_next - v) * m
    adv = torch.zeros_like(delta)
    running = torch.zeros_like(delta[:, 0])
    for t in range(delta.shape[1] - 1, -1, -1):
        running = delta[:, t] + gamma * lam * running
        adv[:, t] = running
    return adv * m


class LinearFeatureBaseline:
    """rllab's LinearFeatureBaseline: V(s_t) = wᵀ φ(s_t, t), fitted by ridge least squares to
    the reward-to-go over valid steps, φ = [clip(s, ±10), clip(s, ±10)², t/100, (t/100)²,
    (t/100)³, 1] (docs/method.md §4)."""

    def __init__(self, ridge: float = 1e-5) -> None:
        if not ridge > 0:
            raise ValueError(f"LinearFeatureBaseline: ridge must be > 0, got {ridge!r}")
        self.ridge = ridge
        self.coeffs: Tensor | None = None

    @staticmethod
    def features(obs: Tensor) -> Tensor:
        """φ for every step of ``obs [N, T, d]``: ``[N, T, 2d + 4]``."""
        o = obs.clamp(-10, 10)
        t = (torch.arange(obs.shape[1], dtype=obs.dtype) / 100.0).expand(obs.shape[0], -1)
        t = t.unsqueeze(-1)
        return torch.cat([o, o**2, t, t**2, t**3, torch.ones_like(t)], -1)

    def fit(self, obs: Tensor, returns: Tensor, mask: Tensor) -> None:
        """Ridge regression (XᵀX + ridge·I) w = Xᵀy over valid steps, in float64; as in rllab the
        ridge grows tenfold (up to 5 tries) if the system is singular or the solve not finite."""
        X = self.features(obs)[mask].double()
        y = returns[mask].double()
        ridge = self.ridge
        for _ in range(5):
            A = X.T @ X + ridge * torch.eye(X.shape[1], dtype=X.dtype)
            try:
                w = torch.linalg.solve(A, X.T @ y)
            except torch.linalg.LinAlgError:
                w = torch.full((X.shape[1],), float("nan"), dtype=X.dtype)
            if bool(torch.isfinite(w).all()):
                break
            ridge *= 10
        self.coeffs = torch.nan_to_num(w, nan=0.0).to(obs.dtype)

    @classmethod
    def for_run(cls, cfg: TRPOConfig) -> LinearFeatureBaseline | None:
        """The run's one baseline when ``cfg.baseline_fit`` is "previous_batch", else None (a
        fresh one per batch, :func:`advantages`)."""
        return cls(cfg.baseline_ridge) if cfg.baseline_fit == "previous_batch" else None

    def state_dict(self) -> dict:
        return {"coeffs": None if self.coeffs is None else self.coeffs.clone()}

    def load_state_dict(self, state: dict) -> None:
        self.coeffs = None if state["coeffs"] is None else state["coeffs"].clone()

    def predict(self, obs: Tensor, mask: Tensor) -> Tensor:
        """V(s_t) on valid steps (0 on padding; 0 everywhere before the first fit)."""
        if self.coeffs is None:
            return torch.zeros(mask.shape, dtype=obs.dtype)
        return (self.features(obs) @ self.coeffs) * mask


def standardize(x: Tensor, mask: Tensor, eps: float = 1e-8) -> Tensor:
    """(x − mean) / (std + eps) over valid steps; 0 on padding."""
    mu = masked_mean(x, mask)
    var = masked_mean((x - mu) ** 2, mask)
    return (x - mu) / (var.sqrt() + eps) * mask


def advantages(batch: Trajectories, cfg: TRPOConfig,
               baseline: LinearFeatureBaseline | None = None) -> tuple[Tensor, Tensor, Tensor]:
    """Advantages A_t (standardised if ``cfg`` says so), returns R_t and baseline values V_t.

    ``baseline=None`` (default) fits a fresh baseline to this batch and uses it. Passing a
    persistent :class:`LinearFeatureBaseline` reproduces rllab's order instead: predict with the
    previous batch's fit, then refit on this batch.
    """
    returns = reward_to_go(batch.rewards, batch.mask, cfg.gamma)
    if baseline is None:
        baseline = LinearFeatureBaseline(cfg.baseline_ridge)
        baseline.fit(batch.obs, returns, batch.mask)
        values = baseline.predict(batch.obs, batch.mask)
    else:
        values = baseline.predict(batch.obs, batch.mask)
        baseline.fit(batch.obs, returns, batch.mask)
    adv = gae(batch.rewards, values, batch.mask, cfg.gamma, cfg.gae_lambda)
    if cfg.standardize_advantages:
        adv = standardize(adv, batch.mask)
    return adv, returns, values


# ----------------------------------------------------------------------------- linear algebra
def conjugate_gradient(Avp: Callable[[Tensor], Tensor], b: Tensor, iters: int = 10,
                       residual_tol: float = 1e-10) -> Tensor:
    """Solve A x = b for symmetric positive-definite A seen only through x -> A x (rllab's cg)."""
    if iters < 1:
        raise ValueError(f"conjugate_gradient: iters must be >= 1, got {iters}")
    x = torch.zeros_like(b)
    r, p = b.clone(), b.clone()
    rdotr = r @ r
    for _ in range(iters):
        if rdotr < residual_tol:
            break
        z = Avp(p)
        alpha = rdotr / (p @ z)
        x += alpha * p
        r -= alpha * z
        new_rdotr = r @ r
        p = r + (new_rdotr / rdotr) * p
        rdotr = new_rdotr
    return x


def _params(policy: Policy) -> list[torch.nn.Parameter]:
    return [p for p in policy.parameters() if p.requires_grad]


def flat_params(policy: Policy) -> Tensor:
    return torch.cat([p.detach().reshape(-1) for p in _params(policy)])


def set_flat_params(policy: Policy, flat: Tensor) -> None:
    with torch.no_grad():
        i = 0
        for p in _params(policy):
            p.copy_(flat[i : i + p.numel()].view_as(p))
            i += p.numel()


def flat_grad(y: Tensor, params: list[torch.nn.Parameter], **kwargs) -> Tensor:
    grads = torch.autograd.grad(y, params, allow_unused=True, **kwargs)
    return torch.cat([(torch.zeros_like(p) if g is None else g).reshape(-1)
                      for g, p in zip(grads, params, strict=True)])


def fisher_vector_product(policy: Policy, batch: Trajectories, old: tuple[Tensor, Tensor],
                          cfg: TRPOConfig,
                          new: tuple[Tensor, Tensor] | None = None) -> Callable[[Tensor], Tensor]:
    """v -> (F + damping·I) v, F the Hessian of the mean KL(old || π_θ) at θ = θ_old.

    "exact": F v = ∇_θ (∇_θ KL̄ · v), one backward through the kept graph of ∇_θ KL̄ per call.
    "finite_difference": F v ≈ ‖v‖ (∇KL̄(θ + h v̂) − ∇KL̄(θ − h v̂)) / 2h, v̂ = v/‖v‖ (central
    differences of the KL gradient, as rllab's FiniteDifferenceHvp; two forward-backward passes,
    no double backprop). ``new`` may pass π_θ's (mean, log_std) already computed with a graph at
    θ_old, to save one forward pass.
    """
    params = _params(policy)

    def kl(dist: tuple[Tensor, Tensor] | None = None) -> Tensor:
        dist = policy.distribution(batch.obs, batch.prev_actions) if dist is None else dist
        return mean_kl(old, dist, batch.mask)

    if cfg.fvp == "exact":
        grad_kl = flat_grad(kl(new), params, create_graph=True)

        def fvp(v: Tensor) -> Tensor:
            return flat_grad(grad_kl @ v, params, retain_graph=True) + cfg.damping * v

        return fvp

    theta = flat_params(policy)
    h = cfg.fd_step * (1.0 + float(theta.norm()))

    def fvp_fd(v: Tensor) -> Tensor:
        norm = float(v.norm())
        if norm == 0.0:
            return torch.zeros_like(v)
        set_flat_params(policy, theta + (h / norm) * v)
        plus = flat_grad(kl(), params)
        set_flat_params(policy, theta - (h / norm) * v)
        minus = flat_grad(kl(), params)
        set_flat_params(policy, theta)
        return (plus - minus) * (norm / (2 * h)) + cfg.damping * v

    return fvp_fd


# ----------------------------------------------------------------------------- the update
def _check(policy: Policy, batch: Trajectories, cfg: TRPOConfig) -> None:
    if not isinstance(batch, Trajectories):
        raise TypeError(f"update: batch must be a Trajectories, got {type(batch).__name__}")
    if not isinstance(cfg, TRPOConfig):
        raise TypeError(f"update: cfg must be a TRPOConfig, got {type(cfg).__name__}")
    dims = (batch.obs.shape[-1], batch.actions.shape[-1])
    if dims != (policy.obs_dim, policy.act_dim):
        raise ValueError(f"update: batch (obs_dim, act_dim) = {dims} but the policy has "
                         f"{(policy.obs_dim, policy.act_dim)}")


def surrogate(dist: tuple[Tensor, Tensor], batch: Trajectories, adv: Tensor,
              old_logp: Tensor) -> Tensor:
    """L(θ) = mean over valid steps of exp(log π_θ(a_t|h_t) − log π_old(a_t|h_t)) · A_t, with
    ``dist`` = π_θ's (mean, log_std) over the batch and ``old_logp`` = log π_old(a_t|h_t)."""
    ratio = torch.exp(gaussian_log_prob(batch.actions, *dist) - old_logp)
    return masked_mean(ratio * adv, batch.mask)


def update(policy: Policy, batch: Trajectories, cfg: TRPOConfig | None = None,
           baseline: LinearFeatureBaseline | None = None) -> dict[str, float]:
    """One TRPO step on ``batch`` (flat or padded sequences); returns diagnostics.

    Keys: ``mean_kl`` (of the accepted step, 0 if rejected), ``surr_before``, ``surr_after``,
    ``surr_gain``, ``accepted``, ``step_fraction`` (accepted fraction of the maximal step, 0 if
    rejected), ``ls_tries``, ``entropy``, ``explained_variance`` (of the baseline), ``n_steps``.
    """
    cfg = TRPOConfig() if cfg is None else cfg
    _check(policy, batch, cfg)
    mask = batch.mask
    adv, returns, values = advantages(batch, cfg, baseline)
    params = _params(policy)

    with torch.no_grad():
        old = policy.distribution(batch.obs, batch.prev_actions)
        old = (old[0].detach(), old[1].detach().clone())
        old_logp = gaussian_log_prob(batch.actions, *old)

    dist = policy.distribution(batch.obs, batch.prev_actions)
    surr_before = surrogate(dist, batch, adv, old_logp)
    g = flat_grad(surr_before, params, retain_graph=cfg.fvp == "exact")  # exact FVP reuses it
    fvp = fisher_vector_product(policy, batch, old, cfg, new=dist)
    step_dir = conjugate_gradient(fvp, g, cfg.cg_iters, cfg.cg_residual_tol)  # s ≈ F⁻¹ g
    shs = float(step_dir @ fvp(step_dir))
    del fvp, dist  # free the double-backprop graph before the line search
    # ½ β² sᵀFs = δ. A non-positive sᵀFs (finite-difference noise when the Fisher is ~0 along s)
    # gives no trust-region step: the line search is skipped and θ_old kept.
    beta = math.sqrt(2 * cfg.max_kl / (shs + 1e-8)) if math.isfinite(shs) and shs > 0 else 0.0

    theta_old = flat_params(policy)
    surr_before = float(surr_before.detach())
    accepted, tries, frac, surr_after, kl_after = False, 0, 0.0, surr_before, 0.0
    with torch.no_grad():
        for k in range(cfg.max_backtracks if beta > 0 else 0):
            tries = k + 1
            frac = cfg.backtrack_ratio**k
            set_flat_params(policy, theta_old + frac * beta * step_dir)
            new = policy.distribution(batch.obs, batch.prev_actions)
            surr = float(surrogate(new, batch, adv, old_logp))
            kl = float(mean_kl(old, new, mask))
            if math.isfinite(surr) and surr > surr_before and kl <= cfg.max_kl:
                accepted, surr_after, kl_after = True, surr, kl
                break
        if not accepted:
            set_flat_params(policy, theta_old)
            frac = 0.0
        entropy = float(mean_entropy(policy.log_std, mask))

    ret = returns[mask]
    ret_var = float(ret.var()) if ret.numel() > 1 else 0.0
    ev = 1.0 - float((ret - values[mask]).var()) / ret_var if ret_var > 0 else float("nan")
    return {
        "mean_kl": kl_after, "surr_before": surr_before, "surr_after": surr_after,
        "surr_gain": surr_after - surr_before, "accepted": accepted, "step_fraction": frac,
        "ls_tries": tries, "entropy": entropy, "explained_variance": ev,
        "n_steps": batch.n_steps,
    }

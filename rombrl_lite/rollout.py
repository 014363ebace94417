"""Rollouts that fill a :class:`~rombrl_lite.trajectories.Trajectories` batch: real ones on
gymnasium environments (``collect``, ``evaluate``) and simulated, root-sampled ones on learned
models (``simulate``, ``simulate_steps``, ``model_returns``). Both halves return the same
container, so TRPO never knows where its data came from.

Real collection
---------------
Real collection runs episodes in lockstep waves, one episode per environment: the policy is
called once per time step for the whole wave (batched), each environment is reset at the start of
its episode and the LSTM state starts from zero there (docs/method.md §4). An episode ends when
the environment says terminated or truncated, or at the horizon T.

Exploration modes:

* ``"policy"``: sample the policy's Gaussian (on-policy TRPO). The stored action is the raw
  sample, since TRPO's likelihood ratio needs it; the environment receives it clipped to bounds.
* ``"random_std"``: a = clip(μ(h, s) + σ·ε, low, high), ε ~ N(0, I), σ = noise_scale·U(0, 1)
  redrawn every step and environment (noise_scale = 3 in the original code, :data:`NOISE_SCALE`;
  docs/method.md §4). This is
  how the model-based loop gathers real data; the stored action is the clipped one.
* ``"deterministic"``: the mean μ(h, s), clipped (evaluation).

SIMULATE: fictitious rollouts on sampled dynamics models (docs/method.md §2)
-----------------------------------------------------------------------------
The paper's Algorithm 2 improves the policy on *simulated* histories: each fictitious trajectory
starts from a real initial state, draws a dynamics model θ_i from the posterior samples at its
root and keeps it for the whole trajectory ("root sampling"). n trajectories over k models are
simulated in ONE batched loop over time; each step

1. asks the policy for a_t (its raw Gaussian sample is stored: TRPO's likelihood ratio needs it);
2. builds x = [s_t, clip(a_t, −1, 1)] for all n rows and calls ``models.predict(x, index_t)``
   once (no Python loop over models): s_{t+1} = s_t + Δ_{index_t}(x) (docs/method.md §3);
3. scores r_t = reward_fn(s_t, clip(a_t), s_{t+1}) with the task's own batched function, adds
   ``terminal_fn(s_{t+1})`` at the last step when the task has one, and ends a trajectory after
   the step where ``done_fn(s_{t+1})`` is true (its later steps are masked out).

A trajectory whose predicted state stops being finite (a diverging model far from its data) ends
*before* that step, so every valid step of the returned batch is finite.

Root-sampling modes (``root_sampling``):

* ``"per_trajectory"`` (default, the paper's Algorithm 2): one model per trajectory, kept for all
  its steps. The draw is *balanced*: the n trajectories are dealt out over the k models in a
  random order (each model gets ⌊n/k⌋ or ⌈n/k⌉ trajectories; each trajectory's model is still
  uniform over the k), the paper's "for each sampled model simulate trajectories". It also keeps
  the batched forward dense: ``models.predict`` pads every model's rows to the largest group.
  ``balanced=False`` draws each trajectory's model i.i.d. uniformly instead.
* ``"per_batch"`` (the original code): one model for the whole batch.
* ``"per_step"``: a fresh model at every step of every trajectory (balanced per step unless
  ``balanced=False``): no longer a belief over one fixed MDP, shown in notebook 02 as the contrast.

A TRPO batch (:func:`simulate_steps`) holds at least Samples valid steps, as the original code's
sampler does: trajectories that end early (Ant's done rule, a diverging model) are made up by
more trajectories from fresh start states, each with its own root-sampled model (``refill``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import gymnasium as gym
import numpy as np
import torch
from tqdm.auto import tqdm

from .checks import check_choice, check_int
from .envs import TaskSpec
from .envs.tasks import never_done
from .models import SampledModels
from .policies import Policy
from .trajectories import Trajectories, concat

# ---- real collection ----------------------------------------------------------------------------
EXPLORATION = ("policy", "random_std", "deterministic")
#: σ's scale of the "random_std" exploration: the original code's 3 (the model-based loop's
#: ``noise_scale`` setting defaults to it).
NOISE_SCALE = 3.0


def _check_real(envs: Sequence[gym.Env], policy: Policy, horizon: int, n_episodes: int | None,
           min_steps: int | None, exploration: str, noise_scale: float) -> None:
    if len(envs) == 0:
        raise ValueError("collect: envs is empty")
    check_choice("exploration", exploration, EXPLORATION, where="collect: ")
    check_int("horizon", horizon, where="collect: ")
    if (n_episodes is None) == (min_steps is None):
        raise ValueError("collect: give exactly one of n_episodes and min_steps")
    for name, value in (("n_episodes", n_episodes), ("min_steps", min_steps)):
        if value is not None:
            check_int(name, value, where="collect: ")
    if not noise_scale >= 0:
        raise ValueError(f"collect: noise_scale must be >= 0, got {noise_scale!r}")
    for env in envs:
        space, obs_space = env.action_space, env.observation_space
        if not isinstance(space, gym.spaces.Box) or space.shape != (policy.act_dim,):
            raise ValueError(f"collect: env action space {space} does not match the policy's "
                             f"act_dim={policy.act_dim}")
        if obs_space.shape != (policy.obs_dim,):
            raise ValueError(f"collect: env observation shape {obs_space.shape} does not match "
                             f"the policy's obs_dim={policy.obs_dim}")


def _wave(envs: Sequence[gym.Env], policy: Policy, horizon: int, exploration: str,
          noise_scale: float, reset_seeds: Sequence[int],
          gen: torch.Generator) -> list[dict[str, torch.Tensor]]:
    """One episode on each of ``envs[:len(reset_seeds)]``, in lockstep."""
    B = len(reset_seeds)
    envs = envs[:B]
    low = torch.as_tensor(envs[0].action_space.low, dtype=torch.float32)
    high = torch.as_tensor(envs[0].action_space.high, dtype=torch.float32)
    obs = torch.as_tensor(np.stack([env.reset(seed=int(s))[0] for env, s in
                                    zip(envs, reset_seeds, strict=True)]), dtype=torch.float32)
    prev = torch.zeros(B, policy.act_dim)
    state = policy.initial_state(B)
    alive = torch.ones(B, dtype=torch.bool)
    keys = ("obs", "actions", "rewards", "next_obs")
    steps: dict[str, list[torch.Tensor]] = {k: [] for k in keys}
    alive_at: list[torch.Tensor] = []
    for _ in range(horizon):
        if exploration == "policy":
            action, state = policy.act(obs, prev, state, generator=gen)
            executed = torch.clamp(action, low, high)
        else:
            mean, state = policy.act(obs, prev, state, deterministic=True)
            if exploration == "random_std":
                sigma = noise_scale * torch.rand(B, 1, generator=gen)
                mean = mean + sigma * torch.randn(mean.shape, generator=gen)
            action = executed = torch.clamp(mean, low, high)
        next_obs, rewards = obs.clone(), torch.zeros(B)
        for i in torch.nonzero(alive).flatten().tolist():
            o, r, terminated, truncated, _ = envs[i].step(executed[i].numpy())
            next_obs[i] = torch.as_tensor(o, dtype=torch.float32)
            rewards[i] = float(r)
            if terminated or truncated:
                alive[i] = False  # this step is still valid; the episode ends after it
        for k, v in zip(keys, (obs, action, rewards, next_obs), strict=True):
            steps[k].append(v)
        alive_at.append(alive.clone())
        if not alive.any():
            break
        obs, prev = next_obs, action
    # step t is valid if the episode was alive before it: alive after step t-1 (all alive at t=0)
    valid = torch.stack([torch.ones(B, dtype=torch.bool)] + alive_at[:-1], 1)
    stacked = {k: torch.stack(v, 1) for k, v in steps.items()}
    return [{k: v[i, : int(valid[i].sum())] for k, v in stacked.items()} for i in range(B)]


def collect(envs: gym.Env | Sequence[gym.Env], policy: Policy, horizon: int,
            n_episodes: int | None = None, min_steps: int | None = None,
            exploration: str = "policy", seed: int = 0, noise_scale: float = NOISE_SCALE,
            progress: bool = False) -> Trajectories:
    """Collect whole episodes of at most ``horizon`` steps on real environments.

    Give ``n_episodes`` (exactly that many) or ``min_steps`` (waves of ``len(envs)`` episodes
    until at least that many valid steps). Same ``seed``, same data: episode resets and all
    exploration noise come from generators seeded by it. The number of real steps used is
    ``batch.n_steps``.
    """
    envs = [envs] if isinstance(envs, gym.Env) else list(envs)
    _check_real(envs, policy, horizon, n_episodes, min_steps, exploration, noise_scale)
    rng = np.random.default_rng(seed)
    gen = torch.Generator().manual_seed(seed)
    episodes: list[dict[str, torch.Tensor]] = []
    total = n_episodes if n_episodes is not None else min_steps
    bar = tqdm(total=total, disable=not progress, desc=f"collect ({exploration})", leave=False)
    n_steps = 0
    while (len(episodes) < n_episodes) if n_episodes is not None else (n_steps < min_steps):
        B = len(envs) if n_episodes is None else min(len(envs), n_episodes - len(episodes))
        wave = _wave(envs, policy, horizon, exploration, noise_scale,
                     rng.integers(0, 2**31 - 1, size=B).tolist(), gen)
        episodes += wave
        new_steps = sum(int(ep["rewards"].shape[0]) for ep in wave)
        n_steps += new_steps
        bar.update(B if n_episodes is not None else new_steps)
    bar.close()
    return Trajectories.from_episodes(episodes)  # padded to the longest episode


def evaluate(envs: gym.Env | Sequence[gym.Env], policy: Policy, horizon: int, n_episodes: int,
             seed: int = 0) -> dict[str, float]:
    """The deterministic policy (its mean action, clipped) on ``n_episodes`` real episodes from
    the start states ``seed`` gives: the returns' mean and (population) std, the mean episode
    length, the fraction of episodes the env's termination ended before T (of these tasks only
    Ant's and Backward Ant's torso height does), and the real ``steps`` they took."""
    batch = collect(envs, policy, horizon, n_episodes=n_episodes, exploration="deterministic",
                    seed=seed)
    returns, lengths = batch.episode_returns(), batch.mask.sum(1)
    return {"eval_return_mean": float(returns.mean()),
            "eval_return_std": float(returns.std(unbiased=False)),
            "eval_len_mean": float(lengths.float().mean()),
            "eval_done_frac": float((lengths < horizon).float().mean()),
            "steps": batch.n_steps}


# ---- SIMULATE: root-sampled rollouts on the sampled models --------------------------------------
ROOT_SAMPLING = ("per_trajectory", "per_batch", "per_step")
#: The defaults of :func:`simulate` and of the run setting: a model drawn at the root of every
#: trajectory (the paper's Algorithm 2), the n trajectories dealt out evenly over the k models.
PAPER_ROOT_SAMPLING, BALANCED = "per_trajectory", True
SIM_EXPLORATION = ("policy", "deterministic")


class Simulation(NamedTuple):
    """What :func:`simulate` returns."""

    batch: Trajectories
    """n padded fictitious episodes (with ``next_obs``), ready for ``trpo.update``."""
    model_index: torch.Tensor
    """[n, horizon] long: the model (index into ``models``) that predicted each step; constant
    along a row for ``per_trajectory``, constant everywhere for ``per_batch``."""
    ended: torch.Tensor
    """[n] bool: the trajectory was ended before T by the task's done rule (Ant's centre of
    mass leaving [0.2, 1.0]), not by the horizon or a diverging model."""


def draw_models(k: int, n: int, balanced: bool, generator: torch.Generator | None
                ) -> torch.Tensor:
    """[n] model indices in [0, k): balanced (⌊n/k⌋ copies of every model plus n mod k distinct
    random ones, dealt in a random order) or i.i.d. uniform."""
    if not balanced:
        return torch.randint(k, (n,), generator=generator)
    extra = torch.randperm(k, generator=generator)[: n % k]
    deck = torch.cat([torch.arange(k).repeat(n // k), extra])
    return deck[torch.randperm(n, generator=generator)]


def _check_sim(models: SampledModels, policy: Policy, task: TaskSpec, start_states: torch.Tensor,
           horizon: int, root_sampling: str, exploration: str) -> None:
    if not isinstance(models, SampledModels):
        raise TypeError(f"simulate: models must be a SampledModels, got {type(models).__name__}")
    check_choice("root_sampling", root_sampling, ROOT_SAMPLING, where="simulate: ")
    check_choice("exploration", exploration, SIM_EXPLORATION, where="simulate: ")
    check_int("horizon", horizon, where="simulate: ")
    if not isinstance(start_states, torch.Tensor):
        raise TypeError(f"simulate: start_states must be a torch.Tensor, got "
                        f"{type(start_states).__name__}")
    if start_states.dim() != 2 or start_states.shape[0] == 0 or \
            start_states.shape[1] != task.obs_dim:
        raise ValueError(f"simulate: start_states must be [n >= 1, {task.obs_dim}], got "
                         f"{tuple(start_states.shape)}")
    if not bool(torch.isfinite(start_states).all()):
        raise ValueError("simulate: start_states contain NaN or inf")
    if (policy.obs_dim, policy.act_dim) != (task.obs_dim, task.act_dim):
        raise ValueError(f"simulate: policy (obs_dim, act_dim) = {(policy.obs_dim, policy.act_dim)}"
                         f" but task {task.name!r} has {(task.obs_dim, task.act_dim)}")
    if (models.in_dim, models.out_dim) != (task.obs_dim + task.act_dim, task.obs_dim) \
            or not models.residual:
        raise ValueError(f"simulate: models map [{models.in_dim}] -> [{models.out_dim}] "
                         f"(residual={models.residual}); task {task.name!r} needs residual "
                         f"dynamics [{task.obs_dim + task.act_dim}] -> [{task.obs_dim}]")


@torch.no_grad()
def simulate(models: SampledModels, policy: Policy, task: TaskSpec, start_states: torch.Tensor,
             horizon: int, root_sampling: str = PAPER_ROOT_SAMPLING,
             generator: torch.Generator | None = None, exploration: str = "policy",
             balanced: bool = BALANCED, sample_noise: bool = False) -> Simulation:
    """Simulate one fictitious episode from each row of ``start_states`` [n, obs_dim].

    Args:
        models: the k sampled dynamics models (posterior samples or ensemble members).
        policy: MLP or LSTM policy; the LSTM's state starts from zero (a new episode).
        task: the task's reward, termination and optional terminal reward.
        horizon: steps per trajectory T.
        root_sampling: "per_trajectory" (paper), "per_batch" (original code), "per_step".
        generator: drives the model draws and the policy noise (same state -> same batch).
        exploration: "policy" (sample the Gaussian, for TRPO) or "deterministic" (the mean).
        balanced: deal models out evenly over trajectories (default) or draw them i.i.d.
        sample_noise: add each model's learned noise N(0, Q) to its predictions (default off,
            as in the original code; docs/method.md §3).

    Returns:
        :class:`Simulation` ``(batch, model_index)``.
    """
    _check_sim(models, policy, task, start_states, horizon, root_sampling, exploration)
    n, k, device = start_states.shape[0], len(models), start_states.device
    if root_sampling == "per_batch":
        chosen = int(torch.randint(k, (1,), generator=generator))
        model_index = torch.full((n, horizon), chosen, dtype=torch.long, device=device)
        # run the one model alone: predict() would pad the rows of all k models
        batch, kept, ended = _unroll(models.subset([chosen]), policy, task, start_states,
                                     torch.zeros_like(model_index), exploration, generator,
                                     sample_noise)
        return Simulation(batch, model_index[kept], ended)
    if root_sampling == "per_trajectory":
        model_index = draw_models(k, n, balanced, generator)[:, None].repeat(1, horizon)
    else:
        model_index = torch.stack([draw_models(k, n, balanced, generator)
                                   for _ in range(horizon)], 1)
    model_index = model_index.to(device)  # drawn on the CPU (as a CPU run), used on the device
    batch, kept, ended = _unroll(models, policy, task, start_states, model_index, exploration,
                                 generator, sample_noise)
    return Simulation(batch, model_index[kept], ended)


@torch.no_grad()
def simulate_steps(models: SampledModels, policy: Policy, task: TaskSpec,
                   start_pool: torch.Tensor, horizon: int, steps: int, refill: bool = True,
                   root_sampling: str = PAPER_ROOT_SAMPLING,
                   generator: torch.Generator | None = None, balanced: bool = BALANCED,
                   sample_noise: bool = False) -> Simulation:
    """One TRPO batch: n = max(steps // T, 1) trajectories from start states drawn with
    replacement from ``start_pool`` [m, obs_dim] (sampling the policy's Gaussian).

    With ``refill`` (the original code's sampler, which collects completed paths until they
    hold the batch size) trajectories that end before T are made up: while the batch holds fewer
    than ``steps`` valid steps, another wave of trajectories (at most n, as many as the mean
    length so far says are missing) is simulated from fresh start states, each with its own
    root-sampled model. On a task that never ends early the first wave is the whole batch, the
    same as without refill. The original code's shared model, redrawn for every running
    trajectory whenever any one ends, is not copied: it breaks root sampling (docs/method.md
    §9). Without ``refill``: exactly the n trajectories, however early they end.
    """
    check_int("steps", steps, where="simulate_steps: ")
    n = max(steps // horizon, 1)
    waves, total, episodes = [], 0, 0
    while True:
        rows = torch.randint(start_pool.shape[0], (n,), generator=generator)
        wave = simulate(models, policy, task, start_pool[rows.to(start_pool.device)], horizon,
                        root_sampling,
                        generator=generator, exploration="policy", balanced=balanced,
                        sample_noise=sample_noise)
        waves.append(wave)
        total, episodes = total + int(wave.batch.mask.sum()), episodes + wave.batch.n_episodes
        if not refill or total >= steps:
            break
        n = min(n, max(math.ceil((steps - total) * episodes / total), 1))
    if len(waves) == 1:
        return waves[0]
    return Simulation(concat([w.batch for w in waves]),
                      torch.cat([w.model_index for w in waves]),
                      torch.cat([w.ended for w in waves]))


def _unroll(models: SampledModels, policy: Policy, task: TaskSpec, start_states: torch.Tensor,
            model_index: torch.Tensor, exploration: str, generator: torch.Generator | None,
            sample_noise: bool, stop_at_done: bool = True
            ) -> tuple[Trajectories, torch.Tensor, torch.Tensor]:
    """The batched time loop; row i's step t is predicted by model ``model_index[i, t]``.

    Returns the batch, the indices of the rows it keeps (a row whose very first prediction is
    not finite has no valid step and is dropped; all rows are kept unless a model diverges) and
    which kept rows the task's done rule ended before T (never when ``stop_at_done`` is False:
    the rule is then ignored, as the original code's policy scoring does). An empty batch
    (every row diverged at once) raises FloatingPointError.

    Stored actions mirror :func:`collect`: the raw Gaussian sample under "policy" (TRPO's
    likelihood needs it), the clipped mean under "deterministic"; the LSTM's a_{t−1} input is the
    stored action, as ``Trajectories.prev_actions`` recomputes it.
    """
    n, horizon = model_index.shape
    fixed = bool((model_index == model_index[:, :1]).all())  # each row keeps its model
    groups = models.row_groups(model_index[:, 0]) if fixed else None
    deterministic = exploration == "deterministic"
    can_end = stop_at_done and task.done_fn is not never_done
    s = start_states.float()
    prev = s.new_zeros(n, policy.act_dim)
    state = policy.initial_state(n)
    alive = torch.ones(n, dtype=torch.bool, device=s.device)
    ended = torch.zeros(n, dtype=torch.bool, device=s.device)
    obs, actions, rewards, next_obs, valid = [], [], [], [], []
    for t in range(horizon):
        a, state = policy.act(s, prev, state, deterministic=deterministic, generator=generator)
        a_env = a.clamp(-1.0, 1.0)
        if deterministic:
            a = a_env
        s_next = models.predict(torch.cat([s, a_env], 1), model_index[:, t],
                                sample_noise=sample_noise, generator=generator,
                                groups=groups if fixed else models.row_groups(model_index[:, t]))
        r = task.reward_fn(s, a_env, s_next)
        if task.terminal_fn is not None and t == horizon - 1:
            r = r + task.terminal_fn(s_next)
        alive = alive & torch.isfinite(s_next).all(1) & torch.isfinite(r)  # diverged: ends here
        for store, value in zip((obs, actions, rewards, next_obs, valid),
                                (s, a, r, s_next, alive), strict=True):
            store.append(value)
        if can_end and t < horizon - 1:
            done = alive & task.done_fn(s_next)  # done after this (valid) step
            ended |= done
            alive = alive & ~done
        living = int(alive.sum())
        if living == 0:
            break
        s = s_next if living == n else torch.where(alive[:, None], s_next, s)  # dead rows stay
        prev = a
    pad = horizon - len(obs)
    kept = torch.nonzero(valid[0]).squeeze(1)
    if kept.numel() == 0:
        raise FloatingPointError("simulate: every trajectory's first model prediction is not "
                                 "finite (the dynamics models diverge from these start states)")
    return Trajectories(obs=_stack(obs, pad)[kept], actions=_stack(actions, pad)[kept],
                        rewards=_stack(rewards, pad)[kept], mask=_stack(valid, pad)[kept],
                        next_obs=_stack(next_obs, pad)[kept]), kept, ended[kept]


def _stack(steps: list[torch.Tensor], pad: int) -> torch.Tensor:
    """Per-step tensors [n, ...] -> [n, T, ...], zero-padded by ``pad`` steps (early stop)."""
    out = torch.stack(steps, 1)
    if pad:
        out = torch.cat([out, out.new_zeros(out.shape[0], pad, *out.shape[2:])], 1)
    return out


@torch.no_grad()
def model_returns(models: SampledModels, policy: Policy, task: TaskSpec,
                  start_states: torch.Tensor, horizon: int, stop_at_done: bool = False
                  ) -> torch.Tensor:
    """[k, n]: the deterministic policy's return from each start state under EACH of the k models.

    The policy scoring step (the original code's "validation", docs/method.md §4): its mean over
    all sampled models and a fixed set of start states scores a policy. One batched simulation of
    k·n trajectories, trajectory (i, j) on model i from start state j, over all T steps whatever
    the task's done rule says (the original code's rule); ``stop_at_done`` ends a trajectory at
    it instead (this package before 2026-12-21).
    """
    _check_sim(models, policy, task, start_states, horizon, "per_trajectory", "deterministic")
    k, n = len(models), start_states.shape[0]
    starts = start_states.repeat(k, 1)  # row i·n + j: start j ...
    index = torch.arange(k, device=starts.device).repeat_interleave(n)[:, None].expand(
        k * n, horizon)  # ... model i
    batch, kept, _ = _unroll(models, policy, task, starts, index, "deterministic", None, False,
                             stop_at_done)
    # NaN: the model diverged at the first step
    returns = torch.full((k * n,), float("nan"), device=starts.device)
    returns[kept] = batch.episode_returns().to(returns.dtype)
    return returns.view(k, n)

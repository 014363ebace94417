"""The methods of the paper as Algorithms that :func:`rombrl_lite.experiment.run` drives.

``build(cfg)`` returns an object with ``iterate() -> metrics row``, ``state_dict()`` and
``load_state_dict()``; one ``iterate`` is one outer iteration. ``rombrl(cfg)`` and
``me_trpo(cfg)`` are the same for the model-based methods only (they refuse any other method).

* ``bnn_lstm`` (RoMBRL), ``bnn_mlp`` (myopic RoMBRL), ``me_trpo``: :class:`ModelBased`, the outer
  loop of PAPER.md section 2 (Algorithm 2 for the BNN, Algorithm 1 for the ensemble):

  1. collect ``budget.rollout`` real steps with the paper's exploration noise, a = clip(μ(h, s)
     + σ·ε), σ = 3·U(0, 1) (iteration 0: the untrained policy); about a third of the new
     episodes are held out as validation data (the original code's choice);
  2. fit the dynamics posterior on all training data (warm-started): BNN by SGHMC (k = 20
     samples, tempered by ``budget.scale``) or the ensemble (k = 5, Adam);
  3. ``policy.reset_std()``, then up to ``budget.inner`` TRPO iterations, each on
     ``budget.samples · samples_multiplier`` simulated steps (n = samples / T trajectories from
     real initial states, root-sampled; :func:`~rombrl_lite.simulate.simulate`); every
     ``validate_every`` iterations the policy is scored by its mean model return over all k
     models from a fixed set of start states; stop after ``patience`` iterations without
     improvement; keep the best policy (PAPER.md section 4, code behaviour);
  4. evaluate the deterministic policy on ``cfg.eval_episodes`` real episodes from fixed start
     states.

* ``trpo``: model-free TRPO on the real env (``rollout.collect`` + ``trpo.update``), one update
  on ``budget.rollout`` real steps per iteration. ``ppo``: stable-baselines3 PPO, one
  ``learn(budget.rollout)`` per iteration. Both are evaluated like the model-based methods.

Every real step is counted in ``real_steps``: training data, held-out validation data and the
evaluation episodes. Randomness: torch/numpy generators whose states are in ``state_dict()``;
the real env is re-seeded at every episode reset from (seed, iteration), so it carries no state.
A run killed after iteration i and resumed from ``state_dict()`` ends with exactly the same
metrics as an uninterrupted run (CPU, same seed).
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import math
import random
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from .bnn import BNN, BNNConfig, StackedRegressor
from .checks import check_int
from .config import BORROWED_ROWS, MODEL_FREE, ExperimentConfig
from .ensemble import Ensemble, EnsembleConfig
from .envs import get_task, make_env
from .models import SampledModels
from .online import fit_online
from .policies import Policy, make_policy
from .rollout import collect
from .sghmc import SGHMCConfig
from .simulate import ROOT_SAMPLING, model_returns, simulate
from .trajectories import Trajectories
from .transfer import check_source, source_state
from .trpo import FVP_MODES, TRPOConfig, update

#: Options every method accepts: ``allow_horizon_change`` (read by
#: :meth:`ExperimentConfig.validate`) and ``terminal_penalty`` (goal switching: the paper's
#: terminal penalty 5000·‖p_T − goal‖², PAPER.md section 6; off by default, as in the code).
CONFIG_OPTIONS = ("allow_horizon_change", "terminal_penalty")

ROLLOUT_DTYPES = {"float32": torch.float32, "bfloat16": torch.bfloat16}

# Named random streams: every seed is derived from (cfg.seed, stream, iteration).
_COLLECT, _EVAL, _VAL_STARTS, _POLICY, _MODEL, _SIM = range(6)


def derive_seed(seed: int, stream: int, iteration: int = 0) -> int:
    """A 31-bit seed for one use, independent across (seed, stream, iteration)."""
    return int(np.random.SeedSequence([seed, stream, iteration]).generate_state(1)[0] >> 1)


# ---------------------------------------------------------------------------------------------
# settings of the model-based methods
# ---------------------------------------------------------------------------------------------
POSTERIOR_UPDATES = ("offline", "online")


@dataclass
class ModelBasedSettings:
    """Model, simulation and policy-search settings of ``bnn_lstm``/``bnn_mlp``/``me_trpo``.

    Defaults per profile come from :func:`model_based_settings`; any field can be overridden by
    ``cfg.options[name]``. The ``paper`` profile is PAPER.md sections 3-4 exactly.
    """

    root_sampling: str = "per_trajectory"
    """Model choice in simulation: "per_trajectory" (paper, Algorithm 2), "per_batch" (the
    original code: one model per TRPO batch), "per_step" (no fixed MDP; for contrast)."""
    hidden: tuple[int, ...] = (1024, 1024)
    """Dynamics MLP widths. Paper: MuJoCo 2x1024, differential drive 2x100."""
    activation: str = "relu"
    """Dynamics hidden activation. Paper: MuJoCo relu, differential drive tanh."""
    adam_steps: int = 3000
    """Adam steps per fit (BNN pre-training; ensemble training). Paper: 3000."""
    burn_in: int = 3000
    """BNN only: SGHMC burn-in steps per fit. Paper: 3000."""
    thinning: int = 200
    """BNN only: one posterior sample every ``thinning`` SGHMC steps. Paper: 200."""
    num_samples: int = 20
    """BNN only: k, posterior samples per fit. Paper: 20."""
    sghmc_lr: float = 2e-3
    """BNN only: SGHMC step size ε. Paper: 2e-3 (Hopper 1e-3)."""
    grad_clip: float | None = None
    """BNN only: clip SGHMC gradients to ±grad_clip (original code 10; paper: none)."""
    members: int = 5
    """Ensemble only: k, the number of networks. Paper: 5."""
    prior: str = "paper"
    """Weight prior: "paper" (as written) or "original_code" (see ``bnn.ModelConfig.prior``)."""
    minibatch: str = "iid"
    """Model minibatches: "iid" (default) or "contiguous" (the original code)."""
    sample_noise: bool = False
    """Add the models' learned noise N(0, Q) in simulation. Paper code: no."""
    rollout_dtype: str = "float32"
    """Weights of the models in simulation and validation: "float32" (default) or "bfloat16"
    (~2.9x faster fictitious rollouts of 20 2x1024 models on one CPU thread, at bf16's ~3
    significant digits in Δ; fitting stays float32). Not in the paper (a speed option)."""
    noise_scale: float = 3.0
    """Real-env exploration σ = noise_scale·U(0, 1) around the policy mean. Code: 3."""
    holdout: float = 1 / 3
    """Fraction of each iteration's new episodes held out as validation data. Code: 1/3."""
    validate_every: int = 5
    """TRPO iterations between policy validations on the models. Code: 5."""
    patience: int = 25
    """Stop the policy search after this many TRPO iterations without improvement. Code: 25."""
    validation_starts: int = 10
    """Size of the fixed set of real start states the policy is validated from (our choice;
    the cost is k·validation_starts·T simulated steps per validation)."""
    balanced: bool = True
    """Root sampling deals the n trajectories out evenly over the k models (each trajectory's
    model still uniform; keeps the batched forward dense) or, False, draws each i.i.d. (the
    literal Algorithm 2). See :func:`~rombrl_lite.simulate.draw_models`."""
    fvp: str | None = None
    """TRPO's Fisher-vector product: "exact" (double backprop) or "finite_difference". None:
    finite differences for the LSTM policy (what the original code used for recurrent
    policies, rllab's FiniteDifferenceHvp; ~4x faster through 100-200 LSTM steps), exact for
    the MLP."""
    posterior_update: str = "offline"
    """BNN only. "offline": refit the posterior on all data at every iteration (the paper's
    offline variants); "online": the KL-regularised update from the previous samples on half
    old, half new minibatches (PAPER.md section 5, :mod:`rombrl_lite.online`; the paper's
    "online" variants)."""
    transfer_from: str | None = None
    """A finished run's folder: start from its real data and dynamics model with a fresh
    policy (the transfer protocol of PAPER.md section 7, :mod:`rombrl_lite.transfer`)."""
    progress: bool = False
    """Show tqdm bars for the model fit and the policy search."""

    def __post_init__(self) -> None:
        """Checks the loop's own fields; :meth:`dynamics_config` checks the model's."""
        self.hidden = tuple(self.hidden)  # JSON round trips give lists
        if self.root_sampling not in ROOT_SAMPLING:
            raise ValueError(f"options['root_sampling']: unknown {self.root_sampling!r}; choose "
                             f"one of {', '.join(ROOT_SAMPLING)}")
        for name in ("validate_every", "patience", "validation_starts"):
            check_int(f"options[{name!r}]", getattr(self, name))
        if self.rollout_dtype not in ROLLOUT_DTYPES:
            raise ValueError(f"options['rollout_dtype']: unknown {self.rollout_dtype!r}; choose "
                             f"one of {', '.join(ROLLOUT_DTYPES)}")
        if self.fvp not in (None, *FVP_MODES):
            raise ValueError(f"options['fvp']: unknown {self.fvp!r}; choose exact or "
                             f"finite_difference")
        if self.posterior_update not in POSTERIOR_UPDATES:
            raise ValueError(f"options['posterior_update']: unknown {self.posterior_update!r}; "
                             f"choose one of {', '.join(POSTERIOR_UPDATES)}")
        if not 0 < self.holdout < 1:
            raise ValueError(f"options['holdout'] must be in (0, 1), got {self.holdout!r}")
        if not (isinstance(self.noise_scale, (int, float)) and math.isfinite(self.noise_scale)
                and self.noise_scale >= 0):
            raise ValueError(f"options['noise_scale'] must be a finite number >= 0, got "
                             f"{self.noise_scale!r}")


    def dynamics_config(self, method: str, scale: float) -> BNNConfig | EnsembleConfig:
        """The BNN's (``scale``: the tempering) or, for ``me_trpo``, the ensemble's config."""
        common = dict(hidden=self.hidden, activation=self.activation, prior=self.prior,
                      adam_steps=self.adam_steps, minibatch=self.minibatch,
                      progress=self.progress)
        if method == "me_trpo":
            return EnsembleConfig(members=self.members, **common)
        return BNNConfig(scale=scale, sghmc=SGHMCConfig(lr=self.sghmc_lr, grad_clip=self.grad_clip),
                         burn_in=self.burn_in, thinning=self.thinning,
                         num_samples=self.num_samples, **common)


BNN_ONLY = ("burn_in", "thinning", "num_samples", "sghmc_lr", "grad_clip", "posterior_update")
ENSEMBLE_ONLY = ("members",)

#: Smaller models per profile; everything else follows the paper. ``quick`` aims at minutes
#: per run on one laptop core: 2x256 networks (a training step ~9x faster than 2x1024, 20
#: samples' rollouts ~10x), a third of the paper's Adam and burn-in steps and thinning 50 (the
#: same k = 20 samples), so a fit is 3000 steps instead of 10 000. ``smoke`` is for CI only.
PROFILE_MODELS: dict[str, dict[str, Any]] = {
    "smoke": dict(hidden=(32, 32), adam_steps=100, burn_in=100, thinning=10, num_samples=4,
                  members=2, validation_starts=2),
    "quick": dict(hidden=(256, 256), adam_steps=1000, burn_in=1000, thinning=50),
    "paper": dict(),
}


def model_based_settings(cfg: ExperimentConfig) -> ModelBasedSettings:
    """Paper settings for the task (PAPER.md section 3), the profile's smaller models, then
    ``cfg.options``; an option the method does not know raises a ValueError naming it."""
    cfg.validate()
    row = BORROWED_ROWS.get(cfg.task, cfg.task)
    base: dict[str, Any] = {}
    profile = dict(PROFILE_MODELS[cfg.profile])
    if row.startswith("diff_drive"):
        base |= dict(hidden=(100, 100), activation="tanh")  # PAPER.md section 3
        if cfg.profile == "quick":
            del profile["hidden"]  # 2x100 is already small
    if row in ("hopper", "hopper_long"):
        base |= dict(sghmc_lr=1e-3)
    base |= profile
    other = ENSEMBLE_ONLY if cfg.method.startswith("bnn") else BNN_ONLY
    known = [f.name for f in dataclasses.fields(ModelBasedSettings) if f.name not in other]
    options = _check_options(cfg, known)
    return ModelBasedSettings(**(base | options))


def _check_options(cfg: ExperimentConfig, known: list[str]) -> dict[str, Any]:
    """``cfg.options`` minus the config-level keys; raise on a key the method does not know."""
    for key in cfg.options:
        if key not in known and key not in CONFIG_OPTIONS:
            hint = difflib.get_close_matches(str(key), known, n=1)
            maybe = f" Did you mean {hint[0]!r}?" if hint else ""
            raise ValueError(f"unknown option {key!r} for method {cfg.method!r}: known options "
                             f"are {', '.join(known + list(CONFIG_OPTIONS))}.{maybe}")
    return {k: v for k, v in cfg.options.items() if k not in CONFIG_OPTIONS}


# ---------------------------------------------------------------------------------------------
# shared pieces: the real env, evaluation, counters
# ---------------------------------------------------------------------------------------------
def task_options(cfg: ExperimentConfig) -> dict[str, Any]:
    """Keyword arguments of ``get_task``/``make_env`` for ``cfg``: the budget's horizon and, on
    request, the goal-switching terminal penalty."""
    kw: dict[str, Any] = dict(horizon=cfg.budget.horizon)
    if cfg.options.get("terminal_penalty"):
        kw["terminal_penalty"] = True
    return kw


class _RealEnvMethod:
    """The real environment, the fixed-seed evaluation and the real-step counter."""

    def __init__(self, cfg: ExperimentConfig) -> None:
        self.cfg = cfg.validate()
        self.task = get_task(cfg.task, **task_options(cfg))
        self.env = make_env(cfg.task, **task_options(cfg))
        self.iteration = 0
        self.real_steps = 0

    def seed_for(self, stream: int, iteration: int = 0) -> int:
        return derive_seed(self.cfg.seed, stream, iteration)

    def evaluate(self, policy) -> dict[str, float]:
        """The deterministic policy on ``eval_episodes`` real episodes; the same start states at
        every iteration (fixed reset seeds). Counts the steps as real steps."""
        t0 = time.perf_counter()
        batch = collect(self.env, policy, self.cfg.budget.horizon,
                        n_episodes=self.cfg.eval_episodes, exploration="deterministic",
                        seed=self.seed_for(_EVAL))
        self.real_steps += batch.n_steps
        returns = batch.episode_returns()
        return {"eval_return_mean": float(returns.mean()),
                "eval_return_std": float(returns.std(unbiased=False)),
                "eval_s": time.perf_counter() - t0}

    def counters(self) -> dict[str, int]:
        return {"iteration": self.iteration, "real_steps": self.real_steps}

    def load_counters(self, state: dict[str, Any]) -> None:
        self.iteration, self.real_steps = int(state["iteration"]), int(state["real_steps"])


def _new_policy(kind: str, task, seed: int) -> Policy:
    """A policy initialised from its own seed, leaving torch's global RNG untouched."""
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        return make_policy(kind, task.obs_dim, task.act_dim)


def _row(**values: Any) -> dict[str, Any]:
    """A metrics row with every column of DESIGN.md's format (NaN where a method has none).

    real_steps: cumulative real env steps (training, held-out validation and evaluation);
    eval_return_mean/std: deterministic policy on the fixed evaluation episodes; model_nll,
    model_mse: the fitted models on this iteration's held-out episodes; policy_iters: TRPO
    updates run (PPO: epochs); best_model_return: the kept policy's mean model return;
    train_return_mean: mean return of the episodes collected for training; collect_s, fit_s,
    sim_s (simulation incl. validation rollouts), trpo_s (PPO: the whole ``learn``), eval_s:
    seconds per phase."""
    columns = ("real_steps", "eval_return_mean", "eval_return_std", "model_nll", "model_mse",
               "policy_iters", "best_model_return", "train_return_mean", "collect_s", "fit_s",
               "sim_s", "trpo_s", "eval_s")
    unknown = set(values) - set(columns)
    if unknown:
        raise KeyError(f"_row: unknown metric columns {sorted(unknown)}")
    return {c: values.get(c, math.nan) for c in columns}


# ---------------------------------------------------------------------------------------------
# RoMBRL and ME-TRPO
# ---------------------------------------------------------------------------------------------
class ModelBased(_RealEnvMethod):
    """The outer loop of PAPER.md section 2 for ``bnn_lstm``, ``bnn_mlp`` and ``me_trpo``.

    ``self.models`` holds the latest posterior samples (or ensemble members). With
    ``posterior_update="online"`` :meth:`fit_dynamics` samples the new posterior from the
    previous samples, the data of earlier iterations and this iteration's new data (PAPER.md
    section 5), so the samples are part of :meth:`state_dict`; offline, the next fit depends
    only on the chain's position (the network) and they are not checkpointed.
    """

    def __init__(self, cfg: ExperimentConfig) -> None:
        self.settings = model_based_settings(cfg)
        super().__init__(cfg)
        s, task = self.settings, self.task
        policy_kind = "lstm" if cfg.method == "bnn_lstm" else "mlp"
        self.policy = _new_policy(policy_kind, task, self.seed_for(_POLICY))
        fvp = s.fvp or ("finite_difference" if policy_kind == "lstm" else "exact")
        self.trpo = TRPOConfig(fvp=fvp)
        in_dim, seed = task.obs_dim + task.act_dim, self.seed_for(_MODEL)
        model_cfg = s.dynamics_config(cfg.method, cfg.budget.scale)
        kind = Ensemble if cfg.method == "me_trpo" else BNN
        self.dynamics: StackedRegressor = kind(in_dim, task.obs_dim, model_cfg, seed=seed)
        self.generator = torch.Generator().manual_seed(self.seed_for(_SIM))
        # The fixed validation start states: real initial states from seeded resets (no steps).
        rng = np.random.default_rng(self.seed_for(_VAL_STARTS))
        self.validation_starts = torch.as_tensor(np.stack([
            self.env.reset(seed=int(x))[0]
            for x in rng.integers(0, 2**31 - 1, size=s.validation_starts)]), dtype=torch.float32)
        # Real data: training transitions x = [s, a] -> y = s', and the initial states.
        self.x = torch.zeros(0, in_dim)
        self.y = torch.zeros(0, task.obs_dim)
        self.starts = torch.zeros(0, task.obs_dim)
        self.n_old = 0  # training rows collected before this iteration (the online update's D_l)
        self.models: SampledModels | None = None
        if s.transfer_from is not None:  # keep the source's data and model, not its policy
            self.adopt(source_state(s.transfer_from))

    # ---- one outer iteration --------------------------------------------------------------
    def iterate(self) -> dict[str, Any]:
        t0 = time.perf_counter()
        val, train_return = self.collect()
        t1 = time.perf_counter()
        self.models = self.fit_dynamics()
        t2 = time.perf_counter()
        nll = mse = math.nan  # no held-out episode when an iteration collects only one
        if val is not None:
            val_x, val_y = _transitions(val)
            nll, mse = self.models.nll(val_x, val_y), self.models.mse(val_x, val_y)
        search = self.optimise_policy(
            self.models.to(ROLLOUT_DTYPES[self.settings.rollout_dtype]))
        evaluation = self.evaluate(self.policy)
        self.iteration += 1
        return _row(real_steps=self.real_steps, model_nll=nll, model_mse=mse,
                    train_return_mean=train_return, collect_s=t1 - t0, fit_s=t2 - t1,
                    **search, **evaluation)

    def collect(self) -> tuple[Trajectories | None, float]:
        """Step 1: new real episodes with the paper's exploration noise; a ``holdout`` fraction
        (at least one episode when there are two or more) is kept apart as validation data.
        Returns the validation episodes (None if none) and the mean return of the new ones."""
        batch = collect(self.env, self.policy, self.cfg.budget.horizon,
                        min_steps=self.cfg.budget.rollout, exploration="paper",
                        seed=self.seed_for(_COLLECT, self.iteration),
                        noise_scale=self.settings.noise_scale)
        self.real_steps += batch.n_steps
        n = batch.n_episodes
        n_val = min(max(round(n * self.settings.holdout), 1), n - 1) if n > 1 else 0
        train, val = _split(batch, n - n_val)
        x, y = _transitions(train)
        self.n_old = self.x.shape[0]
        self.x, self.y = torch.cat([self.x, x]), torch.cat([self.y, y])
        self.starts = torch.cat([self.starts, train.obs[:, 0]])
        return val, float(batch.episode_returns().mean())

    def fit_dynamics(self) -> SampledModels:
        """Step 2: the posterior on all training data, warm-started from the current chain;
        online (after the first iteration), from the previous samples (PAPER.md section 5)."""
        if self.settings.posterior_update == "online" and self.models is not None:
            n = self.n_old
            return fit_online(self.dynamics, self.x[:n], self.y[:n], self.x[n:], self.y[n:],
                              self.models)
        return self.dynamics.fit(self.x, self.y)

    def optimise_policy(self, models: SampledModels) -> dict[str, Any]:
        """Step 3: TRPO on root-sampled simulated batches, validated on the models after every
        ``validate_every`` updates (and the last), early stopped after ``patience`` updates
        without improvement, best validated policy kept (PAPER.md sections 2 and 4). As in the
        original code the policy it starts from is not a candidate: the search always moves."""
        s, b = self.settings, self.cfg.budget
        n = max(b.samples * self.cfg.samples_multiplier // b.horizon, 1)
        self.policy.reset_std()
        sim_s = trpo_s = 0.0
        best, best_at, best_policy, it = -math.inf, 0, None, 0
        for it in tqdm(range(1, b.inner + 1), disable=not s.progress, desc="policy", leave=False):
            t = time.perf_counter()
            rows = torch.randint(len(self.starts), (n,), generator=self.generator)
            sim = simulate(models, self.policy, self.task, self.starts[rows], b.horizon,
                           s.root_sampling, generator=self.generator, exploration="policy",
                           balanced=s.balanced, sample_noise=s.sample_noise)
            t2 = time.perf_counter()
            update(self.policy, sim.batch, self.trpo)
            t3 = time.perf_counter()
            sim_s, trpo_s = sim_s + t2 - t, trpo_s + t3 - t2
            if it % s.validate_every == 0 or it == b.inner:
                score = self.validate(models)
                sim_s += time.perf_counter() - t3
                if score > best or best_policy is None:
                    best, best_at = score, it
                    best_policy = copy.deepcopy(self.policy.state_dict())
                elif it - best_at >= s.patience:
                    break
        self.policy.load_state_dict(best_policy)
        return dict(policy_iters=it, best_model_return=best, sim_s=sim_s, trpo_s=trpo_s)

    def validate(self, models: SampledModels) -> float:
        """Mean model return of the deterministic policy over all k models and the fixed start
        states (the original code's policy validation)."""
        return float(model_returns(models, self.policy, self.task, self.validation_starts,
                                   self.cfg.budget.horizon).nanmean())

    # ---- checkpoint -------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        return {**self.counters(),
                "policy": {k: v.clone() for k, v in self.policy.state_dict().items()},
                "generator": self.generator.get_state(),
                "dynamics": self.dynamics.state_dict(),
                "data": {"x": self.x.clone(), "y": self.y.clone(), "starts": self.starts.clone(),
                         "n_old": self.n_old},
                "models": (self.models.state_dict() if self.models is not None
                           and self.settings.posterior_update == "online" else None)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.load_counters(state)
        self.policy.load_state_dict(state["policy"])
        self.generator.set_state(state["generator"])
        self.adopt(state)

    def adopt(self, state: dict[str, Any]) -> None:
        """Take the dynamics chain, the real data and (if present) the posterior samples of a
        :meth:`state_dict` (a resume, or a transfer source)."""
        self.dynamics.load_state_dict(state["dynamics"])
        data = state["data"]
        self.x, self.y, self.starts = data["x"].clone(), data["y"].clone(), data["starts"].clone()
        self.n_old = data.get("n_old", self.x.shape[0])
        self.models = (SampledModels.from_state_dict(state["models"])
                       if state.get("models") is not None else None)


def _split(batch: Trajectories, n_train: int) -> tuple[Trajectories, Trajectories | None]:
    """The first ``n_train`` episodes and the rest (None if there is no rest)."""
    def part(sl: slice) -> Trajectories:
        return Trajectories(batch.obs[sl], batch.actions[sl], batch.rewards[sl], batch.mask[sl],
                            batch.next_obs[sl], batch.prev_actions[sl])
    rest = part(slice(n_train, None)) if n_train < batch.n_episodes else None
    return part(slice(0, n_train)), rest


def _transitions(batch: Trajectories) -> tuple[torch.Tensor, torch.Tensor]:
    """Valid steps as dynamics data: x = [s, a] (the executed, clipped action), y = s'."""
    flat = batch.flatten()
    return torch.cat([flat["obs"], flat["actions"]], 1), flat["next_obs"]


# ---------------------------------------------------------------------------------------------
# model-free baselines
# ---------------------------------------------------------------------------------------------
class ModelFreeTRPO(_RealEnvMethod):
    """On-policy TRPO on the real env: per iteration one update on >= ``budget.rollout`` real
    steps of whole episodes (sampling the policy's Gaussian), then the evaluation."""

    def __init__(self, cfg: ExperimentConfig) -> None:
        _check_options(cfg, [])
        super().__init__(cfg)
        self.policy = _new_policy("mlp", self.task, self.seed_for(_POLICY))
        self.trpo = TRPOConfig()

    def iterate(self) -> dict[str, Any]:
        t0 = time.perf_counter()
        batch = collect(self.env, self.policy, self.cfg.budget.horizon,
                        min_steps=self.cfg.budget.rollout, exploration="policy",
                        seed=self.seed_for(_COLLECT, self.iteration))
        self.real_steps += batch.n_steps
        t1 = time.perf_counter()
        update(self.policy, batch, self.trpo)
        t2 = time.perf_counter()
        evaluation = self.evaluate(self.policy)
        self.iteration += 1
        return _row(real_steps=self.real_steps, policy_iters=1,
                    train_return_mean=float(batch.episode_returns().mean()),
                    collect_s=t1 - t0, trpo_s=t2 - t1, **evaluation)

    def state_dict(self) -> dict[str, Any]:
        return {**self.counters(),
                "policy": {k: v.clone() for k, v in self.policy.state_dict().items()}}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.load_counters(state)
        self.policy.load_state_dict(state["policy"])


class _SB3Actor:
    """An sb3 policy seen through this package's policy interface (for ``collect``)."""

    recurrent = False

    def __init__(self, sb3_policy, obs_dim: int, act_dim: int) -> None:
        self.sb3_policy, self.obs_dim, self.act_dim = sb3_policy, obs_dim, act_dim

    def initial_state(self, batch_size: int) -> None:
        return None

    def act(self, obs: torch.Tensor, prev_action: torch.Tensor, state: None = None,
            deterministic: bool = False, generator: torch.Generator | None = None):
        action, _ = self.sb3_policy.predict(obs.numpy(), deterministic=deterministic)
        return torch.as_tensor(action, dtype=torch.float32), None


class _GlobalRNG:
    """sb3 draws from the process-global torch, numpy and Python generators. PPO gets a private
    copy of all three: swapped in around every PPO call, swapped out (and saved) after it."""

    def __init__(self, seed: int) -> None:
        with self:
            random.seed(seed)
            np.random.seed(seed)
            torch.manual_seed(seed)

    def __enter__(self) -> None:
        self._outer = (random.getstate(), np.random.get_state(), torch.get_rng_state())
        if hasattr(self, "_mine"):
            _set_global_rng(self._mine)

    def __exit__(self, *exc) -> None:
        self._mine = (random.getstate(), np.random.get_state(), torch.get_rng_state())
        _set_global_rng(self._outer)

    def state_dict(self) -> dict[str, Any]:
        py, (name, keys, pos, has_gauss, gauss), torch_state = self._mine
        return {"python": [py[0], list(py[1]), py[2]], "torch": torch_state.clone(),
                "numpy": {"name": name, "keys": torch.as_tensor(keys.astype(np.int64)),
                          "pos": int(pos), "has_gauss": int(has_gauss), "gauss": float(gauss)}}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        py, n = state["python"], state["numpy"]
        self._mine = ((py[0], tuple(py[1]), py[2]),
                      (n["name"], n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"],
                       n["gauss"]),
                      state["torch"].clone())


def _set_global_rng(states) -> None:
    py, np_state, torch_state = states
    random.setstate(py)
    np.random.set_state(np_state)
    torch.set_rng_state(torch_state)


class PPOBaseline(_RealEnvMethod):
    """stable-baselines3 PPO (its defaults, but ``n_steps = budget.rollout`` and a minibatch
    size that divides it, at most sb3's 64): one iteration is one
    ``learn(budget.rollout, reset_num_timesteps=False)`` (one rollout, one update), then the
    evaluation.

    Exact resume: the checkpoint holds the policy and Adam states, the counters and PPO's private
    copy of the global RNGs (sb3 samples from them); the training env is reset with a seed from
    (seed, iteration) at the start of every ``learn``, so no env state crosses an iteration. The
    price: an episode still running at the end of an iteration is cut there (never for tasks
    without termination when ``budget.rollout`` is a multiple of T, as in every preset).
    """

    def __init__(self, cfg: ExperimentConfig) -> None:
        _check_options(cfg, [])
        super().__init__(cfg)
        from stable_baselines3 import PPO

        rollout = cfg.budget.rollout
        self.rng = _GlobalRNG(self.seed_for(_POLICY))
        self.train_env = make_env(cfg.task, horizon=cfg.budget.horizon)
        with self.rng:
            self.model = PPO("MlpPolicy", self.train_env, n_steps=rollout,
                             batch_size=_divisor_at_most(rollout, 64),
                             seed=self.seed_for(_POLICY),
                             device="cpu", verbose=0)
        self.actor = _SB3Actor(self.model.policy, self.task.obs_dim, self.task.act_dim)

    def iterate(self) -> dict[str, Any]:
        t0 = time.perf_counter()
        start = self.model.num_timesteps
        with self.rng:
            self.model.env.seed(self.seed_for(_COLLECT, self.iteration))
            self.model._last_obs = None  # learn() resets the env with that seed
            self.model.learn(self.cfg.budget.rollout, reset_num_timesteps=False)
        self.real_steps += self.model.num_timesteps - start
        t1 = time.perf_counter()
        evaluation = self.evaluate(self.actor)
        self.iteration += 1
        return _row(real_steps=self.real_steps, policy_iters=self.model.n_epochs,
                    trpo_s=t1 - t0, **evaluation)

    def state_dict(self) -> dict[str, Any]:
        return copy.deepcopy({
            **self.counters(), "policy": self.model.policy.state_dict(),
            "optimizer": self.model.policy.optimizer.state_dict(),
            "num_timesteps": int(self.model.num_timesteps),
            "n_updates": int(self.model._n_updates), "rng": self.rng.state_dict()})

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.load_counters(state)
        self.model.policy.load_state_dict(state["policy"])
        self.model.policy.optimizer.load_state_dict(state["optimizer"])
        self.model.num_timesteps = int(state["num_timesteps"])
        self.model._n_updates = int(state["n_updates"])
        self.rng.load_state_dict(state["rng"])


def _divisor_at_most(n: int, limit: int) -> int:
    """The largest divisor of ``n`` not above ``limit`` (sb3 wants minibatches that tile the
    rollout; 64 is its default size)."""
    return max(d for d in range(1, min(n, limit) + 1) if n % d == 0)


# ---------------------------------------------------------------------------------------------
def check_config(cfg: ExperimentConfig) -> ExperimentConfig:
    """Validate ``cfg`` and its method's options without building anything (cheap: call it
    before writing a results folder)."""
    if not isinstance(cfg, ExperimentConfig):
        raise TypeError(f"cfg must be an ExperimentConfig, got {type(cfg).__name__}")
    cfg.validate()
    get_task(cfg.task, **task_options(cfg))  # task-level options (cheap: no simulator)
    if cfg.method in MODEL_FREE:
        _check_options(cfg, [])
    else:
        settings = model_based_settings(cfg)
        dynamics = settings.dynamics_config(cfg.method, cfg.budget.scale)
        if settings.transfer_from is not None:
            check_source(cfg, settings.transfer_from, dynamics)
    return cfg


def build(cfg: ExperimentConfig):
    """The Algorithm of ``cfg.method`` (see the module docstring); the config and the method's
    options are validated before any work starts."""
    check_config(cfg)
    if cfg.method == "trpo":
        return ModelFreeTRPO(cfg)
    if cfg.method == "ppo":
        return PPOBaseline(cfg)
    return ModelBased(cfg)  # bnn_lstm, bnn_mlp, me_trpo


def _named(cfg: ExperimentConfig, entry: str, methods: tuple[str, ...]) -> ModelBased:
    if not isinstance(cfg, ExperimentConfig) or cfg.method not in methods:
        got = cfg.method if isinstance(cfg, ExperimentConfig) else type(cfg).__name__
        raise ValueError(f"{entry}(cfg) runs method {' or '.join(methods)}, got {got!r} "
                         f"(build(cfg) picks the algorithm of any method)")
    return build(cfg)


def rombrl(cfg: ExperimentConfig) -> ModelBased:
    """RoMBRL (Algorithm 2): SGHMC posterior samples + root-sampled policy search, with the LSTM
    (``bnn_lstm``) or the MLP policy (``bnn_mlp``). Each ``.iterate()`` is one outer iteration
    (collect, fit, policy search, evaluate) and returns its metrics row."""
    return _named(cfg, "rombrl", ("bnn_lstm", "bnn_mlp"))


def me_trpo(cfg: ExperimentConfig) -> ModelBased:
    """ME-TRPO (Algorithm 1): the same outer loop on an ensemble of 5 networks (``me_trpo``)."""
    return _named(cfg, "me_trpo", ("me_trpo",))

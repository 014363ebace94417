"""Every setting of a run, declared once, resolved once, recorded in the run's config.json.

A run is an :class:`ExperimentConfig` (task, method, profile, seed, budget, flat ``options``).
:func:`resolve` turns it into ONE tree of dataclasses, the run's complete settings:

* model-based methods (:class:`ModelBasedSettings`): the outer loop's own fields, then
  ``dynamics`` (:class:`~rombrl_lite.bnn.BNNConfig` or
  :class:`~rombrl_lite.ensemble.EnsembleConfig`), ``policy`` (:class:`PolicyConfig`), ``trpo``
  (:class:`~rombrl_lite.trpo.TRPOConfig`) and ``env`` (:class:`EnvOptions`);
* model-free methods (:class:`ModelFreeSettings`): ``policy``, ``trpo`` or ``ppo``, ``env``.

Each field's docstring (in its class) gives its meaning and paper value; the defaults are the
paper's. Resolution applies, in this order: the defaults, the task's paper facts
(:data:`TASK_FACTS`, beside :data:`PAPER_TABLE`), the profile's smaller models
(:data:`PROFILE_SETTINGS`), then the user's flat options (``--option key=value``). Every leaf of
the tree has a unique name, so a flat key is routed to the one field that has it, and its value
is checked against that field's declared type (:func:`coerce`) before any work starts.

The ``paper`` profile is the appendix table of the paper (docs/method.md §7) exactly:

==================== ==== ========== ======= ===== ======= =====
task                 T    scale      Rollout Outer Samples Inner
==================== ==== ========== ======= ===== ======= =====
Swimmer              200  5          2000    20    5000    100
Hopper               100  5          2000    40    15000   100
Half Cheetah         100  5          2000    40    10000   100
Ant                  100  25         4000    100   10000   100
Goal switching       200  1          400     15    4000    50
Backward Snake       200  5          2000    20    10000   100
Backward Ant         100  5          2000    30    10000   100
Long-horizon Hopper  500  5 (10, 20) 2000    40    15000   100
==================== ==== ========== ======= ===== ======= =====

"Rollout" = real TRAINING transitions per outer iteration (the held-out transitions of the
original code come on top: :attr:`Budget.holdout`), "Samples" = simulated steps per TRPO
iteration, "Outer"/"Inner" = iterations. The same table holds for every model-based method; the
"5x more samples" ablation multiplies Samples by 5 (``samples_multiplier=5``).
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import math
import types
import typing
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from .bnn import BNNConfig, ModelConfig
from .checks import check_choice, check_int, is_int, is_number
from .ensemble import EnsembleConfig
from .envs.tasks import get_task
from .policies import POLICY_INITS
from .precision import ROLLOUT_DTYPES
from .profiles import PROFILES, check_profile
from .simulate import ROOT_SAMPLING
from .trpo import TRPOConfig


# ---------------------------------------------------------------------------------------------
# methods
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class MethodSpec:
    """What a method name means: its dynamics model, its policy and its posterior update."""

    dynamics: str | None
    """"bnn" (SGHMC posterior samples), "ensemble" (ME), or None (model-free)."""
    policy: str
    """"lstm" (history-based, RoMBRL) or "mlp"."""
    online: bool = False
    """The online (KL-regularised) update of the dynamics posterior (docs/method.md §5)."""


#: Model-based methods of the paper (docs/method.md §2), offline and online, and the model-free
#: baselines. The paper's forward figure shows the online variants.
METHOD_SPECS: dict[str, MethodSpec] = {
    "bnn_lstm": MethodSpec("bnn", "lstm"),
    "bnn_mlp": MethodSpec("bnn", "mlp"),
    "me_trpo": MethodSpec("ensemble", "mlp"),
    "online_bnn_lstm": MethodSpec("bnn", "lstm", online=True),
    "online_bnn_mlp": MethodSpec("bnn", "mlp", online=True),
    "online_me_trpo": MethodSpec("ensemble", "mlp", online=True),
    "trpo": MethodSpec(None, "mlp"),
    "ppo": MethodSpec(None, "mlp"),
}
METHODS = tuple(METHOD_SPECS)
MODEL_FREE = tuple(m for m, s in METHOD_SPECS.items() if s.dynamics is None)


# ---------------------------------------------------------------------------------------------
# the settings tree (the dynamics configs live in bnn.py / ensemble.py, TRPO's in trpo.py)
# ---------------------------------------------------------------------------------------------
POLICY_KINDS = ("mlp", "lstm")
DYNAMICS_INPUTS = ("full", "no_position")


def _derived(default: Any) -> Any:
    """A field the method decides (recorded in the tree, not settable by an option)."""
    return field(default=default, metadata={"derived": True})


@dataclass
class PolicyConfig:
    """The policy (docs/method.md §4)."""

    kind: str = _derived("mlp")
    """"mlp" or "lstm": set by the method (bnn_lstm: lstm; every other method: mlp)."""
    mlp_hidden: tuple[int, ...] = field(default=(32, 32), metadata={"policy": "mlp"})
    """MLP policy: tanh hidden widths of the mean network. Paper: 2x32."""
    lstm_units: int = field(default=32, metadata={"policy": "lstm"})
    """LSTM policy: units of its one LSTM layer on [s_t, a_{t-1}]. Paper: 32."""
    init_std: float = 1.0
    """Initial action std (state-independent, learned); model-based methods reset it to this at
    every outer iteration, as the original code does. Paper: 1."""
    policy_init: str = "xavier"
    """Initial weights: "xavier" (the original code's rllab initialisers: Glorot-uniform
    weights and zero biases; the LSTM's recurrent weights orthogonal with gain 1.1 and a
    forget-gate bias of 1) or "torch" (PyTorch's default nn.Linear / nn.LSTM initialisation,
    this package before 2026-12-21). Re-initialisation draws them again."""

    def __post_init__(self) -> None:
        self.mlp_hidden = tuple(self.mlp_hidden)
        check_choice("policy kind", self.kind, POLICY_KINDS)
        if not self.mlp_hidden or not all(is_int(h) and h > 0 for h in self.mlp_hidden):
            raise ValueError(f"mlp_hidden must be positive ints, got {self.mlp_hidden!r}")
        check_int("lstm_units", self.lstm_units)
        if not (is_number(self.init_std) and math.isfinite(self.init_std) and self.init_std > 0):
            raise ValueError(f"init_std must be a finite number > 0, got {self.init_std!r}")
        check_choice("policy_init", self.policy_init, POLICY_INITS)

    def kwargs(self) -> dict[str, Any]:
        """Keyword arguments of :func:`rombrl_lite.policies.make_policy` for this kind."""
        hidden = self.mlp_hidden if self.kind == "mlp" else self.lstm_units
        return {"hidden": hidden, "init_std": self.init_std, "init": self.policy_init}


@dataclass
class EnvOptions:
    """Options of the task itself (:func:`rombrl_lite.envs.get_task` / ``make_env``)."""

    terminal_penalty: bool = False
    """Goal switching only: add the paper's terminal penalty −5000·‖p_T − goal‖² at step T. The
    original code never applies it; default off."""

    def task_kwargs(self) -> dict[str, Any]:
        return {"terminal_penalty": True} if self.terminal_penalty else {}


@dataclass
class PPOConfig:
    """stable-baselines3 PPO, its defaults except where a field says otherwise."""

    ppo_batch_size: int | None = None
    """Minibatch size; None: the largest divisor of the rollout not above sb3's default 64 (sb3
    wants minibatches that tile the rollout)."""
    ppo_epochs: int = 10
    """Epochs over each rollout (sb3 default 10)."""
    ppo_lr: float = 3e-4
    """Adam learning rate (sb3 default 3e-4)."""

    def __post_init__(self) -> None:
        if self.ppo_batch_size is not None:
            check_int("ppo_batch_size", self.ppo_batch_size)
        check_int("ppo_epochs", self.ppo_epochs)
        if not (is_number(self.ppo_lr) and self.ppo_lr > 0):
            raise ValueError(f"ppo_lr must be a number > 0, got {self.ppo_lr!r}")


@dataclass
class ModelBasedSettings:
    """Everything a model-based run (RoMBRL, ME-TRPO; offline or online) is configured by.

    The loop's own fields come first; the nested configs follow (docs/method.md §2-§5).
    """

    dynamics: BNNConfig | EnsembleConfig
    """The dynamics posterior: the BNN's SGHMC schedule or the ensemble's Adam training."""
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    trpo: TRPOConfig = field(default_factory=TRPOConfig)
    env: EnvOptions = field(default_factory=EnvOptions)
    online: bool = _derived(False)
    """Set by the method name (``online_*``): the online posterior update (docs/method.md §5)
    from the previous samples on 100 old + 100 new rows per minibatch, instead of a refit."""
    root_sampling: str = "per_trajectory"
    """Model choice in simulation: "per_trajectory" (paper, Algorithm 2), "per_batch" (the
    original code: one model per TRPO batch), "per_step" (no fixed MDP; for contrast)."""
    balanced: bool = True
    """Root sampling deals the n trajectories out evenly over the k models (each trajectory's
    model still uniform; keeps the batched forward dense) or, False, draws each i.i.d. (the
    literal Algorithm 2). See :func:`~rombrl_lite.simulate.draw_models`."""
    sample_noise: bool = False
    """Add the models' learned noise N(0, Q) in simulation. Paper code: no."""
    sim_refill: bool = True
    """Each TRPO batch holds at least Samples valid simulated steps: trajectories that the
    task's done rule (Ant) or a diverging model ends early are made up by more from fresh start
    states (the original code's sampler; :func:`~rombrl_lite.simulate.simulate_steps`). False:
    exactly Samples / T trajectories however early they end (this package before 2026-12-21).
    Only terminating tasks see a difference."""
    dynamics_inputs: str = "full"
    """What the dynamics network reads: "full" (all of [s, a], RoMBRL's code) or "no_position"
    (without the centre-of-mass position, as ME-TRPO's own code: x, y on Swimmer, Snake and Ant,
    x on Half Cheetah; TaskSpec.position_dims). The residual s' = s + Δ keeps the position."""
    scoring_stops_at_done: bool = False
    """Policy scoring on the models ends a trajectory at the task's done rule. The original
    code's scoring ignores it and scores all T steps (False, the default); True: this package
    before 2026-12-21. Only terminating tasks (Ant, Backward Ant) see a difference."""
    rollout_dtype: str = "float32"
    """Weights of the models in simulation and policy scoring: "float32", "bfloat16" (faster
    rollouts and scoring of 20 2x1024 models on a CPU with bf16 units, at bf16's ~3
    significant digits in Δ) or "auto" (bfloat16 where the CPU has bf16 units; the paper
    profile's default). "auto" and "bfloat16" also store the TRPO batches' weights in the
    layout their few rows per model run fastest in (SampledModels.to, out_major); "float32"
    keeps the layout of the runs made before 2026-12-21. rombrl_lite.precision. Not in the
    paper (a speed option)."""
    noise_scale: float = 3.0
    """Real-env exploration σ = noise_scale·U(0, 1) around the policy mean, redrawn every step.
    Code: 3."""
    scoring_starts: int = 200
    """Size of the fixed set of real start states the policy is scored from on the models (the
    original code's policy "validation": 200 starts; Swimmer 100, Snake 500). Cost:
    k·scoring_starts·T simulated steps per scoring."""
    score_every: int = 5
    """TRPO iterations between scorings of the policy on the models. Code: 5."""
    patience: int = 25
    """Stop the policy search when the last improvement of the model score is more than
    ``patience`` TRPO iterations ago and the current score is more than ``patience_tolerance``
    below the best. Code: 25."""
    patience_tolerance: float = 1.0
    """See ``patience`` (the code's tolerance, in return units). Code: 1.0."""
    reset_non_increasing: int = 100
    """Re-initialise the policy (weights and std) when the real evaluation return has not
    improved on its best for this many outer iterations (the original code: 100; Swimmer 5)."""
    transfer_from: str | None = None
    """A finished run's folder: start from its real data and dynamics model with a fresh
    policy (the transfer protocol of docs/method.md §7, :mod:`rombrl_lite.transfer`)."""
    def __post_init__(self) -> None:
        check_choice("root_sampling", self.root_sampling, ROOT_SAMPLING)
        check_choice("dynamics_inputs", self.dynamics_inputs, DYNAMICS_INPUTS)
        check_choice("rollout_dtype", self.rollout_dtype, ROLLOUT_DTYPES)
        for name in ("score_every", "patience", "scoring_starts", "reset_non_increasing"):
            check_int(name, getattr(self, name))
        for name in ("noise_scale", "patience_tolerance"):
            value = getattr(self, name)
            if not (is_number(value) and math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")


@dataclass
class ModelFreeSettings:
    """A model-free baseline on the real env: TRPO (this package's) or PPO (sb3)."""

    policy: PolicyConfig = field(default_factory=PolicyConfig)
    trpo: TRPOConfig | None = None
    """``trpo`` only: the TRPO step (docs/method.md §4)."""
    ppo: PPOConfig | None = None
    """``ppo`` only: sb3 PPO's settings."""
    env: EnvOptions = field(default_factory=EnvOptions)


Settings = ModelBasedSettings | ModelFreeSettings

#: Every node class of the tree, for option routing (each leaf name is unique across them).
_NODES: tuple[type, ...] = (ModelBasedSettings, BNNConfig, EnsembleConfig, PolicyConfig,
                            TRPOConfig, EnvOptions, PPOConfig)


# ---------------------------------------------------------------------------------------------
# budgets: the paper table and the profiles
# ---------------------------------------------------------------------------------------------
@dataclass
class Budget:
    """How much real and simulated experience a run gets (docs/method.md §7)."""

    horizon: int
    """T: episode length on the real env and in simulation (task-defined; Hopper-long 500)."""
    rollout: int
    """Real TRAINING transitions per outer iteration (paper: 2000; Ant 4000; goal switching
    400), collected as whole episodes in time order. Model-free: real steps per update."""
    outer: int
    """Outer iterations: collect -> fit model -> optimise policy -> evaluate (paper: 15-100)."""
    samples: int
    """Simulated steps per TRPO iteration (paper: 4000-15000). Model-free: unused."""
    inner: int
    """Maximum TRPO iterations per outer iteration (paper: 100; goal switching 50)."""
    holdout: int = 0
    """Held-out real transitions per outer iteration, collected after the training ones (the
    original code's ``sample_valid_size``: 1000; goal switching 100): the models' held-out
    metrics. The rest of the last episode is dropped (as in the code), but counted in
    ``real_steps``."""


#: docs/method.md §7: task -> (T, scale, Rollout, Outer, Samples, Inner).
PAPER_TABLE: dict[str, tuple[int, float, int, int, int, int]] = {
    "swimmer":        (200, 5.0,  2000, 20,  5000,  100),
    "hopper":         (100, 5.0,  2000, 40,  15000, 100),
    "half_cheetah":   (100, 5.0,  2000, 40,  10000, 100),
    "ant":            (100, 25.0, 4000, 100, 10000, 100),
    "diff_drive":     (200, 1.0,  400,  15,  4000,  50),
    "backward_snake": (200, 5.0,  2000, 20,  10000, 100),
    "backward_ant":   (100, 5.0,  2000, 30,  10000, 100),
    "hopper_long":    (500, 5.0,  2000, 40,  15000, 100),
}

#: The paper's and the original code's per-task facts beyond the appendix table (docs/method.md
#: §3, §7), as flat settings. ``holdout`` goes to the Budget, the rest to the settings tree.
TASK_FACTS: dict[str, dict[str, Any]] = {
    "swimmer": dict(holdout=1000, scoring_starts=100, reset_non_increasing=5),
    "hopper": dict(holdout=1000, sghmc_lr=1e-3),
    "half_cheetah": dict(holdout=1000),
    "ant": dict(holdout=1000),
    "diff_drive": dict(holdout=100, hidden=(100, 100), activation="tanh"),
    "backward_snake": dict(holdout=1000, scoring_starts=500),
    "backward_ant": dict(holdout=1000),
    "hopper_long": dict(holdout=1000, sghmc_lr=1e-3),
}

#: Tasks without a row of their own borrow one: forward Snake and the switched goal use their
#: partner's row; gymnasium's v5 envs use the paper's counterpart (with the paper's horizon T, not
#: gymnasium's 1000, so ``make_env(task, horizon=budget.horizon)``).
BORROWED_ROWS = {
    "snake": "backward_snake", "diff_drive_switched": "diff_drive",
    "Swimmer-v5": "swimmer", "Hopper-v5": "hopper", "HalfCheetah-v5": "half_cheetah",
    "Ant-v5": "ant",
}
#: Tasks whose horizon is the user's choice (gymnasium's v5 envs).
FREE_HORIZON = ("Swimmer-v5", "Hopper-v5", "HalfCheetah-v5", "Ant-v5")

#: The laptop budget (``quick``): the paper's real and simulated data per iteration (Rollout,
#: held-out, Samples), but only as many outer iterations as the authors' reference budget of
#: the forward figure needs (20k training transitions: 10 iterations; Ant 50k: 13 of 4000) and
#: at most 20 TRPO iterations per policy search, so quick differs from paper only in how many
#: iterations it runs (and in its smaller models, see :data:`PROFILE_SETTINGS`). 100 TRPO
#: iterations per search cost 3x as much and were not better on Hopper by its 7th iteration
#: (design seed 100); the transfer tasks keep 8 outer iterations.
QUICK_OVERRIDES: dict[str, dict] = {task: dict(outer=8, inner=20) for task in PAPER_TABLE}
QUICK_OVERRIDES |= {"swimmer": dict(outer=10, inner=20), "hopper": dict(outer=10, inner=20),
                    "half_cheetah": dict(outer=10, inner=20), "ant": dict(outer=13, inner=20)}

#: Model-free runs get this many times the model-based run's training transitions (quick;
#: paper: 50x): enough to decide the paper's claim "model-free needs >= 10x the real steps",
#: since a model-free run that does not reach the model-based return within 10x shows it.
MODEL_FREE_FACTOR = {"smoke": 1, "quick": 10, "paper": 50}

#: Smaller models per profile (MuJoCo tasks; differential drive's 2x100 is already small, so it
#: keeps its paper network at quick); everything else follows the paper. ``quick``: 2x256
#: networks (a training step ~9x faster than 2x1024, 20 samples' rollouts ~10x), a third of the
#: paper's Adam and burn-in steps and thinning 50 (the same k = 20 samples). ``smoke``: CI only.
#: ``paper`` runs at the machine's speed: the counter-noise SGHMC (one compiled loop per step),
#: bf16 products where the CPU has bf16 units (rombrl_lite.precision) and denormals flushed to
#: zero in the fit; smoke and quick keep torch's generator, float32 and denormals, the settings
#: their committed results were made with.
PROFILE_SETTINGS: dict[str, dict[str, Any]] = {
    "smoke": dict(hidden=(32, 32), adam_steps=100, burn_in=100, thinning=10, num_samples=4,
                  members=2, scoring_starts=2),
    "quick": dict(hidden=(256, 256), adam_steps=1000, burn_in=1000, thinning=50),
    "paper": dict(sghmc_noise="counter", fit_dtype="auto", rollout_dtype="auto",
                  flush_denormal=True),
}


#: The behaviour of this package before the original code's remaining rules became the defaults
#: (2026-12-21; docs/method.md §9): the simulated batch not refilled, the TRPO baseline fitted
#: on the batch it scores, the policy scoring stopped at the done rule, torch's policy
#: initialisation, zero dynamics biases, λ starting at 1. The committed quick results were made
#: so, and the quick profile keeps these values (for every method) until quick is re-decided
#: from the ablations (docs/results.md §11); smoke and paper run the original's rules. A stored
#: config.json that lacks one of these fields was made with this value (:func:`added_since`).
BEFORE_ORIGINAL_RULES: dict[str, Any] = dict(
    sim_refill=False, baseline_fit="this_batch", scoring_stops_at_done=True, policy_init="torch",
    bias_init="zero", lambda_init=1.0)


def paper_row(task: str) -> str:
    """The PAPER_TABLE row a task uses (its own, or its partner's)."""
    return BORROWED_ROWS.get(task, task)


def _profiles(task: str) -> dict[str, dict]:
    T, _, rollout, outer, samples, inner = PAPER_TABLE[task]
    holdout = TASK_FACTS[task]["holdout"]
    paper = dict(horizon=T, rollout=rollout, holdout=holdout, outer=outer, samples=samples,
                 inner=inner)
    smoke = dict(paper, rollout=T, holdout=T, outer=2, samples=4 * T, inner=2)
    return {"smoke": smoke, "quick": dict(paper, **QUICK_OVERRIDES[task]), "paper": paper}


def _model_free(task: str) -> dict[str, dict]:
    """Model-free TRPO/PPO: ``rollout`` real steps per policy update, ``outer`` updates.

    The paper gives no table for these baselines; it reports that they need 25-100x more real
    steps. Our choice: 5000 real steps per update (rllab's TRPO batch size order) and
    :data:`MODEL_FREE_FACTOR` times the model-based run's training transitions. ``samples`` and
    ``inner`` are unused.
    """
    T, _, rollout, outer, _, _ = PAPER_TABLE[task]
    batch = max(5000 // T, 1) * T  # whole episodes
    base = dict(horizon=T, rollout=batch, samples=batch, inner=1)
    mb_outer = {"quick": QUICK_OVERRIDES[task]["outer"], "paper": outer}
    return {
        "smoke": dict(base, rollout=2 * T, samples=2 * T, outer=2),
        **{p: dict(base, outer=max(MODEL_FREE_FACTOR[p] * rollout * mb_outer[p] // batch, 1))
           for p in ("quick", "paper")},
    }


#: task -> profile -> Budget fields. ``paper`` = docs/method.md §7 exactly.
PRESETS: dict[str, dict[str, dict]] = {task: _profiles(task) for task in PAPER_TABLE}
for _task, _row in BORROWED_ROWS.items():
    PRESETS[_task] = PRESETS[_row]

#: The model-free baselines' budgets (see :func:`_model_free`).
MODEL_FREE_PRESETS: dict[str, dict[str, dict]] = {
    task: _model_free(paper_row(task)) for task in PRESETS
}


# ---------------------------------------------------------------------------------------------
# the run
# ---------------------------------------------------------------------------------------------
@dataclass
class ExperimentConfig:
    """One run: one task, one method, one seed, at one profile (plus flat option overrides)."""

    task: str
    """Environment name, see ``rombrl_lite.envs.TASKS`` (e.g. ``hopper``, ``Hopper-v5``)."""
    method: str
    """One of :data:`METHODS`."""
    profile: str = "quick"
    """``smoke`` (CI), ``quick`` (laptop) or ``paper`` (the appendix table)."""
    seed: int = 0
    """Seeds torch, numpy and the envs; same seed -> same metrics on CPU."""
    budget: Budget | None = None
    """Filled from :data:`PRESETS` when None."""
    experiment: str = "forward"
    """Names the results folder ``results/<experiment>/<task>/<method>/seed<N>``."""
    samples_multiplier: int = 1
    """The paper's "5x more samples" ablation multiplies Samples by this (paper: 1 or 5)."""
    eval_episodes: int | None = None
    """Real episodes per evaluation (deterministic policy, fixed start states); counted in
    ``real_steps``. None: 5, or 1 on the differential-drive tasks, whose start state and
    evaluation are deterministic (five episodes would be five copies)."""
    allow_horizon_change: bool = False
    """Accept a ``budget.horizon`` other than the task's T (a config check, not a setting)."""
    options: dict = field(default_factory=dict)
    """Flat overrides of the settings tree, ``{"root_sampling": "per_batch"}`` (see
    :func:`resolve`); checked before any work starts."""

    def __post_init__(self) -> None:
        if self.eval_episodes is None:
            self.eval_episodes = 1 if str(self.task).startswith("diff_drive") else 5
        presets = MODEL_FREE_PRESETS if self.method in MODEL_FREE else PRESETS
        if self.budget is None and self.task in presets and self.profile in PROFILES:
            self.budget = Budget(**presets[self.task][self.profile])
        elif isinstance(self.budget, dict):
            self.budget = Budget(**self.budget)

    @property
    def spec(self) -> MethodSpec:
        return METHOD_SPECS[self.method]

    # ---- validation -------------------------------------------------------------------------
    def validate(self) -> ExperimentConfig:
        """Raise ValueError naming the first bad field; return self when all is well."""
        from .envs import TASKS, get_task

        check_choice("task", self.task, TASKS)
        check_choice("method", self.method, METHODS)
        check_profile(self.profile)
        if not isinstance(self.experiment, str) or not _plain_name(self.experiment):
            raise ValueError(f"experiment must be one plain folder name (no '/', '..' or empty),"
                             f" got {self.experiment!r}")
        if self.budget is None:
            raise ValueError(f"task {self.task!r} has no preset budget: pass budget=Budget(...)")
        for name in ("horizon", "rollout", "outer", "samples", "inner"):
            check_int(f"budget.{name}", getattr(self.budget, name))
        check_int("budget.holdout", self.budget.holdout, low=0)
        if self.budget.rollout < self.budget.horizon and self.method in MODEL_FREE:
            raise ValueError(f"budget.rollout ({self.budget.rollout}) is shorter than one "
                             f"episode (horizon {self.budget.horizon})")
        check_int("samples_multiplier", self.samples_multiplier)
        if self.samples_multiplier != 1 and self.method in MODEL_FREE:
            raise ValueError(f"samples_multiplier applies to the model-based methods only (it "
                             f"multiplies the simulated samples), not to {self.method!r}")
        check_int("eval_episodes", self.eval_episodes)
        check_int("seed", self.seed, low=0)
        if not isinstance(self.allow_horizon_change, bool):
            raise ValueError(f"allow_horizon_change must be true or false, got "
                             f"{self.allow_horizon_change!r}")
        if not isinstance(self.options, dict):
            raise ValueError(f"options must be a dict, got {type(self.options).__name__}")
        task_T = get_task(self.task).horizon
        if (self.budget.horizon != task_T and self.task not in FREE_HORIZON
                and not self.allow_horizon_change):
            raise ValueError(
                f"budget.horizon {self.budget.horizon} differs from task {self.task!r}'s horizon "
                f"{task_T}; set allow_horizon_change=True if you mean it"
            )
        return self

    # ---- (de)serialisation ------------------------------------------------------------------
    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> ExperimentConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown config field(s) {unknown}; known: {sorted(known)}")
        return cls(**d)

    def run_dir(self, root: str | Path) -> Path:
        """``root/<experiment>/<task>/<method>/seed<N>`` (docs/results.md)."""
        method = self.method
        if self.samples_multiplier != 1:
            method = f"{method}_x{self.samples_multiplier}"
        return Path(root) / self.experiment / self.task / method / f"seed{self.seed}"


def _plain_name(name: str) -> bool:
    return bool(name) and name not in (".", "..") and "/" not in name and "\\" not in name \
        and not name.startswith("~")


# ---------------------------------------------------------------------------------------------
# resolution: flat layers -> the tree
# ---------------------------------------------------------------------------------------------
def _leaves(cls: type) -> dict[str, dataclasses.Field]:
    """The settable leaf fields of one node class (nested nodes and derived fields excluded)."""
    hints = typing.get_type_hints(cls)
    return {f.name: f for f in dataclasses.fields(cls)
            if not f.metadata.get("derived") and not _is_node(hints[f.name])}


def _is_node(tp) -> bool:
    args = typing.get_args(tp) if _is_union(tp) else (tp,)
    return any(dataclasses.is_dataclass(a) for a in args)


def _is_union(tp) -> bool:
    return typing.get_origin(tp) in (typing.Union, types.UnionType)


def option_names(method: str | None = None) -> list[str]:
    """Every flat option key (that ``method`` reads, or of any method), sorted.

    A method reads the leaves of its tree but those of :data:`_NOT_READ_BY` and the policy
    fields of the other policy kind (a field's ``policy`` metadata names the kind that reads
    it). Those of :data:`_READ_ONLY_IF` are read on some tasks or with some settings only:
    :func:`resolve` refuses them elsewhere."""
    if method is None:
        return sorted({name for cls in _NODES for name in _leaves(cls)})
    spec = METHOD_SPECS[method]
    classes = [c for c in _node_classes(spec, method) if c not in _NOT_READ_BY.get(method, ())]
    return sorted({name for cls in classes for name, f in _leaves(cls).items()
                   if f.metadata.get("policy", spec.policy) == spec.policy})


#: Nodes of a method's tree that the method does not read: sb3's PPO has its own policy
#: (``MlpPolicy``: its widths, its initial std).
_NOT_READ_BY: dict[str, tuple[type, ...]] = {"ppo": (PolicyConfig,)}

#: Options a method reads only on some tasks or with some settings: option -> (task, settings)
#: -> why this run does not read it, or None when it does.
_READ_ONLY_IF: dict[str, typing.Callable[[str, Any], str | None]] = {
    "fd_step": lambda task, s: None if s.trpo.fvp == "finite_difference" else (
        f"fvp is {s.trpo.fvp!r}, and only fvp='finite_difference' takes a finite-difference "
        f"step"),
    "balanced": lambda task, s: None if s.root_sampling != "per_batch" else (
        "root_sampling is 'per_batch', one model for the whole batch: there is no draw to "
        "balance"),
    "terminal_penalty": lambda task, s: None if task.startswith("diff_drive") else (
        "only the diff_drive tasks have a terminal penalty"),
    "dynamics_inputs": lambda task, s: None if get_task(task).position_dims else (
        f"ME-TRPO's code hides no position input on {task!r} (its observation has no "
        f"centre-of-mass x, y)"),
}


def _node_classes(spec: MethodSpec, method: str) -> tuple[type, ...]:
    if spec.dynamics is None:
        return (PolicyConfig, TRPOConfig if method == "trpo" else PPOConfig, EnvOptions)
    dynamics = BNNConfig if spec.dynamics == "bnn" else EnsembleConfig
    return (ModelBasedSettings, dynamics, PolicyConfig, TRPOConfig, EnvOptions)


def coerce(name: str, value: Any, annotation: Any) -> Any:
    """``value`` checked (and, for CLI strings, converted) against a field's declared type.

    One rule for every option: bool accepts only True/False (or the strings "true"/"false");
    int accepts ints (not bools); float accepts ints and floats (not bools); str accepts
    strings; tuple[int, ...] accepts a list or tuple of ints; ``X | None`` accepts None (or the
    string "none"). Raises a ValueError naming the option and the expected type.
    """
    if _is_union(annotation):
        args = [a for a in typing.get_args(annotation) if a is not type(None)]
        if value is None or (isinstance(value, str) and value.lower() == "none"):
            return None
        if len(args) == 1:
            return coerce(name, value, args[0])
        raise TypeError(f"option {name!r}: unsupported type {annotation}")  # not in the tree
    if annotation is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "false"):
            return value.lower() == "true"
        raise ValueError(f"option {name!r} must be true or false, got {value!r}")
    if annotation is int:
        if is_int(value):
            return value
        raise ValueError(f"option {name!r} must be an int, got {value!r}")
    if annotation is float:
        if is_number(value):
            return float(value)
        raise ValueError(f"option {name!r} must be a number, got {value!r}")
    if annotation is str:
        if isinstance(value, str):
            return value
        raise ValueError(f"option {name!r} must be a string, got {value!r}")
    if typing.get_origin(annotation) is tuple:
        if isinstance(value, (list, tuple)) and value and all(is_int(v) for v in value):
            return tuple(value)
        raise ValueError(f"option {name!r} must be a list of ints, e.g. [256, 256], got "
                         f"{value!r}")
    raise TypeError(f"option {name!r}: unsupported type {annotation}")


class _Layers:
    """Flat settings, consumed node by node (the options the method reads); the leftovers are
    errors."""

    def __init__(self, flat: dict[str, Any], method: str) -> None:
        self.flat, self.method, self.used = dict(flat), method, set()
        self.mine = set(option_names(method))

    def node(self, cls: type, **fixed: Any):
        hints = typing.get_type_hints(cls)
        kwargs = {}
        for name in _leaves(cls):
            if name in self.flat and name in self.mine:
                kwargs[name] = coerce(name, self.flat[name], hints[name])
                self.used.add(name)
        return cls(**kwargs, **fixed)

    def check_all_used(self) -> None:
        for key in self.flat:
            if key in self.used:
                continue
            if key in option_names():
                owners = [m for m in METHODS if key in option_names(m)]
                raise ValueError(f"option {key!r} does not apply to method {self.method!r} "
                                 f"(it applies to {', '.join(owners)})")
            hint = difflib.get_close_matches(str(key), sorted(self.mine), n=1)
            maybe = f" Did you mean {hint[0]!r}?" if hint else ""
            raise ValueError(f"unknown option {key!r} for method {self.method!r}: known options "
                             f"are {', '.join(sorted(self.mine))}.{maybe}")

    def check_read(self, options: dict[str, Any], task: str, settings: Settings) -> None:
        """Refuse a user option that this run does not read (:data:`_READ_ONLY_IF`)."""
        for key in options:
            why = _READ_ONLY_IF[key](task, settings) if key in _READ_ONLY_IF else None
            if why is not None:
                raise ValueError(f"option {key!r} does not apply to method {self.method!r} on "
                                 f"task {task!r}: {why}")


def _defaults(cfg: ExperimentConfig) -> dict[str, Any]:
    """The flat layers below the user's options: the method, the paper table's scale, the
    task's facts, the profile's model sizes."""
    spec, row = cfg.spec, paper_row(cfg.task)
    flat: dict[str, Any] = {"fvp": "finite_difference" if spec.policy == "lstm" else "exact"}
    if cfg.profile == "quick":
        flat |= BEFORE_ORIGINAL_RULES
    if spec.dynamics is not None:
        flat["scale"] = PAPER_TABLE[row][1]
        flat |= {k: v for k, v in TASK_FACTS[row].items() if k != "holdout"}
        profile = dict(PROFILE_SETTINGS[cfg.profile])
        if row.startswith("diff_drive") and cfg.profile == "quick":
            del profile["hidden"]  # the paper's 2x100 is already small
        flat |= profile
        if spec.dynamics == "ensemble":
            for key in ("scale", "sghmc_lr", "burn_in", "thinning", "num_samples", "sghmc_noise"):
                flat.pop(key, None)
        else:
            flat.pop("members", None)
    return flat


def resolve(cfg: ExperimentConfig) -> Settings:
    """The run's complete settings tree (see the module docstring); a ValueError names a bad
    or misplaced option before any work starts."""
    cfg.validate()
    spec = cfg.spec
    layers = _Layers(_defaults(cfg) | cfg.options, cfg.method)
    # derived keys of the defaults that the method's tree does not have are not user errors
    for key in [k for k in layers.flat if k not in layers.mine and k not in cfg.options]:
        del layers.flat[key]
    policy = layers.node(PolicyConfig, kind=spec.policy)
    env = layers.node(EnvOptions)
    if spec.dynamics is None:
        if cfg.method == "trpo":
            settings: Settings = ModelFreeSettings(policy=policy, trpo=layers.node(TRPOConfig),
                                                   env=env)
        else:
            settings = ModelFreeSettings(policy=policy, ppo=layers.node(PPOConfig), env=env)
    else:
        dynamics_cls = BNNConfig if spec.dynamics == "bnn" else EnsembleConfig
        settings = layers.node(ModelBasedSettings, dynamics=layers.node(dynamics_cls),
                               policy=policy, trpo=layers.node(TRPOConfig), env=env,
                               online=spec.online)
    layers.check_all_used()
    layers.check_read(cfg.options, cfg.task, settings)
    return settings


def resolved_dict(cfg: ExperimentConfig, settings: Settings | None = None) -> dict[str, Any]:
    """What config.json records as ``resolved``: the budget and the full settings tree, as plain
    JSON values (tuples become lists)."""
    settings = resolve(cfg) if settings is None else settings
    doc = {"budget": asdict(cfg.budget), "settings": asdict(settings)}
    return json.loads(json.dumps(doc))


def leaf_default(name: str) -> Any:
    """The declared default of the settings leaf (or ExperimentConfig field) called ``name``;
    a sentinel when it has none. Leaf names are unique across the tree."""
    for cls in (*_NODES, ExperimentConfig, Budget):
        for f in dataclasses.fields(cls):
            if f.name == name:
                if f.default is not dataclasses.MISSING:
                    return json.loads(json.dumps(f.default))
                if f.default_factory is not dataclasses.MISSING:
                    return json.loads(json.dumps(f.default_factory()))
    return _NO_DEFAULT


_NO_DEFAULT = object()


def added_since(old: Any, new: Any, name: str) -> bool:
    """True when a stored config lacks a field that the current code has at the value the run
    had: the field was added after the run, which ran with its declared default or, for the
    fields of :data:`BEFORE_ORIGINAL_RULES`, with the behaviour recorded there."""
    leaf = name.rsplit(".", 1)[-1]
    had = BEFORE_ORIGINAL_RULES[leaf] if leaf in BEFORE_ORIGINAL_RULES else leaf_default(leaf)
    return old == "<missing>" and had == new


def unread_settings(method: str) -> tuple[str, ...]:
    """Dotted prefixes (in a run record) of the settings nodes that ``method`` records but
    does not read (sb3's PPO: the policy node, :data:`_NOT_READ_BY`): a difference there is no
    difference of the run."""
    names = {PolicyConfig: "policy"}
    return tuple(f"resolved.settings.{names[c]}." for c in _NOT_READ_BY.get(method, ()))


def diff_dicts(old: Any, new: Any, prefix: str = "") -> list[tuple[str, Any, Any]]:
    """(dotted field, old value, new value) for every leaf where two nested dicts differ."""
    if isinstance(old, dict) and isinstance(new, dict):
        out = []
        for key in sorted(set(old) | set(new), key=str):
            name = f"{prefix}.{key}" if prefix else str(key)
            out += diff_dicts(old.get(key, "<missing>"), new.get(key, "<missing>"), name)
        return out
    return [] if old == new else [(prefix, old, new)]


__all__ = [
    "BNNConfig", "Budget", "EnsembleConfig", "EnvOptions", "ExperimentConfig", "METHODS",
    "METHOD_SPECS", "MODEL_FREE", "ModelBasedSettings", "ModelConfig",
    "ModelFreeSettings", "PAPER_TABLE", "PPOConfig", "PolicyConfig", "PRESETS", "TASK_FACTS",
    "coerce", "option_names", "resolve", "resolved_dict",
]

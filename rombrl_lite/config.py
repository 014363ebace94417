"""Experiment configuration: one dataclass per concern, named presets per task x profile.

The ``paper`` profile is the appendix table of the paper (PAPER.md section 7) exactly:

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

"Rollout" = real steps per outer iteration, "Samples" = simulated steps per TRPO iteration,
"Outer"/"Inner" = iterations. The same table holds for BNN+MLP, BNN+LSTM and ME-TRPO; the "5x more
samples" ablation multiplies Samples by 5 (``samples_multiplier=5``).

Every config is validated (:meth:`ExperimentConfig.validate`) before any work starts, and errors
name the bad field and value.
"""

from __future__ import annotations

import dataclasses
import difflib
from dataclasses import asdict, dataclass, field
from pathlib import Path

from .checks import check_int
from .profiles import PROFILES, check_profile

#: Model-based methods of the paper (PAPER.md section 2) and the model-free baselines.
METHODS = ("bnn_lstm", "bnn_mlp", "me_trpo", "trpo", "ppo")
MODEL_FREE = ("trpo", "ppo")


@dataclass
class Budget:
    """How much real and simulated experience a run gets (PAPER.md section 7)."""

    horizon: int
    """T: episode length on the real env and in simulation (task-defined; Hopper-long 500)."""
    rollout: int
    """Real env steps collected per outer iteration (paper: 2000; Ant 4000; goal switching 400)."""
    outer: int
    """Outer iterations: collect -> fit model -> optimise policy -> evaluate (paper: 15-100)."""
    samples: int
    """Simulated steps per TRPO iteration (paper: 4000-15000). Model-free: real steps per update."""
    inner: int
    """Maximum TRPO iterations per outer iteration (paper: 100; goal switching 50)."""
    scale: float
    """Tempering of the posterior, p(theta|D)^scale (the paper table's "step-size"; 5, Ant 25)."""


@dataclass
class ExperimentConfig:
    """One run: one task, one method, one seed, at one profile."""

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
    """Real episodes per evaluation (deterministic policy, fixed start states); counted as real
    steps. None: 5, or 1 on the differential-drive tasks, whose start state and evaluation are
    deterministic (five episodes would be five copies)."""
    options: dict = field(default_factory=dict)
    """Method-specific settings (model, policy, TRPO), checked by the method when it is built."""

    def __post_init__(self):
        if self.eval_episodes is None:
            self.eval_episodes = 1 if str(self.task).startswith("diff_drive") else 5
        presets = MODEL_FREE_PRESETS if self.method in MODEL_FREE else PRESETS
        if self.budget is None and self.task in presets and self.profile in PROFILES:
            self.budget = Budget(**presets[self.task][self.profile])
        elif isinstance(self.budget, dict):
            self.budget = Budget(**self.budget)

    # ---- validation -------------------------------------------------------------------------
    def validate(self) -> ExperimentConfig:
        """Raise ValueError naming the first bad field; return self when all is well."""
        from .envs import TASKS

        _one_of("task", self.task, TASKS)
        _one_of("method", self.method, METHODS)
        check_profile(self.profile)
        if self.budget is None:
            raise ValueError(f"task {self.task!r} has no preset budget: pass budget=Budget(...)")
        for name in ("horizon", "rollout", "outer", "samples", "inner"):
            check_int(f"budget.{name}", getattr(self.budget, name))
        if not self.budget.scale > 0:
            raise ValueError(f"budget.scale must be > 0, got {self.budget.scale!r}")
        if self.budget.rollout < self.budget.horizon:
            raise ValueError(
                f"budget.rollout ({self.budget.rollout}) is shorter than one episode "
                f"(horizon {self.budget.horizon})"
            )
        check_int("samples_multiplier", self.samples_multiplier)
        check_int("eval_episodes", self.eval_episodes)
        check_int("seed", self.seed, low=0)
        if not isinstance(self.options, dict):
            raise ValueError(f"options must be a dict, got {type(self.options).__name__}")
        from .envs import get_task

        task_T = get_task(self.task).horizon
        if (self.budget.horizon != task_T and self.task not in FREE_HORIZON
                and not self.options.get("allow_horizon_change")):
            raise ValueError(
                f"budget.horizon {self.budget.horizon} differs from task {self.task!r}'s horizon "
                f"{task_T}; set options['allow_horizon_change']=True if you mean it"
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
        """``root/<experiment>/<task>/<method>/seed<N>`` (DESIGN.md results format)."""
        method = self.method
        if self.samples_multiplier != 1:
            method = f"{method}_x{self.samples_multiplier}"
        return Path(root) / self.experiment / self.task / method / f"seed{self.seed}"


def _one_of(name: str, value, choices) -> None:
    if value not in choices:
        hint = difflib.get_close_matches(str(value), list(choices), n=1)
        maybe = f" Did you mean {hint[0]!r}?" if hint else ""
        raise ValueError(f"unknown {name} {value!r}: choose one of {', '.join(choices)}.{maybe}")


#: PAPER.md section 7: task -> (T, scale, Rollout, Outer, Samples, Inner).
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

#: The laptop budget (``quick``): the paper's real and simulated samples per iteration (Rollout,
#: Samples), but 8 outer iterations and at most 20 TRPO iterations per policy search, so quick
#: differs from paper only in how many iterations it runs (and in its smaller models, see
#: ``algorithms.PROFILE_MODELS``). Simulation is cheap next to the model fit, so keeping Samples
#: costs little. (An earlier preset also cut Samples to 3000: its final returns were within the
#: seed spread of these on Hopper, Half Cheetah and Ant, better on Swimmer; 100 TRPO iterations
#: on 3000 samples exploited the models: Hopper's real return ~0.)
QUICK_OVERRIDES: dict[str, dict] = {task: dict(outer=8, inner=20) for task in PAPER_TABLE}


def _profiles(task: str) -> dict[str, dict]:
    T, scale, rollout, outer, samples, inner = PAPER_TABLE[task]
    paper = dict(horizon=T, scale=scale, rollout=rollout, outer=outer, samples=samples, inner=inner)
    smoke = dict(paper, rollout=2 * T, outer=2, samples=4 * T, inner=2)
    return {"smoke": smoke, "quick": dict(paper, **QUICK_OVERRIDES[task]), "paper": paper}


#: task -> profile -> Budget fields. ``paper`` = PAPER.md section 7 exactly.
PRESETS: dict[str, dict[str, dict]] = {task: _profiles(task) for task in PAPER_TABLE}


def _model_free(task: str) -> dict[str, dict]:
    """Model-free TRPO/PPO: ``rollout`` real steps per policy update, ``outer`` updates.

    The paper gives no table for these baselines; it reports that they need 25-100x more real
    steps. Our choice: 5000 real steps per update (rllab's TRPO batch size order) and 50x the
    model-based run's real steps at ``paper``, 20x at ``quick`` (enough for the log-x comparison).
    ``samples`` and ``inner`` are unused.
    """
    T, scale, rollout, outer, _, _ = PAPER_TABLE[task]
    batch = max(5000 // T, 1) * T  # whole episodes
    base = dict(horizon=T, scale=scale, rollout=batch, samples=batch, inner=1)
    quick_outer = QUICK_OVERRIDES[task]["outer"]
    return {
        "smoke": dict(base, rollout=2 * T, samples=2 * T, outer=2),
        "quick": dict(base, outer=max(20 * rollout * quick_outer // batch, 1)),
        "paper": dict(base, outer=max(50 * rollout * outer // batch, 1)),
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

for _task, _row in BORROWED_ROWS.items():
    PRESETS[_task] = PRESETS[_row]

#: The model-free baselines' budgets (see :func:`_model_free`).
MODEL_FREE_PRESETS: dict[str, dict[str, dict]] = {
    task: _model_free(BORROWED_ROWS.get(task, task)) for task in PRESETS
}

"""A run's settings as data: the run (:class:`ExperimentConfig`), its :class:`Budget`, the
paper's task table (:data:`TASK_ROWS`), the profiles (:data:`PROFILE_CHANGES`) and :func:`resolve`,
which builds the run's settings tree once (config.json records it).

The tree is frozen dataclasses, each declared beside the code it configures with its fields'
meanings and paper values (the defaults are the paper's): model-based methods
:class:`~rombrl_lite.algorithms.ModelBasedSettings` with ``dynamics``, ``policy``, ``trpo`` and
``env``; model-free ones :class:`~rombrl_lite.baselines.ModelFreeSettings`. :func:`resolve`
layers the field defaults, the method's Fisher product, the task's row, the profile's changes,
then the user's options: a field's dotted path (``dynamics.sghmc_lr``) or, where one field of
the method's tree has that name, the name alone (``sghmc_lr``), checked against the field's type
before any work starts. ``paper`` is the appendix table (docs/method.md §7.1) exactly; its
"Rollout" is :attr:`Budget.transitions`, "Samples" :attr:`Budget.sim_steps`.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import json
import typing
from collections import defaultdict
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from .algorithms import ModelBasedSettings
from .baselines import ModelFreeSettings, PPOConfig
from .bnn import BNNConfig, ModelConfig
from .checks import check_choice, check_int, coerce, is_node_type
from .ensemble import EnsembleConfig
from .envs import DIFF_DRIVE_GOALS, V5_TASKS, EnvOptions, get_task
from .policies import PolicyConfig
from .profiles import PROFILES, check_profile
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

Settings = ModelBasedSettings | ModelFreeSettings


def tree_nodes(method: str) -> dict[str, type]:
    """The node classes of ``method``'s settings tree by their dotted path ("" is the root)."""
    spec = METHOD_SPECS[method]
    if spec.dynamics is None:
        algo = {"trpo": TRPOConfig, "ppo": PPOConfig}[method]
        return {"": ModelFreeSettings, "policy": PolicyConfig, method: algo, "env": EnvOptions}
    dynamics = BNNConfig if spec.dynamics == "bnn" else EnsembleConfig
    return {"": ModelBasedSettings, "dynamics": dynamics, "policy": PolicyConfig,
            "trpo": TRPOConfig, "env": EnvOptions}


# ---------------------------------------------------------------------------------------------
# the budget, the task table and the profiles
# ---------------------------------------------------------------------------------------------
@dataclass
class Budget:
    """How much real and simulated experience a run gets (docs/method.md §7)."""

    horizon: int
    """T: episode length on the real env and in simulation (the task's; Hopper-long 500)."""
    transitions: int
    """Real TRAINING transitions per outer iteration (the paper's "Rollout": 2000; Ant 4000;
    goal switching 400), collected as whole episodes in time order. Model-free: real steps per
    update."""
    outer: int
    """Outer iterations: collect -> fit model -> optimise policy -> evaluate (paper: 15-100)."""
    sim_steps: int
    """Simulated steps per TRPO iteration (the paper's "Samples": 4000-15000). Model-free:
    unused."""
    inner: int
    """Maximum TRPO iterations per outer iteration (paper: 100; goal switching 50)."""
    holdout: int = 0
    """Held-out real transitions per outer iteration, collected after the training ones (the
    original code's ``sample_valid_size``: 1000; goal switching 100): the models' held-out
    metrics. The rest of the last episode is dropped (as in the code), but counted in
    ``real_steps``."""


@dataclass(frozen=True)
class TaskRow:
    """One task's row of the paper's appendix table (docs/method.md §7) and the original code's
    facts about it (docs/method.md §3, §7)."""

    scale: float
    """The SGHMC temperature-inverse (``dynamics.scale``)."""
    transitions: int
    outer: int
    sim_steps: int
    inner: int
    """Rollout, Outer, Samples, Inner: the :class:`Budget` fields of the same names."""
    holdout: int = 1000
    """Held-out real transitions per iteration (the original code's ``sample_valid_size``)."""
    eval_episodes: int = 5
    """Real evaluation episodes per iteration; 1 where the start state and the policy's mean are
    deterministic (differential drive: five episodes would be five copies)."""
    settings: dict[str, Any] = field(default_factory=dict)
    """The task's own settings (option name -> value), e.g. Hopper's SGHMC step size."""


#: task -> its row, or the name of the task whose row it uses: forward Snake and the switched goal
#: their partner's; gymnasium's v5 envs the paper's counterpart (with the paper's T, not
#: gymnasium's 1000, so ``make_env(task, horizon=budget.horizon)``).
TASK_ROWS: dict[str, TaskRow | str] = {
    "swimmer": TaskRow(5.0, 2000, 20, 5000, 100,
                       settings=dict(scoring_starts=100, reset_non_increasing=5)),
    "hopper": TaskRow(5.0, 2000, 40, 15000, 100, settings=dict(sghmc_lr=1e-3)),
    "half_cheetah": TaskRow(5.0, 2000, 40, 10000, 100),
    "ant": TaskRow(25.0, 4000, 100, 10000, 100),
    "diff_drive": TaskRow(1.0, 400, 15, 4000, 50, holdout=100, eval_episodes=1,
                          settings=dict(hidden=(100, 100), activation="tanh")),
    "backward_snake": TaskRow(5.0, 2000, 20, 10000, 100, settings=dict(scoring_starts=500)),
    "backward_ant": TaskRow(5.0, 2000, 30, 10000, 100),
    "hopper_long": TaskRow(5.0, 2000, 40, 15000, 100, settings=dict(sghmc_lr=1e-3)),
    "snake": "backward_snake", "diff_drive_switched": "diff_drive",
    "Swimmer-v5": "swimmer", "Hopper-v5": "hopper", "HalfCheetah-v5": "half_cheetah",
    "Ant-v5": "ant",
}
#: The tasks of the paper's table (the rows of their own).
PAPER_TASKS = tuple(task for task, row in TASK_ROWS.items() if isinstance(row, TaskRow))


def paper_row(task: str) -> str:
    """The name of the row a task uses (its own, or its partner's)."""
    row = TASK_ROWS[task]
    return row if isinstance(row, str) else task


def task_row(task: str) -> TaskRow:
    """The row a task uses (its own, or its partner's)."""
    return TASK_ROWS[paper_row(task)]


#: The behaviour of this package before the original code's remaining rules became the defaults
#: (2026-12-21; docs/method.md §9): the simulated batch not refilled, the TRPO baseline fitted
#: on the batch it scores, the policy scoring stopped at the done rule, torch's policy
#: initialisation, zero dynamics biases, λ starting at 1. The committed quick results were made
#: so, and the quick profile keeps these values until quick is re-decided from the ablations
#: (docs/results.md §11); smoke and paper run the original's rules. A stored config.json that
#: lacks one of these fields was made with this value (:func:`added_since`).
BEFORE_ORIGINAL_RULES: dict[str, Any] = dict(
    sim_refill=False, baseline_fit="this_batch", scoring_stops_at_done=True, policy_init="torch",
    bias_init="zero", lambda_init=1.0)

#: What each profile changes, as data (``paper`` = the table above exactly; why quick is what it
#: is: docs/results.md §6): ``outer`` / ``inner``, the outer iterations per task (``"*"``: every
#: other task) and TRPO iterations per search; ``per_T``, budget fields as multiples of the task's
#: T; ``model_free``, the model-free budget (``factor`` times the model-based run's training
#: transitions in batches of ~5000 real steps, or a fixed ``outer`` of ``per_T`` batches);
#: ``settings``, options applied to every method's tree that has them, but on the rows of
#: ``not_on`` (differential drive's 2x100 network is small already). ``smoke`` is for CI only.
PROFILE_CHANGES: dict[str, dict[str, Any]] = {
    "smoke": dict(
        outer={"*": 2}, inner=2, per_T=dict(transitions=1, holdout=1, sim_steps=4),
        model_free=dict(outer=2, per_T=2),
        settings=dict(hidden=(32, 32), adam_steps=100, burn_in=100, thinning=10, num_samples=4,
                      members=2, scoring_starts=2)),
    "quick": dict(
        outer={"swimmer": 10, "hopper": 10, "half_cheetah": 10, "ant": 13, "*": 8}, inner=20,
        model_free=dict(factor=10),
        settings=dict(hidden=(256, 256), adam_steps=1000, burn_in=1000, thinning=50,
                      **BEFORE_ORIGINAL_RULES),
        not_on={"diff_drive": ("hidden",)}),
    "paper": dict(
        model_free=dict(factor=50),
        settings=dict(sghmc_noise="counter", fit_dtype="auto", rollout_dtype="auto",
                      flush_denormal=True)),
}


def preset_budget(task: str, method: str, profile: str) -> Budget:
    """The budget of ``method`` on ``task`` at ``profile`` (its row and :data:`PROFILE_CHANGES`)."""
    row, change = task_row(task), PROFILE_CHANGES[profile]
    T = get_task(paper_row(task)).horizon
    outers = change.get("outer", {})
    outer = outers.get(paper_row(task), outers.get("*", row.outer))
    paper = dict(horizon=T, transitions=row.transitions, holdout=row.holdout, outer=outer,
                 sim_steps=row.sim_steps, inner=change.get("inner", row.inner))
    if METHOD_SPECS[method].dynamics is not None:
        return Budget(**paper | {k: n * T for k, n in change.get("per_T", {}).items()})
    free = change["model_free"]
    if "per_T" in free:
        batch = free["per_T"] * T
        return Budget(T, batch, free["outer"], batch, 1)
    batch = max(5000 // T, 1) * T  # whole episodes
    return Budget(T, batch, max(free["factor"] * row.transitions * outer // batch, 1), batch, 1)


def _defaults(cfg: ExperimentConfig) -> dict[str, Any]:
    """The options below the user's: the method's Fisher product, the task's row, the profile's
    changes. Those the method's tree has no field for are dropped (e.g. the ensemble has no
    SGHMC step size)."""
    spec, row, change = cfg.spec, task_row(cfg.task), PROFILE_CHANGES[cfg.profile]
    flat: dict[str, Any] = {"fvp": "finite_difference" if spec.policy == "lstm" else "exact"}
    keep = change.get("not_on", {}).get(paper_row(cfg.task), ())
    flat |= {"scale": row.scale, **row.settings}
    flat |= {k: v for k, v in change["settings"].items() if k not in keep}
    return flat


# ---------------------------------------------------------------------------------------------
# the run
# ---------------------------------------------------------------------------------------------
@dataclass
class ExperimentConfig:
    """One run: one task, one method, one seed, at one profile (plus option overrides)."""

    task: str
    """Environment name, see ``rombrl_lite.envs.TASKS`` (e.g. ``hopper``, ``Hopper-v5``)."""
    method: str
    """One of :data:`METHODS`."""
    profile: str = "quick"
    """``smoke`` (CI), ``quick`` (laptop) or ``paper`` (the appendix table)."""
    seed: int = 0
    """Seeds torch, numpy and the envs; same seed -> same metrics on the same CPU."""
    budget: Budget | None = None
    """Filled from the task's row and the profile (:func:`preset_budget`) when None."""
    experiment: str = "forward"
    """Names the results folder ``results/<experiment>/<task>/<method>/seed<N>``."""
    samples_multiplier: int = 1
    """The paper's "5x more samples" ablation multiplies Samples by this (paper: 1 or 5)."""
    eval_episodes: int | None = None
    """Real episodes per evaluation (deterministic policy, fixed start states); counted in
    ``real_steps``. None: the task row's (5; differential drive 1)."""
    allow_horizon_change: bool = False
    """Accept a ``budget.horizon`` other than the task's T (a config check, not a setting)."""
    options: dict = field(default_factory=dict)
    """Overrides of the settings tree, ``{"root_sampling": "per_batch"}`` or
    ``{"dynamics.sghmc_lr": 1e-3}`` (see :func:`resolve`); checked before any work starts."""

    def __post_init__(self) -> None:
        known = self.task in TASK_ROWS and self.profile in PROFILES and self.method in METHODS
        if self.eval_episodes is None and self.task in TASK_ROWS:
            self.eval_episodes = task_row(self.task).eval_episodes
        if self.budget is None and known:
            self.budget = preset_budget(self.task, self.method, self.profile)
        elif isinstance(self.budget, dict):
            self.budget = Budget(**self.budget)

    @property
    def spec(self) -> MethodSpec:
        return METHOD_SPECS[self.method]

    def validate(self) -> ExperimentConfig:
        """Raise ValueError naming the first bad field; return self when all is well."""
        from .envs import TASKS

        check_choice("task", self.task, TASKS)
        check_choice("method", self.method, METHODS)
        check_profile(self.profile)
        if not isinstance(self.experiment, str) or not _plain_name(self.experiment):
            raise ValueError(f"experiment must be one plain folder name (no '/', '..' or empty),"
                             f" got {self.experiment!r}")
        if self.budget is None:
            raise ValueError(f"task {self.task!r} has no preset budget: pass budget=Budget(...)")
        for name in ("horizon", "transitions", "outer", "sim_steps", "inner"):
            check_int(f"budget.{name}", getattr(self.budget, name))
        check_int("budget.holdout", self.budget.holdout, low=0)
        if self.budget.transitions < self.budget.horizon and self.method in MODEL_FREE:
            raise ValueError(f"budget.transitions ({self.budget.transitions}) is shorter than one "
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
        if (self.budget.horizon != task_T and self.task not in V5_TASKS
                and not self.allow_horizon_change):
            raise ValueError(
                f"budget.horizon {self.budget.horizon} differs from task {self.task!r}'s horizon "
                f"{task_T}; set allow_horizon_change=True if you mean it"
            )
        return self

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
# resolution: options -> the tree
# ---------------------------------------------------------------------------------------------
#: Nodes of a method's tree that the method records but does not read: sb3's PPO has its own
#: policy (``MlpPolicy``: its widths, its initial std).
NOT_READ_BY: dict[str, tuple[str, ...]] = {"ppo": ("policy",)}

#: Options a method reads only on some tasks or with some settings: field name -> (task,
#: settings) -> why this run does not read it, or None when it does.
_READ_ONLY_IF: dict[str, typing.Callable[[str, Any], str | None]] = {
    "fd_step": lambda task, s: None if s.trpo.fvp == "finite_difference" else (
        f"fvp is {s.trpo.fvp!r}, and only fvp='finite_difference' takes a finite-difference "
        f"step"),
    "balanced": lambda task, s: None if s.root_sampling != "per_batch" else (
        "root_sampling is 'per_batch', one model for the whole batch: there is no draw to "
        "balance"),
    "terminal_penalty": lambda task, s: None if task in DIFF_DRIVE_GOALS else (
        "only the diff_drive tasks have a terminal penalty"),
    "dynamics_inputs": lambda task, s: None if get_task(task).position_dims else (
        f"ME-TRPO's code hides no position input on {task!r} (its observation has no "
        f"centre-of-mass x, y)"),
}


@functools.cache
def option_fields(method: str) -> dict[str, tuple[str, str, Any]]:
    """Every option ``method`` reads: dotted path -> (node path, field name, declared type).
    Not options: the nested nodes, the fields the method decides (``derived`` metadata), the
    policy fields of the other policy kind (``policy`` metadata) and the nodes of
    :data:`NOT_READ_BY`. Computed once per method (the classes do not change); do not modify
    the returned dict."""
    spec, out = METHOD_SPECS[method], {}
    for node, cls in tree_nodes(method).items():
        if node in NOT_READ_BY.get(method, ()):
            continue
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            if (f.metadata.get("derived") or is_node_type(hints[f.name])
                    or f.metadata.get("policy", spec.policy) != spec.policy):
                continue
            out[f"{node}.{f.name}" if node else f.name] = (node, f.name, hints[f.name])
    return out


def option_names(method: str | None = None) -> list[str]:
    """The options' field names (that ``method`` reads, or of any method), sorted."""
    methods = METHODS if method is None else (method,)
    return sorted({name for m in methods for _, name, _ in option_fields(m).values()})


def _route(key: str, fields: dict[str, tuple[str, str, Any]], method: str) -> str:
    """The dotted path an option names in ``method``'s tree; ValueError naming the problem."""
    if key in fields:
        return key
    matches = [path for path, (_, name, _) in fields.items() if name == key]
    if len(matches) == 1:
        return matches[0]
    if matches:
        raise ValueError(f"option {key!r} is ambiguous for method {method!r}: say "
                         f"{' or '.join(sorted(matches))}")
    leaf = str(key).rsplit(".", 1)[-1]
    owners = [m for m in METHODS if leaf in option_names(m)]
    if owners:
        raise ValueError(f"option {key!r} does not apply to method {method!r} (it applies to "
                         f"{', '.join(owners)})")
    known = sorted({name for _, name, _ in fields.values()})
    hint = difflib.get_close_matches(leaf, known, n=1)
    maybe = f" Did you mean {hint[0]!r}?" if hint else ""
    raise ValueError(f"unknown option {key!r} for method {method!r}: known options are "
                     f"{', '.join(known)}.{maybe}")


def resolve(cfg: ExperimentConfig) -> Settings:
    """The run's complete settings tree (see the module docstring); a ValueError names a bad
    or misplaced option before any work starts."""
    cfg.validate()
    spec, fields = cfg.spec, option_fields(cfg.method)
    names = set(option_names(cfg.method))
    values: dict[str, dict[str, Any]] = defaultdict(dict)
    for key, value in _defaults(cfg).items():
        if key in names:  # a default this tree has no field for is dropped
            node, name, tp = fields[_route(key, fields, cfg.method)]
            values[node][name] = coerce(key, value, tp)
    routed = {key: fields[_route(key, fields, cfg.method)] for key in cfg.options}
    for key, (node, name, tp) in routed.items():
        values[node][name] = coerce(key, cfg.options[key], tp)
    nodes = tree_nodes(cfg.method)
    built = {"policy": PolicyConfig(**values["policy"], kind=spec.policy)}
    built |= {path: cls(**values[path]) for path, cls in nodes.items()
              if path not in ("", "policy")}
    derived = {"online": spec.online} if spec.dynamics is not None else {}
    settings = nodes[""](**values[""], **built, **derived)
    for key, (_, leaf, _) in routed.items():
        why = _READ_ONLY_IF[leaf](cfg.task, settings) if leaf in _READ_ONLY_IF else None
        if why is not None:
            raise ValueError(f"option {key!r} does not apply to method {cfg.method!r} on task "
                             f"{cfg.task!r}: {why}")
    return settings


def resolved_dict(cfg: ExperimentConfig, settings: Settings | None = None) -> dict[str, Any]:
    """What config.json records as ``resolved``: the budget and the full settings tree, as plain
    JSON values (tuples become lists)."""
    settings = resolve(cfg) if settings is None else settings
    doc = {"budget": asdict(cfg.budget), "settings": asdict(settings)}
    return json.loads(json.dumps(doc))


__all__ = [
    "BNNConfig", "Budget", "EnsembleConfig", "EnvOptions", "ExperimentConfig", "METHODS",
    "METHOD_SPECS", "MODEL_FREE", "ModelBasedSettings", "ModelConfig", "ModelFreeSettings",
    "PAPER_TASKS", "PPOConfig", "PolicyConfig", "TASK_ROWS", "option_names",
    "resolve", "resolved_dict",
]

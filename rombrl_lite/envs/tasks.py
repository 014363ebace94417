"""Task knowledge as named, batched, pure torch functions (docs/method.md §6).

Simulated rollouts score fictitious transitions with exactly the functions defined here, so a
learned dynamics model never sees an environment: ``reward_fn(s, a, s_next) -> [B]`` and
``done_fn(s_next) -> [B] bool`` read the observation through the index tables below. This module
imports torch only (no MuJoCo, no gymnasium), so it is cheap to import anywhere.

Observation layouts (index ranges are Python slices ``start:stop``; T = horizon, dt in s):

  swimmer (10, T 200, dt 0.05): com_xy 0:2, qpos[2:] 2:5, comvel_xy 5:7, qvel[2:] 7:10
  snake, backward_snake (14, T 200, dt 0.05): com_xy 0:2, qpos[2:] 2:7, comvel_xy 7:9,
      qvel[2:] 9:14
  half_cheetah (18, T 100, dt 0.01): com_x 0, com_z 1, qpos[2:] 2:9, comvel_x 9, comvel_z 10,
      qvel[2:] 11:18
  hopper, hopper_long (11, T 100 / 500, dt 0.02): com_z 0, qpos[2:] 1:5 (pitch 1), comvel_x 5,
      comvel_z 6, qvel[2:] 7:11
  ant, backward_ant (29, T 100, dt 0.02): com_xyz 0:3, qpos[3:] 3:15 (quaternion 3:7),
      comvel_xyz 15:18, qvel[3:] 18:29
  diff_drive, diff_drive_switched (6, T 200, dt 0.05): x 0, y 1, theta 2, xdot 3, ydot 4,
      thetadot 5
  Swimmer-v5 (10, T 1000, dt 0.04): qpos 0:5, qvel 5:10
  Hopper-v5 (12, T 1000, dt 0.008): qpos 0:6, clip(qvel, -10, 10) 6:12
  HalfCheetah-v5 (18, T 1000, dt 0.05): qpos 0:9, qvel 9:18
  Ant-v5 (107, T 1000, dt 0.05): qpos 0:15, qvel 15:29, clip(cfrc_ext[1:], -1, 1) 29:107

"com" is MuJoCo's ``subtree_com`` of the root body ("torso"), "comvel" its ``subtree_linvel``.
The COM tasks' rewards use the policy action in [-1, 1]^m, clipped to that box first (rllab's
``normalize`` wrapper clipped too, and ME-TRPO's reward asserted ``|a| <= 1``). The v5 rewards
follow gymnasium 1.4.0 exactly, which does not clip the action in its control cost.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from functools import partial
from types import MappingProxyType
from typing import Any

import torch
from torch import Tensor

from rombrl_lite.checks import check_int

RewardFn = Callable[[Tensor, Tensor, Tensor], Tensor]
DoneFn = Callable[[Tensor], Tensor]
TerminalFn = Callable[[Tensor], Tensor]

DIFF_DRIVE_GOALS: Mapping[str, tuple[float, float]] = MappingProxyType(
    {"diff_drive": (6.0, -6.0), "diff_drive_switched": (6.0, 6.0)}
)
"""Goal positions of the goal-switching task (docs/method.md §6): original, then switched. Its
keys are the differential-drive tasks, the only ones with a goal and a terminal penalty."""
V5_TASKS: tuple[str, ...] = ("Swimmer-v5", "Hopper-v5", "HalfCheetah-v5", "Ant-v5")
"""gymnasium's own v5 envs (its observations and rewards; the horizon is the user's choice)."""

TERMINAL_PENALTY_WEIGHT = 5000.0
"""Weight of the optional differential-drive terminal penalty 5000 * ||p_T - p_goal||^2."""
DIFF_DRIVE_CTRL_COST = 0.01
"""Weight of the control cost mean((v, omega)^2) of the goal-switching reward
(docs/method.md §6)."""


@dataclass(frozen=True, eq=False)
class TaskSpec:
    """Everything a model-based learner may know about a task, without the simulator.

    Picklable (the functions are ``functools.partial`` of module-level functions), so specs can
    be sent to worker processes.
    """

    name: str
    """Task name as accepted by ``make_env`` / ``get_task``."""
    horizon: int
    """Episode length T (docs/method.md §6-§7); ``make_env`` truncates with gymnasium TimeLimit."""
    obs_dim: int
    """Observation size."""
    act_dim: int
    """Action size; every task's action space is the box [-1, 1]^act_dim."""
    dt: float
    """Seconds per environment step (MuJoCo timestep x frame_skip, or the Euler step)."""
    reward_fn: RewardFn
    """r(s, a, s') batched: s, s' of shape [..., obs_dim], a of shape [..., act_dim] -> [...]."""
    done_fn: DoneFn
    """Termination from the next observation: [..., obs_dim] -> [...] bool."""
    obs_layout: Mapping[str, slice]
    """Named index ranges of the observation (see the module table)."""
    description: str
    """One paragraph: the reward, the termination and where they come from."""
    terminal_fn: TerminalFn | None = None
    """Extra reward added at step T only (differential drive's optional penalty), else None."""
    reward_dims: tuple[int, ...] = ()
    """The observation dimensions the reward's main term reads from s' (the forward velocity;
    differential drive: x, y; v5: the x position), for the models' per-dimension checks."""
    position_dims: tuple[int, ...] = ()
    """The centre-of-mass position coordinates that ME-TRPO's own code hides from its dynamics
    network (its ``ignore_xy_input``: Swimmer, Snake, Ant x and y; ``ignore_x_input``: Half
    Cheetah x); empty where it hides none."""


def _layout(*parts: tuple[str, int]) -> dict[str, slice]:
    """Consecutive named blocks -> {name: slice} (treat as read-only)."""
    out: dict[str, slice] = {}
    start = 0
    for name, size in parts:
        out[name] = slice(start, start + size)
        start += size
    return out


def _obs_dim(layout: Mapping[str, slice]) -> int:
    return max(s.stop for s in layout.values())


# ----------------------------------------------------------------------------------------------
# Reward and termination functions (module-level, so partial(...) of them pickles for sweeps).
# ----------------------------------------------------------------------------------------------


def never_done(s_next: Tensor) -> Tensor:
    """No termination (Swimmer, Snake, Half Cheetah, Hopper, differential drive)."""
    return torch.zeros(s_next.shape[:-1], dtype=torch.bool, device=s_next.device)


def com_velocity_reward(
    s: Tensor,
    a: Tensor,
    s_next: Tensor,
    *,
    vel_index: int,
    ctrl_cost: float,
    sign: float = 1.0,
    alive_bonus: float = 0.0,
    clip: float | None = None,
) -> Tensor:
    """sign * s'[comvel_x] - ctrl_cost * sum(a^2) + alive_bonus, optionally clipped
    (docs/method.md §6).

    Swimmer/Snake: ctrl_cost 0.005; Half Cheetah: 0.05 and clip 10; Ant: 0.005 and bonus 0.05;
    Backward Snake/Ant: sign -1.
    """
    a = a.clamp(-1.0, 1.0)
    r = sign * s_next[..., vel_index] - ctrl_cost * a.square().sum(-1) + alive_bonus
    return r.clamp(-clip, clip) if clip is not None else r


def hopper_reward(s: Tensor, a: Tensor, s_next: Tensor) -> Tensor:
    """ME-TRPO's Hopper reward (docs/method.md §6), observation indices of the module table.

    s'[5] - 0.005 sum(a^2) - 10 max(0.45 - s'[0], 0) - 10 max(|s'[1]| - 0.2, 0)
    - sum_{k>=2} max(|s'[k]| - 100, 0).
    """
    a = a.clamp(-1.0, 1.0)
    height, pitch, vel = s_next[..., 0], s_next[..., 1], s_next[..., 5]
    return (
        vel
        - 0.005 * a.square().sum(-1)
        - 10.0 * torch.relu(0.45 - height)
        - 10.0 * torch.relu(pitch.abs() - 0.2)
        - torch.relu(s_next[..., 2:].abs() - 100.0).sum(-1)
    )


def ant_done(s_next: Tensor) -> Tensor:
    """Done when com_z = s'[2] leaves [0.2, 1.0] or the observation is not finite (ME-TRPO)."""
    z = s_next[..., 2]
    return ~((z >= 0.2) & (z <= 1.0) & torch.isfinite(s_next).all(-1))


def diff_drive_reward(s: Tensor, a: Tensor, s_next: Tensor, *, goal: tuple[float, float]) -> Tensor:
    """-||goal_xy - s'_xy|| - 0.01 mean(u^2), u = (v, omega) the wheel command (docs/method.md §6).

    As in the original code, the control cost uses the rescaled command u = (v, omega) with
    v = (a_0 + 1) / 2 in [0, 1] and omega = a_1 in [-1, 1], from the policy action a in [-1, 1]^2.
    """
    u = diff_drive_command(a)
    g = torch.as_tensor(goal, dtype=s_next.dtype, device=s_next.device)
    distance = torch.linalg.vector_norm(g - s_next[..., :2], dim=-1)
    return -distance - DIFF_DRIVE_CTRL_COST * u.square().mean(-1)


def diff_drive_command(a: Tensor) -> Tensor:
    """Policy action in [-1, 1]^2 -> (v, omega) in [0, 1] x [-1, 1] (clipped)."""
    a = a.clamp(-1.0, 1.0)
    return torch.stack([(a[..., 0] + 1.0) * 0.5, a[..., 1]], dim=-1)


def diff_drive_terminal(s_next: Tensor, *, goal: tuple[float, float]) -> Tensor:
    """The paper's terminal penalty -5000 ||p_T - p_goal||^2, added at step T when switched on."""
    g = torch.as_tensor(goal, dtype=s_next.dtype, device=s_next.device)
    return -TERMINAL_PENALTY_WEIGHT * (s_next[..., :2] - g).square().sum(-1)


def v5_forward_reward(
    s: Tensor,
    a: Tensor,
    s_next: Tensor,
    *,
    dt: float,
    ctrl_cost: float,
) -> Tensor:
    """Swimmer-v5 / HalfCheetah-v5: (x' - x) / dt - ctrl_cost * sum(a^2); x = qpos[0] = obs[0]."""
    return (s_next[..., 0] - s[..., 0]) / dt - ctrl_cost * a.square().sum(-1)


def hopper_v5_healthy(s_next: Tensor) -> Tensor:
    """Hopper-v5 ``is_healthy`` from the observation: z = s'[1] > 0.7, |angle = s'[2]| < 0.2,
    |s'[2:]| < 100. (The env checks its *unclipped* qvel; the observation clips qvel to +-10, so a
    joint speed above 100 is invisible here: the only case where this can differ.)"""
    z, angle = s_next[..., 1], s_next[..., 2]
    rest = s_next[..., 2:]
    return (z > 0.7) & (angle > -0.2) & (angle < 0.2) & ((rest > -100.0) & (rest < 100.0)).all(-1)


def hopper_v5_reward(s: Tensor, a: Tensor, s_next: Tensor) -> Tensor:
    """Hopper-v5: (x' - x) / 0.008 + healthy(s') - 1e-3 sum(a^2)."""
    healthy = hopper_v5_healthy(s_next).to(s_next.dtype)
    return (s_next[..., 0] - s[..., 0]) / 0.008 + healthy - 1e-3 * a.square().sum(-1)


def hopper_v5_done(s_next: Tensor) -> Tensor:
    """Hopper-v5 terminates when unhealthy."""
    return ~hopper_v5_healthy(s_next)


def ant_v5_healthy(s_next: Tensor) -> Tensor:
    """Ant-v5 ``is_healthy``: finite state and 0.2 <= z = s'[2] <= 1.0."""
    z = s_next[..., 2]
    return torch.isfinite(s_next[..., :29]).all(-1) & (z >= 0.2) & (z <= 1.0)


def ant_v5_reward(s: Tensor, a: Tensor, s_next: Tensor) -> Tensor:
    """Ant-v5: (x' - x) / 0.05 + healthy(s') - 0.5 sum(a^2) - 5e-4 sum(cfrc'^2).

    cfrc' = s'[29:107] are the clipped external contact forces (world body excluded: MuJoCo keeps
    cfrc_ext of the world at zero, so the sum is the env's). Caveat: Ant-v5 measures x from the
    torso ``xpos``, which MuJoCo last computed *before* the final substep of ``mj_step``, while
    obs[0] = qpos[0] is the position after it; the forward term here therefore differs from the
    env's by (lag of one 0.01 s substep) x acceleration: about 1 % of the forward term on average
    (random actions: mean |difference| 0.005, max 0.07). All other terms are exact.
    """
    healthy = ant_v5_healthy(s_next).to(s_next.dtype)
    forward = (s_next[..., 0] - s[..., 0]) / 0.05
    contact = 5e-4 * s_next[..., 29:107].square().sum(-1)
    return forward + healthy - 0.5 * a.square().sum(-1) - contact


def ant_v5_done(s_next: Tensor) -> Tensor:
    """Ant-v5 terminates when unhealthy."""
    return ~ant_v5_healthy(s_next)


# ----------------------------------------------------------------------------------------------
# The registry.
# ----------------------------------------------------------------------------------------------


def _swimmer_layout(n_links: int) -> dict[str, slice]:
    hinges = n_links - 1
    return _layout(("com_xy", 2), ("qpos", 1 + hinges), ("comvel_xy", 2), ("qvel", 1 + hinges))


_HALF_CHEETAH = _layout(
    ("com_x", 1), ("com_z", 1), ("qpos", 7), ("comvel_x", 1), ("comvel_z", 1), ("qvel", 7)
)
_HOPPER = _layout(("com_z", 1), ("qpos", 4), ("comvel_x", 1), ("comvel_z", 1), ("qvel", 4))
_ANT = _layout(("com_xyz", 3), ("qpos", 12), ("comvel_xyz", 3), ("qvel", 11))
_DIFF_DRIVE = _layout(("x", 1), ("y", 1), ("theta", 1), ("xdot", 1), ("ydot", 1), ("thetadot", 1))


def _spec(name: str, layout: dict[str, slice], **fields: object) -> TaskSpec:
    """TaskSpec with obs_dim taken from the layout."""
    return TaskSpec(name=name, obs_dim=_obs_dim(layout), obs_layout=layout, **fields)  # type: ignore[arg-type]


def _swim(name: str, n_links: int, sign: float) -> TaskSpec:
    layout = _swimmer_layout(n_links)
    vel = layout["comvel_xy"].start
    word = "-" if sign < 0 else ""
    return _spec(
        name,
        layout,
        horizon=200,
        act_dim=n_links - 1,
        dt=0.001 * 50,
        reward_fn=partial(com_velocity_reward, vel_index=vel, ctrl_cost=0.005, sign=sign),
        done_fn=never_done,
        reward_dims=(vel,),
        position_dims=(0, 1),
        description=f"{n_links}-link swimmer; r = {word}s'[{vel}] (comvel_x) - 0.005 sum(a^2);"
        " never done.",
    )


def _half_cheetah() -> TaskSpec:
    return _spec(
        "half_cheetah",
        _HALF_CHEETAH,
        horizon=100,
        act_dim=6,
        dt=0.01,
        reward_fn=partial(com_velocity_reward, vel_index=9, ctrl_cost=0.05, clip=10.0),
        done_fn=never_done,
        reward_dims=(9,),
        position_dims=(0,),
        description="r = clip(s'[9] (comvel_x) - 0.05 sum(a^2), -10, 10); never done.",
    )


def _hopper(name: str, horizon: int) -> TaskSpec:
    return _spec(
        name,
        _HOPPER,
        horizon=horizon,
        act_dim=3,
        dt=0.02,
        reward_fn=hopper_reward,
        done_fn=never_done,
        reward_dims=(5,),
        description="r = s'[5] - 0.005 sum(a^2) - 10 max(0.45 - s'[0], 0)"
        " - 10 max(|s'[1]| - 0.2, 0) - sum_{k>=2} max(|s'[k]| - 100, 0); never done.",
    )


def _ant(name: str, sign: float) -> TaskSpec:
    word = "-" if sign < 0 else ""
    return _spec(
        name,
        _ANT,
        horizon=100,
        act_dim=8,
        dt=0.02,
        reward_fn=partial(
            com_velocity_reward, vel_index=15, ctrl_cost=0.005, sign=sign, alive_bonus=0.05
        ),
        done_fn=ant_done,
        reward_dims=(15,),
        position_dims=(0, 1),
        description=f"r = {word}s'[15] (comvel_x) - 0.005 sum(a^2) + 0.05; done when s'[2]"
        " (com_z) is outside [0.2, 1.0] or s' is not finite.",
    )


def _diff_drive(name: str, goal: tuple[float, float] | None, terminal_penalty: bool) -> TaskSpec:
    goal = DIFF_DRIVE_GOALS[name] if goal is None else _check_goal(goal)
    penalty = "; plus -5000 ||p_T - goal||^2 at step T" if terminal_penalty else ""
    return _spec(
        name,
        _DIFF_DRIVE,
        horizon=200,
        act_dim=2,
        dt=0.05,
        reward_fn=partial(diff_drive_reward, goal=goal),
        done_fn=never_done,
        reward_dims=(0, 1),
        description=f"Differential drive to goal {goal}; r = -||goal - s'_xy||"
        f" - 0.01 mean((v, omega)^2){penalty}; never done.",
        terminal_fn=partial(diff_drive_terminal, goal=goal) if terminal_penalty else None,
    )


def _v5(name: str) -> TaskSpec:
    if name == "Swimmer-v5":
        layout, act, dt = _layout(("qpos", 5), ("qvel", 5)), 2, 0.04
        reward, done = partial(v5_forward_reward, dt=dt, ctrl_cost=1e-4), never_done
        text = "r = (s'[0] - s[0]) / 0.04 - 1e-4 sum(a^2); never done."
    elif name == "HalfCheetah-v5":
        layout, act, dt = _layout(("qpos", 9), ("qvel", 9)), 6, 0.05
        reward, done = partial(v5_forward_reward, dt=dt, ctrl_cost=0.1), never_done
        text = "r = (s'[0] - s[0]) / 0.05 - 0.1 sum(a^2); never done."
    elif name == "Hopper-v5":
        layout, act, dt = _layout(("qpos", 6), ("qvel", 6)), 3, 0.008
        reward, done = hopper_v5_reward, hopper_v5_done
        text = "r = (s'[0] - s[0]) / 0.008 + healthy - 1e-3 sum(a^2); done when unhealthy."
    else:
        layout, act, dt = _layout(("qpos", 15), ("qvel", 14), ("cfrc_ext", 78)), 8, 0.05
        reward, done = ant_v5_reward, ant_v5_done
        text = (
            "r = (x' - x) / 0.05 + healthy - 0.5 sum(a^2) - 5e-4 sum(cfrc^2); done when unhealthy."
            " The env's x is the torso xpos lagged by one substep (see ant_v5_reward)."
        )
    return _spec(
        name,
        layout,
        horizon=1000,
        act_dim=act,
        dt=dt,
        reward_fn=reward,
        done_fn=done,
        description=text,
        reward_dims=(0,),
    )


_BUILDERS: dict[str, Callable[[], TaskSpec]] = {
    "swimmer": partial(_swim, "swimmer", 3, 1.0),
    "snake": partial(_swim, "snake", 5, 1.0),
    "backward_snake": partial(_swim, "backward_snake", 5, -1.0),
    "half_cheetah": _half_cheetah,
    "hopper": partial(_hopper, "hopper", 100),
    "hopper_long": partial(_hopper, "hopper_long", 500),
    "ant": partial(_ant, "ant", 1.0),
    "backward_ant": partial(_ant, "backward_ant", -1.0),
    "diff_drive": partial(_diff_drive, "diff_drive", None, False),
    "diff_drive_switched": partial(_diff_drive, "diff_drive_switched", None, False),
    **{name: partial(_v5, name) for name in V5_TASKS},
}

TASKS: tuple[str, ...] = tuple(_BUILDERS)
"""Every task name accepted by ``make_env`` and ``get_task``."""


def check_task_name(name: str) -> str:
    """Return ``name`` if it is a task, else raise ValueError listing the names (with a hint)."""
    if not isinstance(name, str):
        raise TypeError(f"task name must be a str, got {type(name).__name__}: {name!r}")
    if name not in _BUILDERS:
        close = difflib.get_close_matches(name, TASKS, n=1, cutoff=0.5)
        hint = f" Did you mean {close[0]!r}?" if close else ""
        raise ValueError(f"unknown task {name!r}.{hint} Valid names: {', '.join(TASKS)}")
    return name


def _check_goal(goal: tuple[float, float]) -> tuple[float, float]:
    try:
        g = tuple(float(x) for x in goal)
    except TypeError as err:
        raise ValueError(f"goal must be a pair (x, y) of numbers, got {goal!r}") from err
    if len(g) != 2 or not all(math.isfinite(x) for x in g):
        raise ValueError(f"goal must be a finite pair (x, y), got {goal!r}")
    return g  # type: ignore[return-value]


@dataclass(frozen=True)
class EnvOptions:
    """Options of the task itself (:func:`get_task` / ``make_env``), the ``env`` node of a run's
    settings."""

    terminal_penalty: bool = False
    """Goal switching only: add the paper's terminal penalty −5000·‖p_T − goal‖² at step T. The
    original code never applies it; default off."""

    def task_kwargs(self) -> dict[str, Any]:
        return {"terminal_penalty": True} if self.terminal_penalty else {}


def check_horizon(horizon: int | None, default: int) -> int:
    """``horizon`` if a positive int, ``default`` if None, else ValueError."""
    if horizon is None:
        return default
    check_int("horizon", horizon)
    return horizon


def get_task(
    name: str,
    *,
    horizon: int | None = None,
    goal: tuple[float, float] | None = None,
    terminal_penalty: bool = False,
) -> TaskSpec:
    """The TaskSpec of a task (see ``TASKS``), with the same task options as ``make_env``.

    Args:
        name: task name.
        horizon: episode length T; default the paper's (docs/method.md §7) or gymnasium's 1000.
        goal: differential drive only: goal (x, y); default (6, -6), or (6, 6) when switched.
        terminal_penalty: differential drive only: add -5000 ||p_T - p_goal||^2 at step T (the
            paper states it, the original code never applies it; default off).
    """
    check_task_name(name)
    if name not in DIFF_DRIVE_GOALS and (goal is not None or terminal_penalty):
        raise ValueError(
            f"goal / terminal_penalty apply to the diff_drive tasks only, not {name!r}"
        )
    if name in DIFF_DRIVE_GOALS:
        spec = _diff_drive(name, goal, bool(terminal_penalty))
    else:
        spec = _BUILDERS[name]()
    h = check_horizon(horizon, spec.horizon)
    if h == spec.horizon:
        return spec
    return TaskSpec(**{**spec.__dict__, "horizon": h})

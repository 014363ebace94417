"""Environments of the paper (docs/method.md §6), selected by name.

    from rombrl_lite.envs import TASKS, get_task, make_env
    spec = get_task("half_cheetah")        # TaskSpec: horizon, dims, dt, reward_fn, done_fn, layout
    env = make_env("half_cheetah")         # gymnasium.Env, TimeLimit(spec.horizon)

Tasks: the centre-of-mass MuJoCo envs of ME-TRPO (``swimmer``, ``snake``, ``half_cheetah``,
``hopper``, ``hopper_long`` (T = 500), ``ant``, ``backward_snake``, ``backward_ant``; see
``rombrl_lite.envs.com``), differential drive (``diff_drive``, ``diff_drive_switched``; see
``rombrl_lite.envs.diff_drive``) and gymnasium's standard ``Swimmer-v5``, ``Hopper-v5``,
``HalfCheetah-v5``, ``Ant-v5`` with the x(y) position kept in the observation so that the
forward reward is a function of (s, a, s'). Observation layouts: ``rombrl_lite.envs.tasks``.

Importing this package registers the paper's tasks with gymnasium (``GYMNASIUM_IDS``:
``gymnasium.make("rombrl_lite/Hopper-v0")``, ``"rombrl_lite/BackwardSnake-v0"``, ...) and is
cheap otherwise: MuJoCo and gymnasium's MuJoCo envs load inside ``make_env``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from rombrl_lite.envs.tasks import (
    DIFF_DRIVE_GOALS,
    TASKS,
    V5_TASKS,
    EnvOptions,
    TaskSpec,
    get_task,
)

if TYPE_CHECKING:
    import gymnasium as gym

__all__ = ["DIFF_DRIVE_GOALS", "GYMNASIUM_IDS", "TASKS", "V5_TASKS", "EnvOptions", "TaskSpec",
           "get_task", "make_env"]


def make_env(
    name: str,
    *,
    horizon: int | None = None,
    goal: tuple[float, float] | None = None,
    terminal_penalty: bool = False,
    render_mode: str | None = None,
) -> gym.Env:
    """Build a task's environment, truncated at the task horizon by gymnasium's TimeLimit.

    Args:
        name: one of ``TASKS``.
        horizon: episode length T; default ``get_task(name).horizon`` (docs/method.md §7; 1000
            for the v5 envs, gymnasium's registration).
        goal: differential drive only: the goal (x, y) (default (6, -6), or (6, 6) for
            ``diff_drive_switched``).
        terminal_penalty: differential drive only: add -5000 ||p_T - p_goal||^2 at step T.
        render_mode: MuJoCo envs only: gymnasium's render mode.

    The reward the env returns equals ``get_task(name, ...).reward_fn(s, a, s')`` of the same
    options (tests/test_envs.py), except Ant-v5's forward term (see ``tasks.ant_v5_reward``).
    """
    spec = get_task(name, horizon=horizon, goal=goal, terminal_penalty=terminal_penalty)
    import gymnasium as gym
    from gymnasium.wrappers import TimeLimit

    if name in V5_TASKS:
        extra = {}
        if name == "HalfCheetah-v5":  # the same masses without MuJoCo 4's deprecated attribute
            from rombrl_lite.envs.assets import gymnasium_asset, without_settotalmass

            extra["xml_file"] = str(without_settotalmass(gymnasium_asset("half_cheetah.xml")))
        return gym.make(
            name,
            max_episode_steps=spec.horizon,
            exclude_current_positions_from_observation=False,
            render_mode=render_mode,
            **extra,
        )
    return TimeLimit(_base_env(name, spec.horizon, goal, terminal_penalty, render_mode),
                     max_episode_steps=spec.horizon)


def _base_env(name: str, horizon: int, goal=None, terminal_penalty: bool = False,
              render_mode: str | None = None) -> gym.Env:
    """A paper task's env without the TimeLimit (make_env and gymnasium.make add it)."""
    if name in DIFF_DRIVE_GOALS:
        if render_mode is not None:
            raise ValueError(f"diff_drive has no render modes, got render_mode={render_mode!r}")
        from rombrl_lite.envs.diff_drive import DiffDriveEnv

        goal_xy = DIFF_DRIVE_GOALS[name] if goal is None else goal  # validated by get_task
        return DiffDriveEnv(goal_xy, terminal_penalty, horizon)
    from rombrl_lite.envs import com

    builders = {
        "swimmer": lambda: com.SwimmerEnv(3, render_mode=render_mode),
        "snake": lambda: com.SwimmerEnv(5, render_mode=render_mode),
        "backward_snake": lambda: com.SwimmerEnv(5, True, render_mode=render_mode),
        "half_cheetah": lambda: com.HalfCheetahEnv(render_mode=render_mode),
        "hopper": lambda: com.HopperEnv(render_mode=render_mode),
        "hopper_long": lambda: com.HopperEnv(render_mode=render_mode),
        "ant": lambda: com.AntEnv(render_mode=render_mode),
        "backward_ant": lambda: com.AntEnv(True, render_mode=render_mode),
    }
    return builders[name]()


def registered_env(task: str, **options) -> gym.Env:
    """gymnasium's entry point of ``rombrl_lite/<Task>-v0``: the bare env of ``task`` (gymnasium
    adds the TimeLimit of the paper's horizon, its env checker and order enforcing)."""
    spec = get_task(task, goal=options.get("goal"),
                    terminal_penalty=options.get("terminal_penalty", False))
    return _base_env(task, spec.horizon, options.get("goal"),
                     options.get("terminal_penalty", False), options.get("render_mode"))


#: The paper's tasks as gymnasium ids (``gymnasium.make("rombrl_lite/Hopper-v0")``), registered
#: when ``rombrl_lite.envs`` is imported, with the paper's horizon as ``max_episode_steps``.
GYMNASIUM_IDS = {
    task: "rombrl_lite/" + "".join(part.capitalize() for part in task.split("_")) + "-v0"
    for task in TASKS if task not in V5_TASKS
}


def _register() -> None:
    import gymnasium as gym

    for task, env_id in GYMNASIUM_IDS.items():
        if env_id not in gym.registry:
            gym.register(env_id, entry_point="rombrl_lite.envs:registered_env",
                         max_episode_steps=get_task(task).horizon, kwargs={"task": task})


_register()

"""Configs: the paper preset is the appendix table, one settings tree, options checked by type."""

import dataclasses
import typing

import pytest

from rombrl_lite.checks import coerce
from rombrl_lite.config import (
    METHODS,
    MODEL_FREE,
    PAPER_TASKS,
    Budget,
    ExperimentConfig,
    option_names,
    resolve,
    resolved_dict,
)
from rombrl_lite.records import diff_dicts


def test_paper_profile_is_the_appendix_table():
    # docs/method.md §7, transcribed independently of config.py's table.
    expected = {
        "swimmer": (200, 5, 2000, 20, 5000, 100),
        "hopper": (100, 5, 2000, 40, 15000, 100),
        "half_cheetah": (100, 5, 2000, 40, 10000, 100),
        "ant": (100, 25, 4000, 100, 10000, 100),
        "diff_drive": (200, 1, 400, 15, 4000, 50),
        "backward_snake": (200, 5, 2000, 20, 10000, 100),
        "backward_ant": (100, 5, 2000, 30, 10000, 100),
        "hopper_long": (500, 5, 2000, 40, 15000, 100),
    }
    # the original code's held-out transitions on top of the training ones
    holdout = {"diff_drive": 100}
    assert set(PAPER_TASKS) == set(expected)
    for task, (T, scale, rollout, outer, samples, inner) in expected.items():
        cfg = ExperimentConfig(task, "bnn_lstm", profile="paper")
        b = cfg.budget
        assert (b.horizon, b.transitions, b.outer, b.sim_steps, b.inner) == (
            T, rollout, outer, samples, inner), task
        assert b.holdout == holdout.get(task, 1000), task
        assert resolve(cfg).dynamics.scale == scale, task


def test_smoke_and_quick_are_smaller_than_paper():
    for task in PAPER_TASKS:
        paper = ExperimentConfig(task, "bnn_mlp", profile="paper").budget
        for profile in ("smoke", "quick"):
            b = ExperimentConfig(task, "bnn_mlp", profile=profile).budget
            assert b.horizon == paper.horizon
            assert b.outer <= paper.outer and b.sim_steps <= paper.sim_steps \
                and b.inner <= paper.inner
        # quick keeps the paper's data per iteration (real Rollout and held-out, simulated
        # Samples) and cuts only the number of outer and TRPO iterations
        quick = ExperimentConfig(task, "bnn_mlp", profile="quick").budget
        assert (quick.transitions, quick.holdout, quick.sim_steps) == (
            paper.transitions, paper.holdout, paper.sim_steps), task


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (dict(task="hoper", method="bnn_lstm"), "unknown task 'hoper'.*Did you mean 'hopper'"),
        (dict(task="hopper", method="bnn_lsmt"), "unknown method 'bnn_lsmt'.*'bnn_lstm'"),
        (dict(task="hopper", method="bnn_lstm", profile="quik"), "unknown profile 'quik'"),
        (dict(task="hopper", method="trpo", seed=-1), "seed must be a non-negative"),
        (dict(task="hopper", method="trpo", samples_multiplier=0), "samples_multiplier"),
        (dict(task="hopper", method="trpo", samples_multiplier=2.5), "samples_multiplier must be"),
        (dict(task="hopper", method="trpo", eval_episodes=True), "eval_episodes must be"),
        (dict(task="hopper", method="trpo", experiment="../x"), "one plain folder name"),
        (dict(task="hopper", method="trpo", experiment=""), "one plain folder name"),
        (dict(task="hopper", method="trpo",
              budget=Budget(100, 2000, -3, 1000, 10)), r"budget.outer must be .* got -3"),
        (dict(task="hopper", method="trpo",
              budget=Budget(100, 2000, 3, 1000, 10, holdout=-1)), r"budget.holdout must be"),
        (dict(task="hopper", method="trpo",
              budget=Budget(100, 50, 3, 1000, 10)), r"budget.transitions \(50\) is shorter"),
        (dict(task="hopper", method="trpo",
              budget=Budget(500, 2000, 3, 1000, 10)), r"horizon 500 differs .* 100"),
    ],
)
def test_bad_configs_name_the_problem(kwargs, message):
    with pytest.raises(ValueError, match=message):
        ExperimentConfig(**kwargs).validate()


def test_round_trip_and_unknown_fields():
    cfg = ExperimentConfig("swimmer", "me_trpo", profile="smoke", seed=3)
    again = ExperimentConfig.from_dict(cfg.to_dict())
    assert again == cfg
    with pytest.raises(ValueError, match=r"unknown config field\(s\) \['sede'\]"):
        ExperimentConfig.from_dict({**cfg.to_dict(), "sede": 1})


def test_run_dir_layout(tmp_path):
    cfg = ExperimentConfig("hopper", "bnn_mlp", seed=2, samples_multiplier=5)
    assert cfg.run_dir(tmp_path) == tmp_path / "forward" / "hopper" / "bnn_mlp_x5" / "seed2"


def _literal_defaults(path):
    """(function, parameter, default) for every keyword default of a file's functions that is
    a literal (a constant, or a tuple of constants), not a name."""
    import ast

    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            args = node.args
            positional = args.posonlyargs + args.args
            pairs = list(zip(positional[len(positional) - len(args.defaults):], args.defaults,
                             strict=True)) + list(zip(args.kwonlyargs, args.kw_defaults,
                                                      strict=True))
            for arg, default in pairs:
                if default is not None and all(isinstance(n, (ast.Constant, ast.Tuple, ast.Load))
                                               for n in ast.walk(default)):
                    out.append((node.name, arg.arg, ast.literal_eval(default)))
    return out


def test_every_setting_is_declared_once_and_recorded():
    """A setting's default is declared in one place: no function of the package repeats it as a
    literal keyword default under the setting's name (a default that is the setting's own
    value refers to one named constant, e.g. rollout.NOISE_SCALE); False and None are exempt (an
    option switched off, or not given, is no value of the paper's). And the resolved tree
    records the profile's model size, the task's facts and the options."""
    from pathlib import Path

    import rombrl_lite
    from rombrl_lite import config

    declared = {}
    for method in METHODS:
        for cls in config.tree_nodes(method).values():
            for f in dataclasses.fields(cls):
                if f.default is not dataclasses.MISSING:
                    declared[f.name] = f.default
    package = Path(rombrl_lite.__file__).parent
    repeated = [(str(path.relative_to(package)), fn, name, value)
                for path in sorted(package.rglob("*.py"))
                for fn, name, value in _literal_defaults(path)
                if name in declared and value == declared[name] and value is not False
                and value is not None]
    assert not repeated, repeated
    # the horizon has one owner, the task: the budget takes it from there
    from rombrl_lite.envs import get_task
    for task in config.TASK_ROWS:
        assert ExperimentConfig(task, "bnn_mlp", "paper").budget.horizon == \
            get_task(config.paper_row(task)).horizon
    assert not any(f.name == "horizon" for f in dataclasses.fields(config.TaskRow))
    # the resolved tree records the profile's model size, the task facts and the options
    doc = resolved_dict(ExperimentConfig("hopper", "bnn_mlp", "quick", options={"grad_clip": 10}))
    dyn = doc["settings"]["dynamics"]
    assert dyn["hidden"] == [256, 256] and dyn["sghmc_lr"] == 1e-3 and dyn["grad_clip"] == 10.0
    assert doc["budget"]["holdout"] == 1000


def test_the_literal_default_finder_finds_a_repeated_default(tmp_path):
    path = tmp_path / "m.py"
    path.write_text("X = 3.0\ndef f(a, noise_scale=3.0, b=X, *, hidden=(8, 8), c=None):\n"
                    "    pass\n")
    assert _literal_defaults(path) == [("f", "noise_scale", 3.0), ("f", "hidden", (8, 8)),
                                       ("f", "c", None)]


def _task_fact_copies(path, tasks):
    """Places in a file that restate which tasks form a group: a tuple, list or set literal of
    two or more task names, or a test of a name's prefix that some task name has
    (``name.startswith("diff_drive")``). Such a group is a fact of the tasks' module."""
    import ast

    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, (ast.Tuple, ast.List, ast.Set)) and len(node.elts) >= 2 and all(
                isinstance(e, ast.Constant) and e.value in tasks for e in node.elts):
            out.append((node.lineno, "group", tuple(e.value for e in node.elts)))
        if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                and node.func.attr == "startswith" and node.args
                and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)
                and any(t.startswith(node.args[0].value) for t in tasks)):
            out.append((node.lineno, "prefix", node.args[0].value))
    return out


def test_task_groups_are_declared_once_in_the_tasks_module(tmp_path):
    """Which tasks are gymnasium's v5 envs (their horizon the user's) and which have a goal and
    a terminal penalty is declared once, in rombrl_lite/envs/tasks.py (``V5_TASKS``,
    ``DIFF_DRIVE_GOALS``); no other module lists those groups again or tests a name's prefix."""
    from pathlib import Path

    import rombrl_lite
    from rombrl_lite.envs import TASKS

    probe = tmp_path / "m.py"
    probe.write_text("A = ('hopper', 'ant')\nB = 'x'.startswith('diff')\nC = ('cuda', 'ant')\n"
                     "D = 'x'.startswith('~')\n")
    assert _task_fact_copies(probe, TASKS) == [(1, "group", ("hopper", "ant")), (2, "prefix",
                                                                                 "diff")]
    package = Path(rombrl_lite.__file__).parent
    owner = package / "envs" / "tasks.py"
    copies = [(str(path.relative_to(package)), *where)
              for path in sorted(package.rglob("*.py")) if path != owner
              for where in _task_fact_copies(path, TASKS)]
    assert not copies, copies


def test_options_are_dotted_paths_or_unambiguous_names():
    dotted = resolve(ExperimentConfig("hopper", "bnn_mlp", "smoke",
                                      options={"dynamics.sghmc_lr": 5e-4, "policy.init_std": 0.5,
                                               "sim_refill": False}))
    flat = resolve(ExperimentConfig("hopper", "bnn_mlp", "smoke",
                                    options={"sghmc_lr": 5e-4, "init_std": 0.5,
                                             "sim_refill": False}))
    assert dotted == flat and dotted.dynamics.sghmc_lr == 5e-4 and dotted.policy.init_std == 0.5
    with pytest.raises(ValueError, match=r"option 'trpo.sghmc_lr' does not apply to method "
                                         r"'bnn_mlp'"):
        resolve(ExperimentConfig("hopper", "bnn_mlp", "smoke", options={"trpo.sghmc_lr": 1e-3}))
    with pytest.raises(ValueError, match=r"option 'dynamics.sghmc_lr' must be a number"):
        resolve(ExperimentConfig("hopper", "bnn_mlp", "smoke",
                                 options={"dynamics.sghmc_lr": "fast"}))


def test_a_name_two_fields_share_must_be_given_as_a_path(monkeypatch):
    from rombrl_lite import config

    fields = {"dynamics.scale": ("dynamics", "scale", float), "trpo.scale": ("trpo", "scale",
                                                                             float)}
    with pytest.raises(ValueError, match=r"option 'scale' is ambiguous for method 'bnn_mlp': "
                                         r"say dynamics.scale or trpo.scale"):
        config._route("scale", fields, "bnn_mlp")
    assert config._route("trpo.scale", fields, "bnn_mlp") == "trpo.scale"


def _example(annotation):
    """A valid value of an option's declared type."""
    if typing.get_origin(annotation) is not tuple and typing.get_args(annotation):
        annotation = [a for a in typing.get_args(annotation) if a is not type(None)][0]
    return {bool: True, int: 3, float: 0.5, str: "x"}.get(annotation, (8, 8))


@pytest.mark.parametrize("method", METHODS)
def test_every_option_is_checked_against_its_declared_type(method):
    """One rule for every option of every method: wrong types are refused, naming the option."""
    from rombrl_lite import config

    for _, name, tp in config.option_fields(method).values():
        plain = [tp] if typing.get_origin(tp) is tuple else (
            [a for a in typing.get_args(tp) if a is not type(None)] or [tp])
        if plain[0] is bool:
            bad = ["false-ish", 0, 1.0, "no"]
        elif plain[0] in (int, float):
            bad = [True, "abc", [1]]
        elif plain[0] is str:
            bad = [5, True]
        else:  # tuple[int, ...]
            bad = [5, "256", [1.5], []]
        for value in bad:
            with pytest.raises(ValueError, match=f"option '{name}'"):
                coerce(name, value, tp)
        assert coerce(name, _example(tp), tp) is not None or _example(tp) is None


def test_bool_options_accept_only_true_and_false():
    hint = bool
    assert coerce("sample_noise", "false", hint) is False
    assert coerce("sample_noise", "True", hint) is True
    for bad in ("no", "0", "", 0):
        with pytest.raises(ValueError, match="must be true or false"):
            coerce("sample_noise", bad, hint)
    with pytest.raises(ValueError, match="must be true or false"):
        resolve(ExperimentConfig("hopper", "bnn_mlp", "smoke", options={"sample_noise": "no"}))
    with pytest.raises(ValueError, match="option 'sghmc_lr' must be a number, got True"):
        resolve(ExperimentConfig("hopper", "bnn_mlp", "smoke", options={"sghmc_lr": True}))
    with pytest.raises(ValueError, match="option 'hidden' must be a list of ints"):
        resolve(ExperimentConfig("hopper", "bnn_mlp", "smoke", options={"hidden": 5}))
    with pytest.raises(ValueError, match="option 'transfer_from' must be a string"):
        resolve(ExperimentConfig("hopper", "bnn_mlp", "smoke", options={"transfer_from": 123}))
    off = resolve(ExperimentConfig("hopper", "bnn_mlp", "smoke", options={"output_clip": "none"}))
    assert off.dynamics.output_clip is None


def test_option_names_per_method():
    assert "burn_in" in option_names("bnn_mlp") and "burn_in" not in option_names("me_trpo")
    assert "members" in option_names("online_me_trpo")
    for method in MODEL_FREE:
        assert "root_sampling" not in option_names(method)
    assert "ppo_epochs" in option_names("ppo") and "max_kl" in option_names("trpo")
    # what the method decides is recorded in the tree but is no option
    for derived in ("online", "kind", "residual"):
        assert derived not in option_names()


def test_diff_dicts_names_the_differing_leaves():
    old = {"a": 1, "b": {"c": [1, 2], "d": "x"}}
    new = {"a": 1, "b": {"c": [1, 3], "d": "x", "e": 0}}
    assert diff_dicts(old, new) == [("b.c", [1, 2], [1, 3]), ("b.e", "<missing>", 0)]
    assert diff_dicts(old, old) == []


@pytest.mark.parametrize(
    ("method", "task", "options", "message"),
    [
        ("me_trpo", "hopper", {"lstm_units": 16}, r"'lstm_units' does not apply to method "
                                                  r"'me_trpo' \(it applies to bnn_lstm"),
        ("trpo", "hopper", {"lstm_units": 16}, "'lstm_units' does not apply to method 'trpo'"),
        ("bnn_lstm", "hopper", {"mlp_hidden": [8]}, "'mlp_hidden' does not apply to method "
                                                    "'bnn_lstm'"),
        ("online_bnn_lstm", "hopper", {"mlp_hidden": [8]}, "'mlp_hidden' does not apply"),
        ("ppo", "hopper", {"mlp_hidden": [8]}, "'mlp_hidden' does not apply to method 'ppo'"),
        ("ppo", "hopper", {"init_std": 0.5}, "'init_std' does not apply to method 'ppo'"),
        ("ppo", "hopper", {"terminal_penalty": True}, "'terminal_penalty' does not apply to "
                                                      "method 'ppo' on task 'hopper'"),
        ("bnn_mlp", "hopper", {"fd_step": 0.01}, r"'fd_step' does not apply to method 'bnn_mlp' "
                                                 r"on task 'hopper'.*fvp is 'exact'"),
        ("trpo", "hopper", {"fd_step": 0.01}, "'fd_step' does not apply to method 'trpo'"),
        ("online_me_trpo", "hopper", {"root_sampling": "per_batch", "balanced": False},
         "'balanced' does not apply to method 'online_me_trpo'.*root_sampling is 'per_batch'"),
        ("bnn_mlp", "hopper", {"terminal_penalty": False}, "'terminal_penalty' does not apply "
                                                           "to method 'bnn_mlp' on task 'hopper'"),
        ("trpo", "Hopper-v5", {"terminal_penalty": True}, "on task 'Hopper-v5'"),
    ],
)
def test_options_the_run_does_not_read_are_refused(method, task, options, message):
    with pytest.raises(ValueError, match=message):
        resolve(ExperimentConfig(task, method, "smoke", options=options))


@pytest.mark.parametrize("method", METHODS)
def test_every_option_of_a_method_is_read_into_its_tree(method):
    """option_names(method) is what the method accepts: each option, given (at its resolved
    value, where the run reads it: fd_step with fvp=finite_difference, on diff_drive, whose
    terminal penalty is an option; dynamics_inputs on Swimmer, which has position inputs), is
    accepted and lands in the recorded tree."""
    for name in option_names(method):
        options = {name: None}
        if name == "fd_step":
            options["fvp"] = "finite_difference"
        task = "swimmer" if name == "dynamics_inputs" else "diff_drive"
        base = resolved_dict(ExperimentConfig(task, method, "smoke",
                                              options={k: v for k, v in options.items()
                                                       if k != name}))
        options[name] = _leaf(base["settings"], name)
        doc = resolved_dict(ExperimentConfig(task, method, "smoke", options=options))
        assert doc == base, name


def _leaf(tree: dict, name: str):
    """The value of the leaf called ``name`` in a resolved settings tree."""
    for key, value in tree.items():
        if key == name:
            return value
        if isinstance(value, dict) and (found := _leaf(value, name)) is not None:
            return found
    return None


def test_samples_multiplier_is_refused_where_nothing_reads_it():
    for method in MODEL_FREE:
        with pytest.raises(ValueError, match=f"samples_multiplier applies to the model-based "
                                             f"methods only.*'{method}'"):
            ExperimentConfig("hopper", method, samples_multiplier=5).validate()
    assert ExperimentConfig("hopper", "trpo", samples_multiplier=1).validate()


def test_every_committed_run_config_still_resolves_to_its_recorded_tree():
    """The option checks refuse nothing that a committed results folder holds: every
    results/**/config.json of a run resolves to the settings tree it records (a field added
    since at its default aside), so the folders are re-used, not refused."""
    from pathlib import Path

    from rombrl_lite.records import added_since, unread_settings
    from rombrl_lite.results import read_config

    root = Path(__file__).resolve().parent.parent / "results"
    checked = 0
    for path in sorted(root.rglob("config.json")):
        doc = read_config(path.parent) if '"config"' in path.read_text() else None
        if doc is None:  # notebook 03's own runs: no run config
            continue
        cfg = ExperimentConfig.from_dict(doc["config"])
        diffs = [d for d in diff_dicts(doc["resolved"], resolved_dict(cfg), "resolved")
                 if not added_since(*d[1:], d[0])
                 and not d[0].startswith(unread_settings(cfg.method))]
        assert not diffs, (path, diffs)
        checked += 1
    assert checked >= 190


@pytest.mark.parametrize("method", ["online_bnn_lstm", "me_trpo", "trpo"])
def test_quick_keeps_the_behaviour_of_its_committed_runs_and_the_others_the_original_rules(
        method):
    """The original code's rules of 2026-12-21 are the defaults (smoke, paper); quick keeps the
    behaviour its committed runs were made with, for every method that reads the setting."""
    from rombrl_lite.config import BEFORE_ORIGINAL_RULES
    from rombrl_lite.records import added_since, declared_default

    def leaves(settings):
        flat = {}
        for path, node in (("", settings), ("policy.", settings.policy),
                           ("dynamics.", getattr(settings, "dynamics", None)),
                           ("trpo.", getattr(settings, "trpo", None))):
            if node is not None:
                flat |= {f.name: (path + f.name, getattr(node, f.name))
                         for f in dataclasses.fields(node)}
        return flat

    for profile in ("smoke", "quick", "paper"):
        got = leaves(resolve(ExperimentConfig("ant", method, profile)))
        for name, before in BEFORE_ORIGINAL_RULES.items():
            if name not in got:
                continue  # a setting this method does not have (trpo: no dynamics)
            path, value = got[name]
            if profile == "quick":
                assert value == before, (profile, name)
            else:
                assert value == declared_default(f"resolved.settings.{path}") != before, \
                    (profile, name)
    # a stored config without the field ran with the old behaviour: quick's, not paper's
    assert added_since("<missing>", False, "resolved.settings.sim_refill")
    assert not added_since("<missing>", True, "resolved.settings.sim_refill")
    assert added_since("<missing>", "torch", "resolved.settings.policy.policy_init")
    # an explicit option still wins over the profile
    quick = resolve(ExperimentConfig("ant", "online_bnn_mlp", "quick",
                                     options={"sim_refill": True, "policy_init": "xavier"}))
    assert quick.sim_refill and quick.policy.policy_init == "xavier"

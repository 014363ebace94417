"""Configs: the paper preset is the appendix table; bad configs fail naming the field."""

import pytest

from rombrl_lite.config import PAPER_TABLE, Budget, ExperimentConfig


def test_paper_profile_is_the_appendix_table():
    # PAPER.md section 7, transcribed independently of config.py's table.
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
    assert set(PAPER_TABLE) == set(expected)
    for task, (T, scale, rollout, outer, samples, inner) in expected.items():
        b = ExperimentConfig(task, "bnn_lstm", profile="paper").budget
        assert (b.horizon, b.scale, b.rollout, b.outer, b.samples, b.inner) == (
            T, scale, rollout, outer, samples, inner), task


def test_smoke_and_quick_are_smaller_than_paper():
    for task in PAPER_TABLE:
        paper = ExperimentConfig(task, "bnn_mlp", profile="paper").budget
        for profile in ("smoke", "quick"):
            b = ExperimentConfig(task, "bnn_mlp", profile=profile).budget
            assert b.horizon == paper.horizon and b.scale == paper.scale
            assert b.outer <= paper.outer and b.samples <= paper.samples and b.inner <= paper.inner
        # quick keeps the paper's data per iteration (real Rollout, simulated Samples) and cuts
        # only the number of outer and TRPO iterations
        quick = ExperimentConfig(task, "bnn_mlp", profile="quick").budget
        assert (quick.rollout, quick.samples) == (paper.rollout, paper.samples), task
        assert (quick.outer, quick.inner) == (8, 20), task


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
        (dict(task="hopper", method="trpo",
              budget=Budget(100, 2000, -3, 1000, 10, 5.0)), r"budget.outer must be .* got -3"),
        (dict(task="hopper", method="trpo",
              budget=Budget(100, 2000, 3, 1000, 10, 0.0)), r"budget.scale must be > 0"),
        (dict(task="hopper", method="trpo",
              budget=Budget(100, 50, 3, 1000, 10, 5.0)), r"budget.rollout \(50\) is shorter"),
        (dict(task="hopper", method="trpo",
              budget=Budget(500, 2000, 3, 1000, 10, 5.0)), r"horizon 500 differs .* 100"),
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

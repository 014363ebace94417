"""Every method of config.METHODS: runs, counts real steps, is deterministic, resumes exactly."""

import io
import math

import pytest
import torch

from rombrl_lite.algorithms import build, me_trpo, model_based_settings, rombrl
from rombrl_lite.config import METHODS, MODEL_FREE, ExperimentConfig

TASK = "half_cheetah"  # T = 100, never terminates: the real-step count is a known answer
TIMES = ("collect_s", "fit_s", "sim_s", "trpo_s", "eval_s")
_ALL = ("real_steps", "eval_return_mean", "eval_return_std", "policy_iters", "trpo_s", "eval_s")
_MODEL = ("model_nll", "model_mse", "best_model_return", "train_return_mean", "collect_s",
          "fit_s", "sim_s")
#: The columns each method must fill with finite numbers (the others are NaN: no model, or
#: sb3 collecting inside ``learn``).
FINITE = {"bnn_lstm": _ALL + _MODEL, "bnn_mlp": _ALL + _MODEL, "me_trpo": _ALL + _MODEL,
          "trpo": _ALL + ("train_return_mean", "collect_s"), "ppo": _ALL}


def cfg(method, **kw):
    return ExperimentConfig(TASK, method, "smoke", seed=3, eval_episodes=2, **kw)


def results(row):
    """The row without its timings (those differ from run to run)."""
    return {k: v for k, v in row.items() if k not in TIMES}


def assert_same(a, b):
    assert a.keys() == b.keys()
    for k in a:
        both_nan = isinstance(a[k], float) and math.isnan(a[k]) and math.isnan(b[k])
        assert both_nan or a[k] == b[k], f"{k}: {a[k]} != {b[k]}"


def round_trip(state):
    """What experiment.run does to a state: torch.save, then a weights_only load."""
    buf = io.BytesIO()
    torch.save(state, buf)
    buf.seek(0)
    return torch.load(buf, weights_only=True)


@pytest.mark.parametrize("method", METHODS)
def test_method_runs_counts_steps_is_deterministic_and_resumes(method):
    global_rng = torch.get_rng_state()
    algo = build(cfg(method))
    rows = [algo.iterate(), algo.iterate()]
    assert torch.equal(torch.get_rng_state(), global_rng), "a method used torch's global RNG"

    # 2 episodes of 100 collected + 2 evaluation episodes of 100, per iteration
    assert [r["real_steps"] for r in rows] == [400, 800]
    for r in rows:
        for k in FINITE[method]:
            assert math.isfinite(r[k]), f"{method}: {k} = {r[k]}"
        assert r["policy_iters"] >= 1
    if method not in MODEL_FREE:
        assert len(algo.models) == (2 if method == "me_trpo" else 4)  # smoke k
        assert algo.x.shape[0] == 200 and algo.starts.shape[0] == 2, "one of two episodes held out"

    # same seed, fresh object: the same first row; resumed from its state: the same second row
    again = build(cfg(method))
    assert_same(results(again.iterate()), results(rows[0]))
    state = round_trip(again.state_dict())
    resumed = build(cfg(method))
    resumed.load_state_dict(state)
    assert_same(results(resumed.iterate()), results(rows[1]))


def test_unknown_and_misplaced_options_raise_before_work():
    with pytest.raises(ValueError, match="root_samplin"):
        build(cfg("bnn_mlp", options={"root_samplin": "per_batch"}))
    with pytest.raises(ValueError, match="'members'"):
        build(cfg("bnn_lstm", options={"members": 3}))  # an ensemble option
    with pytest.raises(ValueError, match="'burn_in'"):
        build(cfg("me_trpo", options={"burn_in": 10}))  # a BNN option
    with pytest.raises(ValueError, match="root_sampling"):
        build(cfg("me_trpo", options={"root_sampling": "per_episode"}))
    with pytest.raises(ValueError, match="burn_in"):
        build(cfg("bnn_mlp", options={"burn_in": -1}))
    with pytest.raises(ValueError, match="rollout_dtype"):
        build(cfg("bnn_mlp", options={"rollout_dtype": "float16"}))
    with pytest.raises(ValueError, match="holdout"):
        build(cfg("bnn_mlp", options={"holdout": 1.0}))
    with pytest.raises(ValueError, match="posterior_update.*'onlin'"):
        build(cfg("bnn_mlp", options={"posterior_update": "onlin"}))
    with pytest.raises(ValueError, match="'posterior_update'"):
        build(cfg("me_trpo", options={"posterior_update": "online"}))  # a BNN option
    for method in MODEL_FREE:
        with pytest.raises(ValueError, match="root_sampling"):
            build(cfg(method, options={"root_sampling": "per_batch"}))
    with pytest.raises(TypeError):
        build({"task": TASK})


def test_options_reach_the_loop():
    algo = build(cfg("me_trpo", options={"members": 3, "rollout_dtype": "bfloat16",
                                         "root_sampling": "per_batch"}))
    row = algo.iterate()
    assert len(algo.models) == 3 and math.isfinite(row["best_model_return"])


def test_settings_follow_the_paper_and_the_profile():
    paper = model_based_settings(ExperimentConfig("hopper", "bnn_lstm", "paper"))
    assert (paper.hidden, paper.activation, paper.num_samples) == ((1024, 1024), "relu", 20)
    assert (paper.adam_steps, paper.burn_in, paper.thinning) == (3000, 3000, 200)
    assert paper.sghmc_lr == 1e-3 and paper.root_sampling == "per_trajectory"  # Hopper
    assert model_based_settings(ExperimentConfig("ant", "bnn_mlp", "paper")).sghmc_lr == 2e-3
    me = model_based_settings(ExperimentConfig("swimmer", "me_trpo", "paper"))
    assert me.members == 5 and me.adam_steps == 3000
    drive = model_based_settings(ExperimentConfig("diff_drive", "bnn_mlp", "quick"))
    assert (drive.hidden, drive.activation) == ((100, 100), "tanh")
    quick = model_based_settings(ExperimentConfig("hopper", "bnn_mlp", "quick",
                                                  options={"root_sampling": "per_batch"}))
    assert quick.hidden == (256, 256) and quick.num_samples == 20
    assert quick.root_sampling == "per_batch"


def test_named_entry_points_build_their_own_methods_only():
    from rombrl_lite.bnn import BNN
    from rombrl_lite.ensemble import Ensemble

    assert isinstance(rombrl(cfg("bnn_lstm")).dynamics, BNN)
    assert rombrl(cfg("bnn_mlp")).policy.recurrent is False
    assert isinstance(me_trpo(cfg("me_trpo")).dynamics, Ensemble)
    with pytest.raises(ValueError, match=r"rombrl\(cfg\) runs method bnn_lstm or bnn_mlp, got 'me"):
        rombrl(cfg("me_trpo"))
    with pytest.raises(ValueError, match=r"me_trpo\(cfg\) runs method me_trpo, got 'ppo'"):
        me_trpo(cfg("ppo"))


def test_online_posterior_update_runs_differs_from_offline_and_resumes():
    online = build(cfg("bnn_lstm", options={"posterior_update": "online"}))
    rows = [online.iterate(), online.iterate()]
    assert online.n_old == 100 and online.x.shape[0] == 200  # D_l, then D_l ∪ D_new
    offline = build(cfg("bnn_lstm"))
    first, second = offline.iterate(), offline.iterate()
    assert_same(results(rows[0]), results(first))  # iteration 0 is an ordinary fit
    assert rows[1]["model_nll"] != second["model_nll"]  # iteration 1 took the online path
    # the previous samples are checkpointed (weights_only) and used after a resume
    again = build(cfg("bnn_lstm", options={"posterior_update": "online"}))
    again.iterate()
    state = round_trip(again.state_dict())
    assert state["models"] is not None
    resumed = build(cfg("bnn_lstm", options={"posterior_update": "online"}))
    resumed.load_state_dict(state)
    assert_same(results(resumed.iterate()), results(rows[1]))

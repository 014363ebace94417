"""Every method of config.METHODS: runs, counts real steps, is deterministic, resumes exactly."""

import io
import math

import pytest
import torch

from rombrl_lite.config import METHODS, MODEL_FREE, ExperimentConfig, resolve
from rombrl_lite.experiment import make_algorithm as build

TASK = "half_cheetah"  # T = 100, never terminates: the real-step count is a known answer
TIMES = ("collect_s", "fit_s", "check_s", "sim_s", "score_s", "trpo_s", "eval_s")
_ALL = ("train_transitions", "real_steps", "eval_return_mean", "eval_return_std",
        "train_return_mean", "policy_iters", "trpo_s", "eval_s", "eval_len_mean",
        "eval_done_frac")
_MODEL = ("model_nll", "model_mse", "best_model_return", "collect_s", "fit_s", "check_s",
          "sim_s", "score_s", "ev1_mean", "ev1_reward", "err_h1", "err_h10", "err_h30",
          "spread_ratio_h1", "spread_ratio_h10", "sim_out_of_range", "policy_resets",
          "sim_done_frac", "sim_episodes", "sim_oor_d0", "sim_oor_d17")
#: The columns each method must fill with finite numbers (the others are NaN: no model).
FINITE = {m: _ALL + (() if m in MODEL_FREE else _MODEL) for m in METHODS}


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

    # smoke: 100 training + 100 held-out transitions (2 episodes) + 2 evaluation episodes of
    # 100 per model-based iteration; model-free: 2 training episodes + 2 evaluation episodes
    assert [r["real_steps"] for r in rows] == [400, 800]
    per_iteration = 200 if method in MODEL_FREE else 100
    assert [r["train_transitions"] for r in rows] == [per_iteration, 2 * per_iteration]
    for r in rows:
        for k in FINITE[method]:
            assert math.isfinite(r[k]), f"{method}: {k} = {r[k]}"
        assert r["policy_iters"] >= 1
        # Half Cheetah never terminates: full evaluation episodes, and (smoke: Samples = 4 T)
        # 4 simulated trajectories per TRPO batch, none ended by a done rule
        assert (r["eval_len_mean"], r["eval_done_frac"]) == (100, 0)
        if method not in MODEL_FREE:
            assert (r["sim_episodes"], r["sim_done_frac"]) == (4, 0)
            assert "sim_oor_d17" in r and "sim_oor_d18" not in r  # one per state coordinate
    if method not in MODEL_FREE:
        assert len(algo.models) == (2 if "me_trpo" in method else 4)  # smoke k
        assert algo.x.shape[0] == 200 and algo.starts.shape[0] == 2, "one of two episodes held out"

    # same seed, fresh object: the same first row; resumed from its state: the same second row
    again = build(cfg(method))
    assert_same(results(again.iterate()), results(rows[0]))
    state = round_trip(again.state_dict())
    resumed = build(cfg(method))
    resumed.load_state_dict(state)
    assert_same(results(resumed.iterate()), results(rows[1]))


@pytest.mark.parametrize("method", ["bnn_mlp", "trpo"])
def test_the_original_baseline_order_carries_over_iterations_and_resumes(method):
    """baseline_fit=previous_batch (the default): one baseline for the run, in the checkpoint; a
    resumed run scores its next batch with the same fit, so its row is the uninterrupted
    run's. this_batch keeps no baseline."""
    options = {"baseline_fit": "previous_batch"}
    algo = build(cfg(method, options=options))
    first = algo.iterate()
    assert algo.baseline is not None and algo.baseline.coeffs is not None
    state = round_trip(algo.state_dict())
    second = algo.iterate()
    resumed = build(cfg(method, options=options))
    resumed.load_state_dict(state)
    assert torch.equal(resumed.baseline.coeffs, state["baseline"]["coeffs"])
    assert_same(results(resumed.iterate()), results(second))
    assert build(cfg(method)).baseline is not None  # the default
    today = build(cfg(method, options={"baseline_fit": "this_batch"}))
    assert today.baseline is None and "baseline" not in today.state_dict()
    today.iterate()  # the same data; V fitted on the batch instead of V = 0: another policy
    ours, theirs = today.policy.state_dict(), build(cfg(method, options=options))
    theirs.iterate()
    assert any(not torch.equal(v, theirs.policy.state_dict()[k]) for k, v in ours.items())
    assert math.isfinite(first["eval_return_mean"])


def test_unknown_and_misplaced_options_raise_before_work():
    with pytest.raises(ValueError, match="root_samplin"):
        build(cfg("bnn_mlp", options={"root_samplin": "per_batch"}))
    with pytest.raises(ValueError, match="'members' does not apply to method 'bnn_lstm'"):
        build(cfg("bnn_lstm", options={"members": 3}))  # an ensemble option
    with pytest.raises(ValueError, match="'burn_in' does not apply to method 'me_trpo'"):
        build(cfg("me_trpo", options={"burn_in": 10}))  # a BNN option
    with pytest.raises(ValueError, match="unknown root_sampling 'per_episode'"):
        build(cfg("me_trpo", options={"root_sampling": "per_episode"}))
    with pytest.raises(ValueError, match="burn_in"):
        build(cfg("bnn_mlp", options={"burn_in": -1}))
    with pytest.raises(ValueError, match="rollout_dtype"):
        build(cfg("bnn_mlp", options={"rollout_dtype": "float16"}))
    with pytest.raises(ValueError, match="unknown option 'holdout'"):
        build(cfg("bnn_mlp", options={"holdout": 1.0}))  # a budget field, not an option
    for method in MODEL_FREE:
        with pytest.raises(ValueError, match="'root_sampling' does not apply"):
            build(cfg(method, options={"root_sampling": "per_batch"}))
    with pytest.raises(TypeError):
        build({"task": TASK})


def test_options_reach_the_loop():
    algo = build(cfg("me_trpo", options={"members": 3, "rollout_dtype": "bfloat16",
                                         "root_sampling": "per_batch"}))
    row = algo.iterate()
    assert len(algo.models) == 3 and math.isfinite(row["best_model_return"])


def test_settings_follow_the_paper_and_the_profile():
    paper = resolve(ExperimentConfig("hopper", "bnn_lstm", "paper"))
    d = paper.dynamics
    assert (d.hidden, d.activation, d.num_samples) == ((1024, 1024), "relu", 20)
    assert (d.adam_steps, d.burn_in, d.thinning, d.scale) == (3000, 3000, 200, 5.0)
    assert d.sghmc_lr == 1e-3 and paper.root_sampling == "per_trajectory"  # Hopper
    assert paper.trpo.fvp == "finite_difference" and paper.policy.kind == "lstm"
    assert paper.scoring_starts == 200 and paper.reset_non_increasing == 100
    ant = resolve(ExperimentConfig("ant", "bnn_mlp", "paper"))
    assert ant.dynamics.sghmc_lr == 2e-3 and ant.dynamics.scale == 25.0
    assert ant.trpo.fvp == "exact"
    swimmer = resolve(ExperimentConfig("swimmer", "online_me_trpo", "paper"))
    assert swimmer.dynamics.members == 5 and swimmer.dynamics.adam_steps == 3000
    assert swimmer.online and (swimmer.scoring_starts, swimmer.reset_non_increasing) == (100, 5)
    drive = resolve(ExperimentConfig("diff_drive", "bnn_mlp", "quick"))
    assert (drive.dynamics.hidden, drive.dynamics.activation) == ((100, 100), "tanh")
    quick = resolve(ExperimentConfig("hopper", "bnn_mlp", "quick",
                                     options={"root_sampling": "per_batch"}))
    assert quick.dynamics.hidden == (256, 256) and quick.dynamics.num_samples == 20
    assert quick.root_sampling == "per_batch"


def test_each_method_gets_its_own_dynamics_and_policy():
    from rombrl_lite.bnn import BNN
    from rombrl_lite.ensemble import Ensemble

    assert isinstance(build(cfg("bnn_lstm")).dynamics, BNN)
    assert build(cfg("bnn_lstm")).policy.recurrent is True
    assert build(cfg("online_bnn_mlp")).policy.recurrent is False
    assert isinstance(build(cfg("me_trpo")).dynamics, Ensemble)


@pytest.mark.parametrize("method", ["online_bnn_lstm", "online_me_trpo"])
def test_online_posterior_update_runs_differs_from_offline_and_resumes(method):
    online = build(cfg(method))
    rows = [online.iterate(), online.iterate()]
    assert online.n_old == 100 and online.x.shape[0] == 200  # D_l, then D_l ∪ D_new
    offline = build(cfg(method.removeprefix("online_")))
    first, second = offline.iterate(), offline.iterate()
    assert_same(results(rows[0]), results(first))  # iteration 0 is an ordinary fit
    assert rows[1]["model_nll"] != second["model_nll"]  # iteration 1 took the online path
    # the previous samples are checkpointed (weights_only) and used after a resume
    again = build(cfg(method))
    again.iterate()
    state = round_trip(again.state_dict())
    assert state["models"] is not None
    resumed = build(cfg(method))
    resumed.load_state_dict(state)
    assert_same(results(resumed.iterate()), results(rows[1]))


def test_me_trpo_s_dynamics_inputs_hide_the_position_where_its_code_does():
    """dynamics_inputs=no_position: the task's centre-of-mass position columns (Swimmer x, y;
    Half Cheetah x) are the input scaler's ignored ones; refused on a task without them."""
    for task, hidden in (("swimmer", (0, 1)), ("half_cheetah", (0,))):
        algo = build(ExperimentConfig(task, "me_trpo", "smoke",
                                      options={"dynamics_inputs": "no_position"}))
        assert algo.dynamics.x_scaler.ignore == hidden
    assert build(ExperimentConfig("swimmer", "me_trpo", "smoke")).dynamics.x_scaler.ignore == ()
    with pytest.raises(ValueError, match="hides no position input on 'hopper'"):
        build(ExperimentConfig("hopper", "me_trpo", "smoke",
                               options={"dynamics_inputs": "no_position"}))

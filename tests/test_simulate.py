"""SIMULATE: root sampling, rewards, termination, equality with step-by-step predictions."""

import dataclasses

import numpy as np
import pytest
import torch

from rombrl_lite.bnn import ProbabilisticMLP
from rombrl_lite.envs import get_task
from rombrl_lite.envs.tasks import never_done
from rombrl_lite.models import MinMaxScaler, SampledModels
from rombrl_lite.policies import make_policy
from rombrl_lite.rollout import draw_models, model_returns, simulate, simulate_steps


def identity_scaler(dim: int) -> MinMaxScaler:
    """Range 1 with bounds ±1: transform and inverse_transform are the identity."""
    return MinMaxScaler(dim, 1.0).update(torch.stack([-torch.ones(dim), torch.ones(dim)]))


def constant_models(increments, obs_dim: int, act_dim: int) -> SampledModels:
    """Model i predicts s' = s + increments[i] on every coordinate, whatever (s, a) is."""
    k, hidden = len(increments), 3
    weights = [torch.zeros(k, obs_dim + act_dim, hidden), torch.zeros(k, hidden, obs_dim)]
    biases = [torch.zeros(k, 1, hidden),
              torch.tensor(increments, dtype=torch.float32).view(k, 1, 1).repeat(1, 1, obs_dim)]
    return SampledModels(weights, biases, torch.zeros(k, obs_dim), "relu",
                         identity_scaler(obs_dim + act_dim), identity_scaler(obs_dim), True)


def random_models(task, k: int = 5, seed: int = 0) -> SampledModels:
    """k random 2x16 relu networks with data-like scalers (non-trivial in s and a)."""
    g = torch.Generator().manual_seed(seed)
    din = task.obs_dim + task.act_dim
    net = ProbabilisticMLP(k, din, task.obs_dim, (16, 16), "relu", g)
    xs = MinMaxScaler(din).update(torch.randn(200, din, generator=g))
    ys = MinMaxScaler(task.obs_dim).update(0.1 * torch.randn(200, task.obs_dim, generator=g))
    return net.to_sampled([net.snapshot()], xs, ys, residual=True)


def policy_for(task, kind="mlp", seed=0):
    torch.manual_seed(seed)
    return make_policy(kind, task.obs_dim, task.act_dim)


def increments_of(sim):
    """Per step, the (common) increment s' - s of each trajectory: [n, T]."""
    d = sim.batch.next_obs - sim.batch.obs
    assert torch.allclose(d, d[..., :1].expand_as(d)), "constant models move all coordinates"
    return d[..., 0]


SWIMMER = get_task("swimmer", horizon=6)
INCREMENTS = [1.0, 2.0, 3.0, 4.0]


def run(mode, n=12, seed=0, **kw):
    models = constant_models(INCREMENTS, SWIMMER.obs_dim, SWIMMER.act_dim)
    starts = torch.zeros(n, SWIMMER.obs_dim)
    return simulate(models, policy_for(SWIMMER), SWIMMER, starts, SWIMMER.horizon, mode,
                    generator=torch.Generator().manual_seed(seed), **kw)


def test_per_trajectory_keeps_one_model_per_trajectory_balanced():
    sim = run("per_trajectory")
    inc = increments_of(sim)
    assert sim.model_index.shape == (12, 6)
    assert torch.equal(sim.model_index, sim.model_index[:, :1].expand(12, 6)), "changed model"
    assert torch.equal(inc, sim.model_index.float() + 1), "the step was not its model's"
    assert torch.bincount(sim.model_index[:, 0], minlength=4).tolist() == [3, 3, 3, 3]


def test_per_trajectory_iid_draw_keeps_model_but_need_not_balance():
    counts = set()
    for seed in range(5):
        sim = run("per_trajectory", seed=seed, balanced=False)
        assert torch.equal(increments_of(sim), sim.model_index.float() + 1)
        assert torch.equal(sim.model_index, sim.model_index[:, :1].expand(12, 6))
        counts.add(tuple(torch.bincount(sim.model_index[:, 0], minlength=4).tolist()))
    assert counts != {(3, 3, 3, 3)}, "i.i.d. draws were balanced five times in a row"


def test_per_batch_uses_one_model_for_everything():
    seen = set()
    for seed in range(6):
        sim = run("per_batch", seed=seed)
        inc = increments_of(sim)
        assert torch.equal(inc, torch.full_like(inc, inc[0, 0].item()))
        assert torch.equal(inc, sim.model_index.float() + 1)
        seen.add(int(sim.model_index[0, 0]))
    assert len(seen) > 1, "per_batch always drew the same model"


def test_per_step_draws_a_fresh_model_every_step():
    sim = run("per_step")
    inc = increments_of(sim)
    assert torch.equal(inc, sim.model_index.float() + 1)
    changes = (sim.model_index[:, 1:] != sim.model_index[:, :-1]).sum()
    assert changes > 12, "models barely changed along trajectories"
    for t in range(6):  # balanced at every step
        assert torch.bincount(sim.model_index[:, t], minlength=4).tolist() == [3, 3, 3, 3]


def test_draw_models_balanced_counts():
    idx = draw_models(20, 150, True, torch.Generator().manual_seed(1))
    counts = torch.bincount(idx, minlength=20)
    assert counts.min() == 7 and counts.max() == 8 and counts.sum() == 150


def test_transitions_equal_step_by_step_predictions_and_rewards_use_clipped_actions():
    task = get_task("HalfCheetah-v5", horizon=8)  # its control cost does not clip the action
    models = random_models(task)
    policy = policy_for(task)
    starts = 0.1 * torch.randn(9, task.obs_dim, generator=torch.Generator().manual_seed(2))
    sim = simulate(models, policy, task, starts, 8, generator=torch.Generator().manual_seed(3))
    b = sim.batch
    assert b.obs.shape == (9, 8, task.obs_dim) and b.actions.shape == (9, 8, task.act_dim)
    assert b.rewards.shape == (9, 8) and b.mask.all() and b.next_obs.shape == b.obs.shape
    assert torch.equal(b.obs[:, 0], starts)
    assert torch.equal(b.obs[:, 1:], b.next_obs[:, :-1])
    assert (b.actions.abs() > 1).any(), "std-1 policy samples should leave [-1, 1] sometimes"
    clipped = b.actions.clamp(-1, 1)
    for t in range(8):
        x = torch.cat([b.obs[:, t], clipped[:, t]], 1)
        assert torch.equal(b.next_obs[:, t], models.predict(x, sim.model_index[:, t]))
    expected = task.reward_fn(b.obs, clipped, b.next_obs)
    torch.testing.assert_close(b.rewards, expected)
    raw = task.reward_fn(b.obs, b.actions, b.next_obs)
    assert not torch.allclose(b.rewards, raw), "rewards must see the clipped action"
    assert torch.equal(b.prev_actions[:, 1:], b.actions[:, :-1]), "a_{t-1} is the stored action"


def test_same_generator_seed_gives_the_same_batch_and_another_seed_does_not():
    task = get_task("hopper", horizon=10)
    models, policy = random_models(task), policy_for(task, "lstm")
    starts = torch.zeros(6, task.obs_dim)

    def sample(seed):
        return simulate(models, policy, task, starts, 10,
                        generator=torch.Generator().manual_seed(seed))

    a, b, c = sample(5), sample(5), sample(6)
    for name in ("obs", "actions", "rewards", "next_obs"):
        assert torch.equal(getattr(a.batch, name), getattr(b.batch, name))
    assert torch.equal(a.model_index, b.model_index)
    assert not torch.equal(a.batch.actions, c.batch.actions)


def test_done_masks_later_steps_known_lengths():
    ant = get_task("ant", horizon=8)  # done when com_z = s'[2] leaves [0.2, 1.0]
    models = constant_models([0.125, 0.25, 0.375, 0.5], ant.obs_dim, ant.act_dim)
    starts = torch.zeros(4, ant.obs_dim)
    starts[:, 2] = 0.5
    sim = simulate(models, policy_for(ant), ant, starts, 8, "per_trajectory",
                   generator=torch.Generator().manual_seed(0))
    # z after step t on model i: 0.5 + 0.125 (i + 1)(t + 1); done once it exceeds 1.0
    expected = {0: 5, 1: 3, 2: 2, 3: 2}
    lengths = sim.batch.lengths
    for row in range(4):
        assert int(lengths[row]) == expected[int(sim.model_index[row, 0])]
    assert sim.batch.mask.shape == (4, 8)
    assert (sim.batch.rewards[~sim.batch.mask] == 0).all()


def test_terminal_reward_added_at_the_last_step_only():
    plain = get_task("diff_drive", horizon=5)
    penalised = get_task("diff_drive", horizon=5, terminal_penalty=True)
    models = constant_models([0.1, 0.2], plain.obs_dim, plain.act_dim)
    starts = torch.zeros(4, plain.obs_dim)

    def rewards(task):
        return simulate(models, policy_for(task), task, starts, 5,
                        generator=torch.Generator().manual_seed(1)).batch

    a, b = rewards(plain), rewards(penalised)
    torch.testing.assert_close(a.rewards[:, :-1], b.rewards[:, :-1])
    torch.testing.assert_close(b.rewards[:, -1] - a.rewards[:, -1],
                               penalised.terminal_fn(b.next_obs[:, -1]))


def test_diverging_model_ends_the_trajectory_before_the_non_finite_step():
    models = constant_models([2e38], SWIMMER.obs_dim, SWIMMER.act_dim)  # inf after two steps
    sim = simulate(models, policy_for(SWIMMER), SWIMMER, torch.zeros(3, SWIMMER.obs_dim), 6,
                   generator=torch.Generator().manual_seed(0))
    assert sim.batch.lengths.tolist() == [1, 1, 1]
    assert torch.isfinite(sim.batch.next_obs).all()


def test_a_model_diverging_at_the_first_step_drops_only_its_trajectories():
    models = constant_models([1.0, float("inf")], SWIMMER.obs_dim, SWIMMER.act_dim)
    sim = simulate(models, policy_for(SWIMMER), SWIMMER, torch.zeros(6, SWIMMER.obs_dim), 4,
                   generator=torch.Generator().manual_seed(0))
    assert sim.batch.n_episodes == 3 and (sim.model_index == 0).all()  # balanced: 3 per model
    assert torch.isfinite(sim.batch.next_obs).all()
    R = model_returns(models, policy_for(SWIMMER), SWIMMER, torch.zeros(2, SWIMMER.obs_dim), 4)
    assert torch.isfinite(R[0]).all() and torch.isnan(R[1]).all()
    with pytest.raises(FloatingPointError, match="diverge"):
        simulate(models.subset([1]), policy_for(SWIMMER), SWIMMER,
                 torch.zeros(2, SWIMMER.obs_dim), 4)


def test_model_returns_known_answer_with_a_zero_action_policy():
    swim = get_task("swimmer", horizon=7)  # r = s'[5] (comvel_x) - 0.005 sum(clip(a)^2)
    policy = policy_for(swim)
    with torch.no_grad():
        last = policy.mean_net[-1]
        last.weight.zero_()
        last.bias.zero_()
    models = constant_models([1.0, 2.0, 3.0], swim.obs_dim, swim.act_dim)
    starts = torch.zeros(2, swim.obs_dim)
    starts[1, 5] = 10.0
    R = model_returns(models, policy, swim, starts, 7)
    T = 7
    expected = torch.tensor([[T * s0 + c * T * (T + 1) / 2 for s0 in (0.0, 10.0)]
                             for c in (1.0, 2.0, 3.0)])
    torch.testing.assert_close(R, expected)


def test_bad_input_raises_before_any_work():
    models = constant_models(INCREMENTS, SWIMMER.obs_dim, SWIMMER.act_dim)
    policy, starts = policy_for(SWIMMER), torch.zeros(2, SWIMMER.obs_dim)
    with pytest.raises(ValueError, match="root_sampling"):
        simulate(models, policy, SWIMMER, starts, 5, "per_episode")
    with pytest.raises(ValueError, match="start_states"):
        simulate(models, policy, SWIMMER, torch.zeros(2, 3), 5)
    with pytest.raises(ValueError, match="horizon"):
        simulate(models, policy, SWIMMER, starts, 0)
    with pytest.raises(ValueError, match="NaN"):
        simulate(models, policy, SWIMMER, torch.full((2, SWIMMER.obs_dim), float("nan")), 5)
    with pytest.raises(ValueError, match="exploration"):
        simulate(models, policy, SWIMMER, starts, 5, exploration="random_std")
    with pytest.raises(ValueError, match="models map"):
        simulate(constant_models([1.0], 3, 2), policy, SWIMMER, starts, 5)


def _reference_predict(self, x, model_index, sample_noise=False, generator=None, groups=None):
    """SampledModels.predict as it was before the row placement was computed once per rollout:
    sort the rows by model, pad, one forward, un-sort, un-scale and clip with factors computed
    afresh (``groups`` is ignored)."""
    from rombrl_lite.models import mlp_forward

    k, idx = len(self), model_index.long()
    order = torch.argsort(idx, stable=True)
    sorted_idx = idx[order]
    counts = torch.bincount(idx, minlength=k)
    starts = torch.cumsum(counts, 0) - counts
    slot = torch.arange(x.shape[0]) - starts[sorted_idx]
    xs = self.x_scaler.transform(x).to(self.dtype)
    block = xs.new_zeros(k, int(counts.max()), self.in_dim)
    block[sorted_idx, slot] = xs[order]
    out_block = mlp_forward(self.weights, self.biases, block, self.activation)
    out = torch.empty(x.shape[0], self.out_dim, dtype=out_block.dtype)
    out[order] = out_block[sorted_idx, slot]
    span = self.x_scaler.high - self.x_scaler.low  # _finish, uncached, max then min
    factor = 2 * self.x_scaler.range / torch.where(span > 0, span, torch.ones_like(span))
    yspan = self.y_scaler.high - self.y_scaler.low
    yfactor = 2 * self.y_scaler.range / torch.where(yspan > 0, yspan, torch.ones_like(yspan))
    y = (out.to(x.dtype) + self.y_scaler.range) / yfactor + self.y_scaler.low
    y = y + x[..., : self.out_dim]
    if self.output_clip is not None:
        d, r, c = self.out_dim, self.x_scaler.range, self.output_clip
        low = (-c + r) / factor[:d] + self.x_scaler.low[:d]
        high = (c + r) / factor[:d] + self.x_scaler.low[:d]
        y = torch.minimum(torch.maximum(y, low), high)
    if sample_noise:
        std = self.noise_std().to(y.dtype)[idx]
        y = y + std * torch.randn(y.shape, generator=generator, dtype=y.dtype)
    return y


@pytest.mark.parametrize("mode", ["per_trajectory", "per_step", "per_batch"])
@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
@pytest.mark.parametrize("name, clip", [("ant", None), ("hopper", 1.0)])
def test_the_batch_is_bit_identical_to_the_sort_pad_unsort_predict(monkeypatch, mode, dtype,
                                                                    name, clip):
    """Every entry of the batch (masked ones too) equals the result with the previous predict:
    on Ant, whose trajectories end, with sampled model noise, and on Hopper with an output clip
    tight enough to act (the noise would be added after it)."""
    task = get_task(name, horizon=12)
    models = random_models(task, k=6).to(dtype)
    models.output_clip = clip
    starts = 0.3 * torch.randn(23, task.obs_dim, generator=torch.Generator().manual_seed(4))
    if name == "ant":
        starts[:, 2] = torch.linspace(0.25, 0.95, 23)  # com_z: some start near the done bounds

    def run():
        return simulate(models, policy_for(task, "lstm"), task, starts, 12, mode,
                        generator=torch.Generator().manual_seed(8), sample_noise=clip is None)

    new = run()
    monkeypatch.setattr(SampledModels, "predict", _reference_predict)
    old = run()
    if clip is None:
        assert not new.batch.mask.all() and new.batch.mask[:, 0].all(), "some trajectories end"
    else:
        low, high = models.state_bounds(clip)
        assert ((new.batch.next_obs == low) | (new.batch.next_obs == high)).any(), "clip unused"
    for field in ("obs", "actions", "rewards", "mask", "next_obs"):
        assert torch.equal(getattr(new.batch, field), getattr(old.batch, field)), field
    assert torch.equal(new.model_index, old.model_index)


def test_policy_paths_real_episode_is_the_envs_own_and_each_model_predicts_its_own_path():
    """Known answers: the real path and return equal stepping the environment by hand with the
    clipped policy mean; model i (s' = s + increments[i]) predicts start + t * increments[i]."""
    from rombrl_lite.envs import make_env
    from rombrl_lite.policy_paths import policy_paths

    task, horizon = get_task("diff_drive_switched"), 7
    policy = policy_for(task, seed=3)
    models = constant_models(INCREMENTS, task.obs_dim, task.act_dim)
    paths = policy_paths(make_env("diff_drive_switched", horizon=horizon), models, policy, task,
                         horizon)
    env = make_env("diff_drive_switched", horizon=horizon)
    s, _ = env.reset(seed=0)
    states, ret, prev = [s], 0.0, torch.zeros(1, task.act_dim)
    for _ in range(horizon):
        a, _ = policy.act(torch.as_tensor(s, dtype=torch.float32)[None], prev, None,
                          deterministic=True)
        prev = a.clamp(-1, 1)
        s, r, *_ = env.step(prev[0].numpy())
        states.append(s)
        ret += r
    assert paths.real.shape == (horizon + 1, task.obs_dim)
    torch.testing.assert_close(paths.real, torch.as_tensor(np.stack(states), dtype=torch.float32))
    assert paths.real_return == pytest.approx(ret, rel=1e-5)
    t = torch.arange(horizon + 1, dtype=torch.float32)[:, None]
    for i, inc in enumerate(INCREMENTS):
        torch.testing.assert_close(paths.predicted[i], paths.real[0] + inc * t, atol=1e-4,
                                   rtol=0)
    assert paths.predicted_returns.shape == (len(INCREMENTS),)
    assert bool(torch.isfinite(paths.predicted_returns).all())


@pytest.mark.parametrize("kind", ["mlp", "lstm"])
@pytest.mark.parametrize(("bias", "frac"), [(0.0, 0.0), (2.9, 0.0), (3.1, 1.0), (-5.0, 1.0)])
def test_saturation_counts_the_steps_whose_mean_lies_beyond_margin_sigmas_of_a_bound(
        kind, bias, frac):
    """Known answers: a policy whose mean is the constant ``bias`` on one wheel (the output
    layer's weights zero), sigma = 1, bounds [-1, 1]: beyond 1 + 2 sigma = 3 at every step or
    at none; the largest |mean| is |bias|."""
    from rombrl_lite.envs import make_env
    from rombrl_lite.policies import make_policy
    from rombrl_lite.policy_paths import saturation

    task = get_task("diff_drive")
    policy = make_policy(kind, task.obs_dim, task.act_dim)
    last = policy.mean_net[-1] if kind == "mlp" else policy.head
    with torch.no_grad():
        last.weight.zero_()
        last.bias.copy_(torch.tensor([bias, 0.0]))
    got, top = saturation(make_env("diff_drive", horizon=9), policy, 9)
    assert got == frac and top == pytest.approx(abs(bias))


def _falling_ant():
    """Ant (T = 8) on four constant models whose torso rises 0.125 (i + 1) per step from 0.5:
    done after 5, 3, 2, 2 steps on models 0-3 (test_done_masks_later_steps_known_lengths)."""
    ant = get_task("ant", horizon=8)
    models = constant_models([0.125, 0.25, 0.375, 0.5], ant.obs_dim, ant.act_dim)
    pool = torch.zeros(3, ant.obs_dim)
    pool[:, 2] = 0.5
    return ant, models, pool


def test_refill_makes_up_the_steps_of_trajectories_that_end_early():
    ant, models, pool = _falling_ant()
    length = {0: 5, 1: 3, 2: 2, 3: 2}

    def batch(refill):
        return simulate_steps(models, policy_for(ant), ant, pool, 8, 64, refill,
                              generator=torch.Generator().manual_seed(0))

    short, full = batch(False), batch(True)
    assert short.batch.n_episodes == 8 and int(short.batch.mask.sum()) < 64
    assert int(full.batch.mask.sum()) >= 64 > int(full.batch.mask.sum()) - 8 * 5
    assert full.batch.n_episodes > 8 and full.ended.all() and short.ended.all()
    for row in range(full.batch.n_episodes):  # every trajectory keeps its own model
        model = int(full.model_index[row, 0])
        assert (full.model_index[row] == model).all()
        assert int(full.batch.lengths[row]) == length[model]
    # the first wave is the batch without refill
    for name in ("obs", "actions", "rewards", "mask"):
        assert torch.equal(getattr(full.batch, name)[:8], getattr(short.batch, name))


def test_refill_changes_nothing_on_a_task_that_never_ends():
    models = constant_models(INCREMENTS, SWIMMER.obs_dim, SWIMMER.act_dim)
    pool = torch.randn(5, SWIMMER.obs_dim, generator=torch.Generator().manual_seed(1))
    a, b = (simulate_steps(models, policy_for(SWIMMER), SWIMMER, pool, 6, 30, refill,
                           generator=torch.Generator().manual_seed(2)) for refill in (True, False))
    g = torch.Generator().manual_seed(2)
    rows = torch.randint(5, (5,), generator=g)
    c = simulate(models, policy_for(SWIMMER), SWIMMER, pool[rows], 6, generator=g)
    for name in ("obs", "actions", "rewards", "mask"):
        assert torch.equal(getattr(a.batch, name), getattr(b.batch, name))
        assert torch.equal(getattr(a.batch, name), getattr(c.batch, name))
    assert a.batch.n_episodes == 5 and not a.ended.any()


def test_policy_scoring_ignores_the_done_rule_unless_told():
    """The original code scores all T steps: the same returns as on an Ant that never ends;
    ``stop_at_done`` gives the returns of the trajectories cut at the done rule."""
    ant, models, pool = _falling_ant()
    policy = policy_for(ant)
    endless = dataclasses.replace(ant, done_fn=never_done)
    scored = model_returns(models, policy, ant, pool, 8)
    torch.testing.assert_close(scored, model_returns(models, policy, endless, pool, 8))
    stopped = model_returns(models, policy, ant, pool, 8, stop_at_done=True)
    for i in range(4):
        sim = simulate(models.subset([i]), policy, ant, pool, 8, exploration="deterministic")
        torch.testing.assert_close(stopped[i], sim.batch.episode_returns().float())
    assert not torch.allclose(scored, stopped)

"""Real-environment collection on gymnasium envs (Pendulum-v1, MuJoCo InvertedPendulum-v5) and
the model-free TRPO loop built on it."""

import gymnasium as gym
import numpy as np
import pytest
import torch

from rombrl_lite.baselines import train_trpo
from rombrl_lite.policies import GaussianLSTMPolicy, GaussianMLPPolicy
from rombrl_lite.rollout import collect, evaluate


def _pendulum(n=2):
    return [gym.make("Pendulum-v1") for _ in range(n)]  # never terminates; TimeLimit 200


def _policy(kind, obs_dim=3, seed=0):
    torch.manual_seed(seed)
    return (GaussianMLPPolicy if kind == "mlp" else GaussianLSTMPolicy)(obs_dim, 1)


@pytest.mark.parametrize("mode", ["policy", "random_std", "deterministic"])
def test_same_seed_same_data(mode):
    pol = _policy("lstm")
    a = collect(_pendulum(), pol, horizon=20, n_episodes=3, exploration=mode, seed=7)
    b = collect(_pendulum(), pol, horizon=20, n_episodes=3, exploration=mode, seed=7)
    c = collect(_pendulum(), pol, horizon=20, n_episodes=3, exploration=mode, seed=8)
    for name in ("obs", "actions", "rewards", "next_obs", "prev_actions"):
        assert torch.equal(getattr(a, name), getattr(b, name)), name
    assert not torch.equal(a.obs, c.obs)


def test_transitions_are_consistent_and_replayable():
    pol = _policy("mlp")
    batch = collect(_pendulum(3), pol, horizon=15, n_episodes=4, exploration="policy", seed=1)
    assert batch.obs.shape == (4, 15, 3) and batch.n_steps == 60
    assert torch.equal(batch.next_obs[:, :-1], batch.obs[:, 1:])
    assert torch.equal(batch.prev_actions[:, 1:], batch.actions[:, :-1])
    assert (batch.prev_actions[:, 0] == 0).all()
    # replaying the stored (clipped) actions in a fresh env reproduces the stored rewards
    env = gym.make("Pendulum-v1")
    seed = int(np.random.default_rng(1).integers(0, 2**31 - 1, size=3)[0])
    obs, _ = env.reset(seed=seed)
    assert np.allclose(obs, batch.obs[0, 0].numpy(), atol=1e-6)
    for t in range(15):
        _, r, *_ = env.step(np.clip(batch.actions[0, t].numpy(), -2, 2))
        assert np.isclose(r, float(batch.rewards[0, t]), atol=1e-4)


def test_random_std_noise_is_large_and_clipped_to_bounds():
    pol = _policy("mlp")
    batch = collect(_pendulum(), pol, horizon=50, n_episodes=4, exploration="random_std", seed=0)
    a = batch.actions[batch.mask]
    assert float(a.abs().max()) <= 2.0 and float(a.abs().max()) == 2.0  # Pendulum bounds ±2
    with torch.no_grad():
        mean, _ = pol.distribution(batch.obs, batch.prev_actions)
    noise = (batch.actions - mean)[batch.mask]
    assert float(noise.std()) > 0.5, "σ = 3·U(0,1) noise should be large"
    det = collect(_pendulum(), pol, horizon=50, n_episodes=4, exploration="deterministic", seed=0)
    with torch.no_grad():
        det_mean, _ = pol.distribution(det.obs, det.prev_actions)
    assert torch.allclose(det.actions, det_mean.clamp(-2, 2), atol=1e-6)


def test_terminated_and_truncated_end_episodes():
    envs = [gym.make("InvertedPendulum-v5") for _ in range(3)]  # falls over fast at random
    pol = _policy("mlp", obs_dim=4)
    batch = collect(envs, pol, horizon=200, min_steps=300, exploration="policy", seed=0)
    assert batch.n_steps >= 300 and batch.n_episodes % 3 == 0
    assert int(batch.lengths.max()) < 200, "random policy should terminate early"
    assert batch.n_steps == int(batch.lengths.sum())
    long = collect(_pendulum(1), _policy("mlp"), horizon=250, n_episodes=1, seed=0)
    assert long.lengths.tolist() == [200]  # Pendulum's TimeLimit truncates at 200


def test_bad_input_raises_clearly():
    pol = _policy("mlp")
    with pytest.raises(ValueError, match="unknown exploration 'greedy'"):
        collect(_pendulum(1), pol, 10, n_episodes=1, exploration="greedy")
    with pytest.raises(ValueError, match="exactly one of n_episodes and min_steps"):
        collect(_pendulum(1), pol, 10, n_episodes=1, min_steps=5)
    with pytest.raises(ValueError, match="horizon must be a positive int"):
        collect(_pendulum(1), pol, 0, n_episodes=1)
    with pytest.raises(ValueError, match="n_episodes must be a positive int"):
        collect(_pendulum(1), pol, 10, n_episodes=-2)
    with pytest.raises(ValueError, match="obs_dim=4"):
        collect(_pendulum(1), _policy("mlp", obs_dim=4), 10, n_episodes=1)
    with pytest.raises(ValueError, match="envs is empty"):
        collect([], pol, 10, n_episodes=1)
    with pytest.raises(ValueError, match="iterations must be a positive int"):
        train_trpo(lambda: gym.make("Pendulum-v1"), pol, 0, 100, 10)


def test_train_trpo_rows_and_determinism():
    def run():
        pol = _policy("lstm")
        rows = train_trpo(lambda: gym.make("Pendulum-v1"), pol, iterations=2,
                          steps_per_iter=100, horizon=25, seed=3, progress=False, n_envs=2,
                          eval_episodes=2)
        return rows, evaluate(_pendulum(1), pol, 25, 2, seed=0)["eval_return_mean"]

    (rows, ev), (rows2, ev2) = run(), run()
    assert [r["real_steps"] for r in rows] == [100, 200]
    assert [r["eval_steps"] for r in rows] == [50, 100]  # 2 episodes of 25 steps, counted apart
    for key in ("train_return_mean", "eval_return_mean", "mean_kl", "accepted", "wall_s"):
        assert key in rows[0]
    assert all(r["mean_kl"] <= 0.01 for r in rows)
    strip = [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]
    assert strip == [{k: v for k, v in r.items() if k != "wall_s"} for r in rows2]
    assert np.array_equal(ev, ev2)


@pytest.mark.parametrize("fit", ["previous_batch", "this_batch"])
def test_train_trpo_is_collect_and_update_with_the_runs_baseline(fit):
    """train_trpo's iterations are the pieces' own: collect with the iteration's seed, then one
    trpo.update with the run's baseline (kept across batches for "previous_batch": it once
    fitted a fresh one per batch whatever the config said)."""
    from rombrl_lite.trpo import LinearFeatureBaseline, TRPOConfig, update

    cfg = TRPOConfig(baseline_fit=fit)
    rows = train_trpo(lambda: gym.make("Pendulum-v1"), _policy("mlp"), iterations=3,
                      steps_per_iter=60, horizon=20, cfg=cfg, seed=5, progress=False, n_envs=2,
                      eval_episodes=0)
    pol, envs, baseline = _policy("mlp"), _pendulum(2), LinearFeatureBaseline.for_run(cfg)
    assert (baseline is None) == (fit == "this_batch")
    seeds = np.random.default_rng(5).integers(0, 2**31 - 1, size=(3, 2)).tolist()
    for row, (seed, _) in zip(rows, seeds, strict=True):
        batch = collect(envs, pol, 20, min_steps=60, exploration="policy", seed=seed)
        diagnostics = update(pol, batch, cfg, baseline)
        assert row["train_return_mean"] == float(batch.episode_returns().mean())
        assert {k: row[k] for k in diagnostics} == diagnostics


@pytest.mark.slow
def test_trpo_learns_inverted_pendulum():
    def env_fn():
        return gym.wrappers.RescaleAction(gym.make("InvertedPendulum-v5"), -1.0, 1.0)

    pol = _policy("mlp", obs_dim=4)
    rows = train_trpo(env_fn, pol, iterations=15, steps_per_iter=2000, horizon=100, seed=0,
                      progress=False)
    assert rows[0]["train_return_mean"] < 20
    assert max(r["eval_return_mean"] for r in rows[-5:]) >= 90, rows[-1]

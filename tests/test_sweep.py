"""Sweeps: validation before work, skipping finished runs, and a real local Ray cluster."""

import os
import secrets
import shutil
import socket
import subprocess
import sys
import tempfile

import pytest

from rombrl_lite.config import ExperimentConfig
from rombrl_lite.results import ConfigMismatch, read_metrics
from rombrl_lite.sweep import sweep

TASK, METHOD = "diff_drive", "me_trpo"


def _configs(seeds):
    return [ExperimentConfig(TASK, METHOD, profile="smoke", seed=s) for s in seeds]


def test_bad_config_stops_the_whole_sweep_before_work(tmp_path):
    bad = _configs([0]) + [ExperimentConfig("hoper", METHOD, profile="smoke")]
    with pytest.raises(ValueError, match="unknown task 'hoper'"):
        sweep(bad, tmp_path, backend="serial", progress=False)
    assert not any(tmp_path.iterdir())
    with pytest.raises(ValueError, match="same folder"):
        sweep(_configs([0, 0]), tmp_path, backend="serial", progress=False)
    with pytest.raises(ValueError, match="unknown backend 'slurm'"):
        sweep(_configs([0]), tmp_path, backend="slurm", progress=False)


def test_pool_matches_serial_and_skips_finished(tmp_path):
    serial = sweep(_configs([0, 1]), tmp_path / "serial", backend="serial", progress=False)
    pooled = sweep(_configs([0, 1]), tmp_path / "pool", backend="pool", workers=2, progress=False)
    for a, b in zip(serial, pooled, strict=True):
        ra = [{k: v for k, v in r.items() if not k.endswith("_s")}
              for r in read_metrics(f"{a}/metrics.csv")]
        rb = [{k: v for k, v in r.items() if not k.endswith("_s")}
              for r in read_metrics(f"{b}/metrics.csv")]
        assert ra == rb, "a pooled run must equal the same run done serially"
    before = sorted(p.stat().st_mtime_ns for p in (tmp_path / "pool").rglob("DONE"))
    sweep(_configs([0, 1]), tmp_path / "pool", backend="pool", progress=False)
    after = sorted(p.stat().st_mtime_ns for p in (tmp_path / "pool").rglob("DONE"))
    assert len(before) == 2 and before == after
    changed = [ExperimentConfig(TASK, METHOD, profile="smoke", seed=0, eval_episodes=3)]
    with pytest.raises(ConfigMismatch, match="different config.*eval_episodes"):
        sweep(changed, tmp_path / "pool", backend="serial", progress=False)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


RAY_CLI = [sys.executable, "-m", "ray.scripts.scripts"]


@pytest.fixture(scope="module")
def ray_head():
    """A real local Ray head with token authentication on and a freshly generated token."""
    pytest.importorskip("ray")
    token = secrets.token_hex(32)
    # Ray's socket paths must stay under 107 bytes: a short temp dir, not pytest's deep tmp_path.
    ray_tmp = tempfile.mkdtemp(prefix="ray", dir="/tmp")
    home = tempfile.mkdtemp(prefix="rayhome", dir="/tmp")  # no ~/.ray/auth_token of the user's
    port = _free_port()
    env = {**os.environ, "HOME": home, "RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN": token}
    start = subprocess.run(
        RAY_CLI + ["start", "--head", "--node-ip-address=127.0.0.1", f"--port={port}",
                   "--num-cpus=2", "--include-dashboard=false", "--disable-usage-stats",
                   f"--temp-dir={ray_tmp}"], env=env, capture_output=True, text=True, timeout=180)
    assert start.returncode == 0, start.stderr[-2000:]
    try:
        yield {"address": f"127.0.0.1:{port}", "token": token, "home": home}
    finally:
        subprocess.run(RAY_CLI + ["stop", "--force"], env=env, capture_output=True, timeout=120)
        shutil.rmtree(ray_tmp, ignore_errors=True)
        shutil.rmtree(home, ignore_errors=True)


def _cli_sweep(tmp_path, address: str, env: dict) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "rombrl_lite", "sweep", "--tasks", TASK, "--methods", METHOD,
           "--profile", "smoke", "--backend", "ray", "--address", address, "--no-progress",
           "--results-dir", str(tmp_path / "results")]
    return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=120)


def test_ray_sweep_without_token_or_at_a_wrong_address_says_what_to_do(ray_head, tmp_path):
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_AUTH_TOKEN")}
    env |= {"HOME": ray_head["home"], "RAY_AUTH_MODE": "token"}
    no_token = _cli_sweep(tmp_path, ray_head["address"], env)
    assert no_token.returncode == 2, no_token.stderr[-2000:]
    assert "refused this client" in no_token.stderr and "RAY_AUTH_TOKEN" in no_token.stderr
    wrong = _cli_sweep(tmp_path, f"127.0.0.1:{_free_port()}", env | {"RAY_AUTH_TOKEN": "x"})
    assert wrong.returncode == 2, wrong.stderr[-2000:]
    assert "no Ray cluster answers at 127.0.0.1:" in wrong.stderr
    assert not (tmp_path / "results").exists(), "nothing may be written before Ray is reached"


def test_ray_cluster_with_token_runs_two_smoke_runs(ray_head, tmp_path, monkeypatch):
    import ray

    monkeypatch.setenv("RAY_AUTH_MODE", "token")
    monkeypatch.setenv("RAY_AUTH_TOKEN", ray_head["token"])
    monkeypatch.setenv("HOME", ray_head["home"])
    try:
        folders = sweep(_configs([0, 1]), tmp_path / "results", backend="ray",
                        address=ray_head["address"], progress=False)
        assert ray.is_initialized() and len(ray.nodes()) == 1
        for folder in folders:
            rows = read_metrics(f"{folder}/metrics.csv")
            assert len(rows) == 2 and all(r["eval_return_mean"] == r["eval_return_mean"]
                                          for r in rows)
    finally:
        ray.shutdown()


def test_a_failed_run_is_reported_in_plain_words(tmp_path, monkeypatch):
    """A run that fails for a user's or the machine's reason (here: another process writes its
    folder) is reported in the CLI's words (its ``explain``), without the exception's class; a
    bug keeps its class; the tracebacks are kept."""
    from rombrl_lite import cli, experiment
    from rombrl_lite.results import run_lock
    from rombrl_lite.sweep import SweepFailed

    cfg = _configs([0])[0]
    folder = str(cfg.run_dir(tmp_path))
    with run_lock(cfg.run_dir(tmp_path)), pytest.raises(SweepFailed) as info:
        sweep([cfg], tmp_path, backend="serial", progress=False, explain=cli._failure)
    assert info.value.failures == {folder: f"{folder} is being written by another process"}
    assert "RunLocked" in info.value.tracebacks[folder]
    with run_lock(cfg.run_dir(tmp_path)), pytest.raises(SweepFailed, match="seed0: RunLocked: "):
        sweep([cfg], tmp_path, backend="serial", progress=False)  # the library's default
    monkeypatch.setattr(experiment, "run", lambda *a, **k: 1 / 0)
    with pytest.raises(SweepFailed, match="internal error ZeroDivisionError: division by zero"):
        sweep([cfg], tmp_path, backend="serial", progress=False, explain=cli._failure)

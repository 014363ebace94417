"""run(): the results format, resume after a real SIGKILL, re-use of finished runs, bad input."""

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from rombrl_lite.config import ExperimentConfig
from rombrl_lite.experiment import run
from rombrl_lite.results import ConfigMismatch, read_metrics

TASK, METHOD = "diff_drive", "bnn_lstm"


def _cli(folder, seed=0):
    return [sys.executable, "-m", "rombrl_lite.cli", "run", "--task", TASK, "--method", METHOD,
            "--profile", "smoke", "--seed", str(seed), "--out-dir", str(folder), "--no-progress",
            "--threads", "1"]


def _compact_cli(folder):
    return subprocess.run([sys.executable, "-m", "rombrl_lite.cli", "compact", str(folder)],
                          capture_output=True, text=True, timeout=120)


def _deterministic_columns(rows):
    """Everything but wall-clock timings (columns ending in _s)."""
    return [{k: v for k, v in r.items() if not k.endswith("_s")} for r in rows]


def test_results_format_and_reuse(tmp_path):
    cfg = ExperimentConfig(TASK, METHOD, profile="smoke", seed=0)
    folder = run(cfg, out_dir=tmp_path / "run", progress=False)
    assert {p.name for p in folder.iterdir()} >= {"config.json", "metrics.csv", "checkpoint.pt",
                                                  "DONE"}
    doc = json.loads((folder / "config.json").read_text())
    assert doc["config"]["task"] == TASK and doc["provenance"]["libraries"]["mujoco"]
    rows = read_metrics(folder / "metrics.csv")
    assert [r["iteration"] for r in rows] == list(range(cfg.budget.outer))
    steps = [r["real_steps"] for r in rows]
    assert steps == sorted(steps) and steps[0] >= cfg.budget.transitions
    for key in ("eval_return_mean", "eval_return_std", "model_nll", "model_mse", "wall_s"):
        assert key in rows[0]
    stamp = (folder / "DONE").stat().st_mtime_ns
    run(cfg, out_dir=folder, progress=False)  # finished: re-used, nothing recomputed
    assert (folder / "DONE").stat().st_mtime_ns == stamp
    other = ExperimentConfig(TASK, METHOD, profile="smoke", seed=0, eval_episodes=2)
    with pytest.raises(ConfigMismatch, match="different config.*eval_episodes"):
        run(other, out_dir=folder, progress=False)


def test_killed_run_resumes_to_the_same_metrics(tmp_path):
    straight = tmp_path / "straight"
    subprocess.run(_cli(straight), check=True, capture_output=True, timeout=600)

    killed = tmp_path / "killed"
    proc = subprocess.Popen(_cli(killed), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 600
    while not (killed / "metrics.csv").exists() and time.time() < deadline:
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)  # a real kill, mid-run
    assert proc.wait(timeout=60) == -signal.SIGKILL
    assert not (killed / "DONE").exists(), "the run finished before it could be killed"
    assert len(read_metrics(killed / "metrics.csv")) < len(read_metrics(straight / "metrics.csv"))

    subprocess.run(_cli(killed), check=True, capture_output=True, timeout=600)  # resume
    assert (killed / "DONE").exists()
    assert _deterministic_columns(read_metrics(killed / "metrics.csv")) == \
        _deterministic_columns(read_metrics(straight / "metrics.csv"))


def test_corrupt_checkpoint_stops_before_work_and_keeps_files(tmp_path):
    folder = tmp_path / "run"
    # the command line's default experiment: forward-<profile>
    cfg = ExperimentConfig(TASK, METHOD, profile="smoke", seed=1, experiment="forward-smoke")
    run(cfg, out_dir=folder, progress=False)
    (folder / "DONE").unlink()
    (folder / "checkpoint.pt").write_bytes(b"not a checkpoint")
    metrics_before = (folder / "metrics.csv").read_text()
    result = subprocess.run(_cli(folder, seed=1), capture_output=True, text=True, timeout=120)
    assert result.returncode == 2
    assert "checkpoint.pt cannot be read" in result.stderr
    assert (folder / "metrics.csv").read_text() == metrics_before
    assert (folder / "checkpoint.pt").read_bytes() == b"not a checkpoint"


def test_cli_rejects_bad_input_before_work(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "rombrl_lite.cli", "run", "--task", "hoper", "--method", METHOD,
         "--results-dir", str(tmp_path)], capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    assert "unknown task 'hoper'" in result.stderr and "Did you mean 'hopper'" in result.stderr
    assert not any(tmp_path.iterdir()), "nothing may be written for a bad config"


def test_a_budget_field_given_on_the_command_line_is_run_and_recorded(tmp_path):
    """``--budget inner=1 --budget outer=1``: the run makes one TRPO iteration in its one
    outer iteration, and config.json records the changed budget (the rest the profile's)."""
    folder = tmp_path / "run"
    result = subprocess.run([*_cli(folder), "--budget", "inner=1", "--budget", "outer=1"],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    preset = ExperimentConfig(TASK, METHOD, profile="smoke").budget
    recorded = json.loads((folder / "config.json").read_text())["config"]["budget"]
    assert recorded == {**vars(preset), "inner": 1, "outer": 1}
    rows = read_metrics(folder / "metrics.csv")
    assert len(rows) == 1 and rows[0]["policy_iters"] == 1 < preset.inner


def test_unknown_method_option_writes_nothing(tmp_path):
    cfg = ExperimentConfig(TASK, METHOD, profile="smoke", options={"root_samplin": "per_batch"})
    with pytest.raises(ValueError, match="unknown option 'root_samplin'.*'root_sampling'"):
        run(cfg, out_dir=tmp_path / "run", progress=False)
    assert not (tmp_path / "run").exists()


def _one_iteration(seed: int) -> ExperimentConfig:
    from rombrl_lite.config import Budget

    return ExperimentConfig(TASK, "me_trpo", profile="smoke", seed=seed,
                            budget=Budget(200, 200, 1, 400, 1, holdout=200))


def test_a_changed_profile_model_refuses_reuse_naming_the_field(tmp_path, monkeypatch):
    from rombrl_lite import config

    cfg = _one_iteration(0)
    folder = run(cfg, out_dir=tmp_path / "run", progress=False)
    doc = json.loads((folder / "config.json").read_text())
    assert doc["resolved"]["settings"]["dynamics"]["hidden"] == [32, 32]  # smoke's model size
    smoke = config.PROFILE_CHANGES["smoke"]
    changed = dict(smoke, settings=dict(smoke["settings"], hidden=(64, 64)))
    monkeypatch.setitem(config.PROFILE_CHANGES, "smoke", changed)
    with pytest.raises(ConfigMismatch, match=r"resolved\.settings\.dynamics\.hidden is \[32, 32\] "
                                             r"there but \[64, 64\] here"):
        run(cfg, out_dir=folder, progress=False)


def test_a_checkpoint_of_another_run_is_refused(tmp_path):
    zero = run(_one_iteration(0), out_dir=tmp_path / "seed0", progress=False)
    one = run(_one_iteration(1), out_dir=tmp_path / "seed1", progress=False)
    (zero / "DONE").unlink()
    (zero / "checkpoint.pt").write_bytes((one / "checkpoint.pt").read_bytes())
    metrics = (zero / "metrics.csv").read_text()
    with pytest.raises(ConfigMismatch, match=r"checkpoint.pt belongs to another run: config\.seed "
                                             r"is 1 there but 0 here"):
        run(_one_iteration(0), out_dir=zero, progress=False)
    assert (zero / "metrics.csv").read_text() == metrics and not (zero / "DONE").exists()


def test_a_field_added_after_a_run_is_accepted_at_its_default_only(tmp_path):
    cfg = _one_iteration(0)
    folder = run(cfg, out_dir=tmp_path / "run", progress=False)
    doc = json.loads((folder / "config.json").read_text())
    del doc["resolved"]["settings"]["dynamics"]["output_clip"]  # as if written before it existed
    (folder / "config.json").write_text(json.dumps(doc))
    run(cfg, out_dir=folder, progress=False)  # default 100.0: the run's behaviour, accepted
    changed = ExperimentConfig(**{**cfg.__dict__, "options": {"output_clip": 50.0}})
    with pytest.raises(ConfigMismatch, match="output_clip is '<missing>' there but 50.0 here"):
        run(changed, out_dir=folder, progress=False)


def test_stop_at_leaves_a_resumable_run_that_ends_like_an_uninterrupted_one(tmp_path):
    cfg = ExperimentConfig(TASK, "me_trpo", profile="smoke", seed=4)
    straight = run(cfg, out_dir=tmp_path / "straight", progress=False)
    split = run(cfg, out_dir=tmp_path / "split", progress=False, stop_at=1)
    assert not (split / "DONE").exists() and len(read_metrics(split / "metrics.csv")) == 1
    run(cfg, out_dir=split, progress=False)
    assert (split / "DONE").exists()
    assert _deterministic_columns(read_metrics(split / "metrics.csv")) == \
        _deterministic_columns(read_metrics(straight / "metrics.csv"))
    # the resumed piece says where it ran; the uninterrupted run has one piece only
    first = json.loads((split / "config.json").read_text())["provenance"]
    (piece,) = first.pop("resumed")
    assert piece.pop("from_iteration") == 1 and piece.pop("date")
    assert piece == first  # same machine, same code: the same origin as the first piece
    assert "resumed" not in json.loads((straight / "config.json").read_text())["provenance"]
    run(cfg, out_dir=split, progress=False)  # finished: re-used, no piece added
    assert len(json.loads((split / "config.json").read_text())["provenance"]["resumed"]) == 1
    with pytest.raises(ValueError, match="stop_at must be a positive int"):
        run(cfg, out_dir=tmp_path / "never", progress=False, stop_at=0)


def test_a_compacted_checkpoint_resumes_to_the_same_metrics(tmp_path):
    import torch

    from rombrl_lite.config import Budget
    from rombrl_lite.experiment import compact_checkpoint
    from rombrl_lite.online import COMPACT
    from rombrl_lite.results import load_checkpoint, save_checkpoint

    cfg = ExperimentConfig(TASK, "online_bnn_mlp", profile="smoke", seed=0,
                           budget=Budget(200, 200, 3, 400, 1, holdout=200))
    straight = run(cfg, out_dir=tmp_path / "straight", progress=False)
    folder = run(cfg, out_dir=tmp_path / "split", progress=False, stop_at=2)
    dropped = tmp_path / "dropped"  # the negative control: resumed without the samples at all
    dropped.mkdir()
    for name in ("config.json", "metrics.csv"):
        (dropped / name).write_bytes((folder / name).read_bytes())
    state = load_checkpoint(folder / "checkpoint.pt")
    state["algorithm"]["models"] = None
    save_checkpoint(dropped / "checkpoint.pt", state)

    result = _compact_cli(folder)
    assert result.returncode == 0, result.stderr
    assert "MB ->" in result.stdout
    algorithm = torch.load(folder / "checkpoint.pt", weights_only=True)["algorithm"]
    loglik = algorithm["models"][COMPACT]
    assert loglik.shape[1] == algorithm["data"]["x"].shape[0] and torch.isfinite(loglik).all()
    size = (folder / "checkpoint.pt").stat().st_size
    assert compact_checkpoint(folder) == (size, size), "already compact: left as it is"

    run(cfg, out_dir=folder, progress=False)
    run(cfg, out_dir=dropped, progress=False)
    want = _deterministic_columns(read_metrics(straight / "metrics.csv"))
    assert _deterministic_columns(read_metrics(folder / "metrics.csv")) == want
    assert _deterministic_columns(read_metrics(dropped / "metrics.csv"))[2] != want[2], \
        "without the samples the resume must differ, else this test proves nothing"


def test_compact_names_a_missing_or_corrupt_checkpoint_and_keeps_the_file(tmp_path):
    result = _compact_cli(tmp_path)
    assert result.returncode == 2
    assert f"{tmp_path} has no checkpoint.pt to compact" in result.stderr
    (tmp_path / "checkpoint.pt").write_bytes(b"not a checkpoint")
    result = _compact_cli(tmp_path)
    assert result.returncode == 2
    assert "checkpoint.pt cannot be read as a checkpoint" in result.stderr
    assert (tmp_path / "checkpoint.pt").read_bytes() == b"not a checkpoint"

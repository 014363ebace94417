"""Results that cannot be clobbered, where the CLI table of test_bad_input.py does not
fit: SIGTERM at a known moment, links planted at the fixed names of temporaries and locks, a
transfer source resolved from another working directory, and the committed results, which must
still be re-used."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from rombrl_lite.config import ExperimentConfig
from rombrl_lite.experiment import check_config, run
from rombrl_lite.results import (
    BadRunFolder,
    ConfigMismatch,
    atomic_write_text,
    check_finished,
    load_checkpoint,
    migrate_record,
    read_config,
    read_metrics,
    read_runs,
    run_lock,
    write_csv,
)

REPO = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "MPLBACKEND": "Agg"}
RUN = ["run", "--task", "diff_drive", "--method", "me_trpo", "--profile", "smoke", "--no-progress",
       "--threads", "1"]


def _victim(tmp_path: Path) -> Path:
    victim = tmp_path / "victim.txt"
    victim.write_text("precious\n")
    return victim


def _metrics_rows(outer: int) -> list[dict]:
    return [{"iteration": i, "train_transitions": 200 * (i + 1), "real_steps": 600 * (i + 1),
             "eval_return_mean": -1000.0 + i, "eval_return_std": 0.0} for i in range(outer)]


# ---- links at fixed names -----------------------------------------------------------------------
def test_a_lock_that_is_a_link_is_refused_and_its_target_kept(tmp_path):
    victim = _victim(tmp_path)
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / ".lock").symlink_to(victim)
    with pytest.raises(BadRunFolder, match=r"run/\.lock is a symbolic link.*remove it"):
        with run_lock(folder):
            pass
    assert victim.read_text() == "precious\n"


def test_a_lock_that_is_a_hard_link_is_refused_and_its_target_kept(tmp_path):
    victim = _victim(tmp_path)
    folder = tmp_path / "run"
    folder.mkdir()
    os.link(victim, folder / ".lock")
    with pytest.raises(BadRunFolder, match=r"run/\.lock is not a plain file of its own"):
        with run_lock(folder):
            pass
    assert victim.read_text() == "precious\n"


def test_an_atomic_write_follows_no_link_planted_at_a_temporary_name(tmp_path):
    """A link at the temporary name a write used to take (``.NAME.<pid>.tmp``, predictable) is
    neither followed nor removed; the target is written as a plain file."""
    victim = _victim(tmp_path)
    planted = tmp_path / f".config.json.{os.getpid()}.tmp"
    planted.symlink_to(victim)
    atomic_write_text(tmp_path / "config.json", "new\n")
    assert victim.read_text() == "precious\n"
    assert not (tmp_path / "config.json").is_symlink()
    assert (tmp_path / "config.json").read_text() == "new\n"
    assert planted.is_symlink(), "someone else's file at a temporary name was removed"


def test_an_atomic_write_never_opens_an_existing_temporary(tmp_path, monkeypatch):
    """Even at a guessed name (here: forced) the temporary is created fresh (O_EXCL): the write
    is refused, the link and its target are kept."""
    from rombrl_lite import results

    victim = _victim(tmp_path)
    monkeypatch.setattr(results.secrets, "token_hex", lambda n: "guessed")
    planted = tmp_path / f".DONE.{os.getpid()}.guessed.tmp"
    planted.symlink_to(victim)
    with pytest.raises(FileExistsError):
        atomic_write_text(tmp_path / "DONE", "x\n")
    assert victim.read_text() == "precious\n" and planted.is_symlink()
    assert not (tmp_path / "DONE").exists()


def test_the_curve_follows_no_link_planted_at_its_temporary_name(tmp_path):
    from rombrl_lite.plotting import plot_run

    victim = _victim(tmp_path)
    folder = tmp_path / "run"
    folder.mkdir()
    cfg = ExperimentConfig("diff_drive", "me_trpo", "smoke", seed=0)
    (folder / "config.json").write_text(json.dumps(check_config(cfg)))
    write_csv(folder / "metrics.csv", _metrics_rows(2))
    (folder / ".curve.png.tmp").symlink_to(victim)
    plot_run(folder)
    assert victim.read_text() == "precious\n"
    assert not (folder / "curve.png").is_symlink()
    assert (folder / "curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# ---- metrics read by the notebooks --------------------------------------------------------------
def test_read_runs_names_the_file_of_a_missing_column(tmp_path):
    rows = [{k: v for k, v in row.items() if k != "real_steps"} for row in _metrics_rows(2)]
    write_csv(tmp_path / "metrics.csv", rows)
    with pytest.raises(BadRunFolder, match=rf"{tmp_path}/metrics.csv has no column\(s\) "
                                           r"real_steps"):
        read_runs({"key": [tmp_path]})


def test_read_metrics_refuses_a_row_whose_fields_shifted(tmp_path):
    write_csv(tmp_path / "metrics.csv", _metrics_rows(2))
    lines = (tmp_path / "metrics.csv").read_text().splitlines()
    lines[1] = lines[1].replace(",600,", ",", 1)  # a value lost: the columns after it shift
    (tmp_path / "metrics.csv").write_text("\n".join(lines) + "\n")
    with pytest.raises(BadRunFolder, match="metrics.csv: line 2 has 4 fields but its header 5"):
        read_metrics(tmp_path / "metrics.csv")


# ---- transfer sources are recorded by what they are ---------------------------------------------
def _finished_source(folder: Path, done: str) -> None:
    folder.mkdir(parents=True)
    source = ExperimentConfig("diff_drive", "me_trpo", "smoke", seed=0)
    (folder / "config.json").write_text(json.dumps(check_config(source)))
    (folder / "DONE").write_text(done)


def _target(transfer_from: str) -> ExperimentConfig:
    return ExperimentConfig("diff_drive_switched", "me_trpo", "smoke", seed=0,
                            options={"transfer_from": transfer_from})


def test_a_transfer_run_is_reused_for_its_source_run_and_not_for_another(tmp_path, monkeypatch):
    """A finished target made from ``src`` in one working directory: from another one, where
    ``src`` is another run (the same config, run again), it is refused; the same source named by
    its absolute path is the same run, re-used."""
    first, second = tmp_path / "a", tmp_path / "b"
    _finished_source(first / "src", "2020-01-01T00:00:00+0000\n")
    _finished_source(second / "src", "2021-06-01T00:00:00+0000\n")
    target = tmp_path / "target"
    target.mkdir()
    monkeypatch.chdir(first)
    cfg = _target("src")
    record = check_config(cfg)
    assert record["transfer_source"]["folder"] == str(first / "src")
    (target / "config.json").write_text(json.dumps(record))
    write_csv(target / "metrics.csv", _metrics_rows(cfg.budget.outer))
    (target / "DONE").write_text("done\n")
    assert run(cfg, out_dir=target, progress=False) == target

    monkeypatch.chdir(second)
    with pytest.raises(ConfigMismatch, match=r"holds a run with a different config: "
                                             r"transfer_source\.done is '2020-01-01"):
        run(_target("src"), out_dir=target, progress=False)
    assert run(_target(str(first / "src")), out_dir=target, progress=False) == target
    assert sorted(p.name for p in target.iterdir()) == ["DONE", "config.json", "metrics.csv"]


def _committed_runs() -> list[tuple[Path, dict]]:
    """The committed finished runs (DONE) and their stored configs; not notebook 03's own
    folders, whose config.json is not a run config."""
    out = []
    for done in sorted(REPO.glob("results/**/DONE")):
        config = done.parent / "config.json"
        raw = json.loads(config.read_text()) if config.is_file() else {}
        stored = read_config(done.parent)["config"] if "budget" in raw.get("config", {}) else {}
        if "budget" in stored:
            out.append((done.parent, stored))
    return out


def test_the_committed_results_are_still_reused(monkeypatch):
    """From notebooks/, where the notebooks run: every committed finished run is re-used as it
    is (its config, its metrics). The transfer runs' config.json records the source relative to
    notebooks/ (notebook 05 passes os.path.relpath) and no source identity: they are re-used
    with the source as typed there, and as an absolute path."""
    runs = _committed_runs()
    transfers = [(f, s) for f, s in runs if "transfer_from" in s["options"]]
    assert len(runs) > 100 and transfers, "the committed results are not there"
    monkeypatch.chdir(REPO / "notebooks")
    for folder, stored in runs:
        cfg = ExperimentConfig.from_dict(stored)
        assert check_finished(folder, check_config(cfg), cfg.budget.outer), folder
    for folder, stored in transfers:
        source = Path(stored["options"]["transfer_from"]).resolve()
        cfg = ExperimentConfig.from_dict({**stored, "options": {**stored["options"],
                                                                "transfer_from": str(source)}})
        assert check_finished(folder, check_config(cfg), cfg.budget.outer), folder


def test_a_record_from_before_the_renames_is_migrated_and_todays_is_left_alone():
    """Fields renamed (budget rollout -> transitions, samples -> sim_steps) and values renamed
    (prior "original_code" -> "per_parameter") come back in today's words; a record already in
    them, and the input itself, are unchanged."""
    old = {"config": {"budget": {"rollout": 400, "samples": 4000},
                      "options": {"prior": "original_code"}},
           "resolved": {"budget": {"rollout": 400, "samples": 4000},
                        "settings": {"dynamics": {"prior": "original_code", "hidden": [8]}}}}
    before = json.dumps(old)
    new = migrate_record(old)
    assert new["config"]["budget"] == new["resolved"]["budget"] == {"transitions": 400,
                                                                    "sim_steps": 4000}
    assert new["config"]["options"]["prior"] == "per_parameter"
    assert new["resolved"]["settings"]["dynamics"] == {"prior": "per_parameter", "hidden": [8]}
    assert json.dumps(old) == before
    assert migrate_record(new) == new
    paper = {"resolved": {"settings": {"dynamics": {"prior": "paper"}}}}
    assert migrate_record(paper) == paper


# ---- SIGTERM ------------------------------------------------------------------------------------
#: ``rombrl-lite`` whose second outer iteration first waits (prints, then sleeps): a SIGTERM
#: then arrives at a known moment, after the first checkpoint.
WAITING = """
import sys, time
from rombrl_lite import algorithms, cli
iterate = algorithms.ModelBased.iterate
def waiting(self):
    if self.iteration == 1:
        print("waiting", flush=True)
        time.sleep(120)
    return iterate(self)
algorithms.ModelBased.iterate = waiting
sys.exit(cli.main(sys.argv[1:]))
"""


def _deterministic(rows):
    return [{k: v for k, v in r.items() if not k.endswith("_s")} for r in rows]


def test_sigterm_stops_a_run_in_one_line_and_it_resumes_to_the_same_metrics(tmp_path):
    """Exit code 143 (128 + SIGTERM), one line on stderr saying how to resume; the checkpoint of
    the first iteration is intact, and the resumed run ends as an uninterrupted one."""
    folder = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-c", WAITING, *RUN, "--out-dir", folder],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
    try:
        while (line := proc.stdout.readline()) and line.strip() != "waiting":
            pass
        assert line.strip() == "waiting", proc.stderr.read()
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    lines = err.strip().splitlines()
    assert proc.returncode == 143, err
    assert len(lines) == 1 and lines[0].startswith("rombrl-lite run: stopped by SIGTERM"), err
    assert "resumes from its last checkpoint" in lines[0]
    assert len(load_checkpoint(folder / "checkpoint.pt")["metrics"]) == 1
    assert len(read_metrics(folder / "metrics.csv")) == 1
    assert not (folder / "DONE").exists() and not list(folder.glob(".*.tmp"))

    straight = tmp_path / "straight"
    for target in (folder, straight):
        result = subprocess.run([sys.executable, "-m", "rombrl_lite", *RUN, "--out-dir", target],
                                capture_output=True, text=True, env=ENV, timeout=300)
        assert result.returncode == 0, result.stderr
    assert _deterministic(read_metrics(folder / "metrics.csv")) == \
        _deterministic(read_metrics(straight / "metrics.csv"))


def test_main_leaves_the_sigterm_handler_as_it_found_it():
    from rombrl_lite import cli

    before = signal.getsignal(signal.SIGTERM)
    assert cli.main(["list"]) == 0
    assert signal.getsignal(signal.SIGTERM) is before

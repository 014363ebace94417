"""Provenance: every result is from a clean tree or carries the diff it ran with.

A run records the git commit, whether the tracked code differed from it (``git_dirty``) and, when
it did, the diff itself (``provenance.diff`` beside config.json, its sha256 in config.json); and
the CPU it ran on. The runs committed before that rule are listed in results/LEGACY_DIRTY.txt, a
list that may only shrink.
"""

import hashlib
import json
import shutil
import subprocess
from pathlib import Path

import pytest
import torch

from rombrl_lite.precision import cpu_has_bf16
from rombrl_lite.results import DIFF_FILE, provenance, write_config

RESULTS = Path(__file__).resolve().parent.parent / "results"
LEGACY = RESULTS / "LEGACY_DIRTY.txt"
#: The legacy list's length when it was frozen: it may only shrink.
FROZEN = 133


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _proven(folder: Path) -> bool:
    """Whether a run folder says which code produced it: a clean tree's commit, or a dirty
    tree's commit and the diff file that the recorded hash names."""
    prov = json.loads((folder / "config.json").read_text()).get("provenance")
    if not isinstance(prov, dict) or not prov.get("git_commit"):
        return False
    if prov.get("git_dirty") is False:
        return True
    diff = folder / DIFF_FILE
    return diff.is_file() and _sha256(diff) == prov.get("git_diff_sha256")


def _legacy() -> list[str]:
    lines = [line.strip() for line in LEGACY.read_text().splitlines()]
    return [line for line in lines if line and not line.startswith("#")]


def test_every_committed_run_is_clean_or_carries_its_diff_or_is_legacy():
    runs = {p.parent.relative_to(RESULTS).as_posix() for p in RESULTS.rglob("config.json")}
    legacy = _legacy()
    assert len(legacy) == len(set(legacy)), "a folder is listed twice in LEGACY_DIRTY.txt"
    assert len(legacy) <= FROZEN, "LEGACY_DIRTY.txt may only shrink: new runs carry their diff"
    for name in legacy:
        assert name in runs, f"{name} is gone: delete its line from LEGACY_DIRTY.txt"
        assert not _proven(RESULTS / name), (f"{name} now says which code produced it: delete "
                                             f"its line from LEGACY_DIRTY.txt")
    unproven = sorted(name for name in runs - set(legacy) if not _proven(RESULTS / name))
    assert not unproven, (f"runs from a dirty tree without their {DIFF_FILE} (or with one that "
                          f"does not match its hash): {unproven[:5]}; re-run them from a clean "
                          f"tree (results/README.md)")
    print(f"\n{len(runs) - len(legacy)} proven runs, {len(legacy)} legacy")


def test_provenance_records_the_cpu():
    cpu = provenance()["cpu"]
    assert cpu["capability"] == torch.backends.cpu.get_cpu_capability()
    assert cpu["bf16"] is cpu_has_bf16()
    assert cpu["model"] is None or (isinstance(cpu["model"], str) and cpu["model"])
    gpus = provenance()["gpus"]  # the GPUs a device=cuda run could have used: none here
    assert gpus == [torch.cuda.get_device_name(i) for i in range(torch.cuda.device_count())]


@pytest.fixture
def repo(tmp_path) -> Path:
    """A git repository with one committed code file and one committed result."""
    if shutil.which("git") is None:
        pytest.skip("git is not installed")
    repo = tmp_path / "repo"
    (repo / "results").mkdir(parents=True)
    (repo / "code.py").write_text("x = 1\n")
    (repo / "results" / "old.csv").write_text("a\n1\n")
    for args in (["init", "-q"], ["add", "."], ["-c", "user.name=t", "-c", "user.email=t@t",
                                                 "commit", "-qm", "one"]):
        subprocess.run(["git", *args], cwd=repo, check=True, capture_output=True)
    return repo


def test_a_dirty_tree_leaves_its_diff_and_a_clean_one_none(repo, tmp_path):
    run = tmp_path / "run"
    run.mkdir()

    def start() -> dict:  # what a run starting in ``run`` records
        write_config(run, {"config": {}}, repo)
        return json.loads((run / "config.json").read_text())["provenance"]

    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=repo, capture_output=True,
                          text=True, check=True).stdout.strip()
    (repo / "results" / "old.csv").write_text("a\n2\n")  # outputs are not code
    clean = start()
    assert (clean["git_commit"], clean["git_dirty"]) == (head, False)
    assert "git_diff_sha256" not in clean and not (run / DIFF_FILE).exists()

    (repo / "code.py").write_text("x = 2\n")
    dirty = start()
    assert (dirty["git_commit"], dirty["git_dirty"]) == (head, True)
    assert dirty["git_diff_sha256"] == _sha256(run / DIFF_FILE)
    assert dirty == provenance(repo)
    text = (run / DIFF_FILE).read_text()
    assert "+x = 2" in text and "old.csv" not in text
    # the diff is the tree's: applied in reverse it gives back the commit's code
    subprocess.run(["git", "apply", "-R", str(run / DIFF_FILE)], cwd=repo, check=True)
    assert (repo / "code.py").read_text() == "x = 1\n"

    assert start()["git_dirty"] is False
    assert not (run / DIFF_FILE).exists(), "a clean start keeps no stale diff"


def test_a_run_writes_its_provenance_and_diff(tmp_path):
    """A real (smoke) run: clean, or its diff file matches the hash in its config.json."""
    from rombrl_lite.config import ExperimentConfig
    from rombrl_lite.experiment import run

    folder = run(ExperimentConfig("diff_drive", "trpo", profile="smoke"), tmp_path / "run",
                 progress=False)
    prov = json.loads((folder / "config.json").read_text())["provenance"]
    assert set(prov["cpu"]) == {"model", "capability", "bf16"}
    if prov["git_commit"] is None:
        pytest.skip("not run from a git checkout")
    assert _proven(folder)
    assert (folder / DIFF_FILE).exists() is prov["git_dirty"]

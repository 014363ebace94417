"""The results folder's files: atomic writes, safe checkpoint loading, one writer per folder."""

import subprocess
import sys

import pytest
import torch

from rombrl_lite.results import (
    CorruptCheckpoint,
    RunLocked,
    load_checkpoint,
    read_metrics,
    run_lock,
    save_checkpoint,
    write_csv,
)


def test_checkpoint_round_trip_with_rng_states(tmp_path):
    import random

    import numpy as np

    state = {
        "weights": torch.randn(3, 4),
        "torch_rng": torch.get_rng_state(),
        "numpy_rng": np.random.default_rng(1).bit_generator.state,
        "python_rng": random.Random(2).getstate(),
        "rows": [{"real_steps": 400, "eval_return_mean": 1.5}],
    }
    save_checkpoint(tmp_path / "checkpoint.pt", state)
    back = load_checkpoint(tmp_path / "checkpoint.pt")
    assert torch.equal(back["weights"], state["weights"])
    assert back["numpy_rng"] == state["numpy_rng"]
    assert random.Random().setstate(back["python_rng"]) is None
    assert not list(tmp_path.glob(".*.tmp")), "temporary file left behind"


def test_corrupt_checkpoint_is_named_and_kept(tmp_path):
    path = tmp_path / "checkpoint.pt"
    save_checkpoint(path, {"x": torch.ones(1000)})
    path.write_bytes(path.read_bytes()[:500])  # truncated, as by a full disk
    with pytest.raises(CorruptCheckpoint, match="checkpoint.pt cannot be read"):
        load_checkpoint(path)
    assert path.exists(), "a corrupt checkpoint must not be deleted"


def test_unsafe_pickle_is_refused(tmp_path):
    path = tmp_path / "checkpoint.pt"
    torch.save({"obj": object.__new__(subprocess.Popen)}, path, _use_new_zipfile_serialization=True)
    with pytest.raises(CorruptCheckpoint):
        load_checkpoint(path)  # weights_only=True refuses arbitrary classes


def test_metrics_round_trip(tmp_path):
    rows = [{"iteration": 0, "real_steps": 400, "eval_return_mean": -3.25},
            {"iteration": 1, "real_steps": 800, "eval_return_mean": 2.0, "model_nll": 0.5}]
    write_csv(tmp_path / "metrics.csv", rows)
    back = read_metrics(tmp_path / "metrics.csv")
    assert back[0]["real_steps"] == 400 and back[1]["model_nll"] == 0.5
    assert back[0]["model_nll"] == ""  # a column that appears later is empty before


def test_one_writer_per_folder(tmp_path):
    holder = subprocess.Popen(
        [sys.executable, "-c",
         "import sys, time; from pathlib import Path; from rombrl_lite.results import run_lock\n"
         "with run_lock(Path(sys.argv[1])):\n    print('held', flush=True); time.sleep(30)",
         str(tmp_path)],
        stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(RunLocked, match="being written by another process"):
            with run_lock(tmp_path):
                pass
    finally:
        holder.kill()  # SIGKILL: the kernel releases the flock with the process
        holder.wait()
    with run_lock(tmp_path):  # free again after the holder died
        pass

"""Run one experiment into a results folder, with checkpoints and resume (docs/results.md).

``results/<experiment>/<task>/<method>/seed<N>/``

* ``config.json``  the run's config, its full resolved settings tree, and provenance (package
  version, git commit, library versions)
* ``metrics.csv``  one row per outer iteration (train_transitions, real_steps, eval_return_mean,
  ...), always re-derived from the checkpoint
* ``checkpoint.pt`` the latest state (models, policy, optimisers, RNG states, data, metrics) and
  the config it belongs to
* ``DONE``         written last; on re-use the folder's config.json and metrics.csv are checked
  (a damaged metrics.csv is rebuilt from checkpoint.pt when that is there, else refused)

Every file is written atomically (:mod:`rombrl_lite.results`), so a run killed at any moment
leaves either the old or the new version, never half a file. A killed run started again resumes
from its last checkpoint and ends with the same metrics as an uninterrupted one (CPU, same
seed), because every random number comes from generators whose states are in the checkpoint.
Two processes cannot write one folder at once (an ``flock`` on ``.lock``, released by the kernel
even when the holder is killed). Nothing is clobbered: a folder without checkpoint.pt is started
from scratch only when it holds no metrics.csv (rows that could not be resumed) and no config.json
of another run. The folder's lock, checks, opening and restoring live in
:mod:`rombrl_lite.results`; this module is the run's loop over them.
"""

from __future__ import annotations

import json
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Protocol

import torch

from .algorithms import ModelBased
from .baselines import build_baseline
from .config import MODEL_FREE, ExperimentConfig, Settings, resolve, resolved_dict
from .precision import DEFAULT_DEVICE, torch_device
from .results import (
    BadRunFolder,
    CorruptCheckpoint,
    atomic_write_text,
    check_finished,
    checkpoint_state,
    load_checkpoint,
    metrics_row,
    open_run,
    rebuild_metrics,
    recorded_threads,
    remove_stale_tmp,
    run_lock,
    save_checkpoint,
    write_csv,
)
from .transfer import check_source, source_identity


class Algorithm(Protocol):
    """What :func:`run` drives: one call of ``iterate`` is one outer iteration, returning its
    metrics (columns of :data:`rombrl_lite.results.COLUMNS`; :func:`run` makes them a row)."""

    def iterate(self) -> dict[str, Any]: ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...


# ---- the run ------------------------------------------------------------------------------------
def make_algorithm(cfg: ExperimentConfig, settings: Settings | None = None,
                   progress: bool = False) -> Algorithm:
    """Build the method named by ``cfg.method`` from its resolved settings (resolved here when
    not given): a model-based loop (:mod:`rombrl_lite.algorithms`, given the transfer source's
    data and model when its settings name one) or a model-free baseline
    (:mod:`rombrl_lite.baselines`)."""
    if not isinstance(cfg, ExperimentConfig):
        raise TypeError(f"cfg must be an ExperimentConfig, got {type(cfg).__name__}")
    if settings is None:
        settings = _checked(cfg)[0]
    if cfg.method in MODEL_FREE:
        return build_baseline(cfg, settings, progress)
    source = getattr(settings, "transfer_from", None)
    return ModelBased(cfg, settings, progress,
                      source=None if source is None else source_state(source))


def check_config(cfg: ExperimentConfig) -> dict[str, Any]:
    """Validate ``cfg`` and resolve its settings tree without building anything (cheap: call it
    before writing a results folder); returns what config.json records (``config`` and
    ``resolved``, and for a transfer run ``transfer_source``: which run its source is)."""
    return _checked(cfg)[1]


def _checked(cfg: ExperimentConfig) -> tuple[Settings, dict[str, Any]]:
    """(the run's settings, its record): resolved once, the transfer source checked."""
    if not isinstance(cfg, ExperimentConfig):
        raise TypeError(f"cfg must be an ExperimentConfig, got {type(cfg).__name__}")
    settings = resolve(cfg)
    record = {"config": cfg.to_dict(), "resolved": resolved_dict(cfg, settings)}
    if getattr(settings, "transfer_from", None) is not None:
        check_source(cfg, settings)
        record["transfer_source"] = source_identity(settings.transfer_from)
    return settings, _plain(record)


def run(
    cfg: ExperimentConfig,
    out_dir: str | Path | None = None,
    results_root: str | Path = "results",
    progress: bool = True,
    build=make_algorithm,
    stop_at: int | None = None,
) -> Path:
    """Run (or resume, or re-use when DONE) one experiment; return its folder.

    ``out_dir`` defaults to ``cfg.run_dir(results_root)``. The config (with the method's options)
    is validated and resolved, and the folder checked, before any work starts. A finished folder
    whose files check out is re-used without writing anything (no lock either: finished results
    on a read-only disk are usable). ``stop_at``: return after that many outer iterations have
    been done (in all), without DONE: a long run split over several calls (or sessions), each
    resuming from the last checkpoint.
    """
    settings, record = _checked(cfg)  # resolved and checked once, before anything is written
    folder = Path(out_dir) if out_dir is not None else cfg.run_dir(results_root)
    outer = cfg.budget.outer
    end = outer if stop_at is None else min(_check_stop_at(stop_at), outer)
    if (folder / "DONE").exists() and check_finished(folder, record, outer):
        return folder  # finished: re-used as it is, nothing written
    # to compute, the machine must have the GPU the settings ask for: else refused here
    torch_device(getattr(settings, "device", DEFAULT_DEVICE))
    with run_lock(folder):
        remove_stale_tmp(folder)  # writes killed half-way (we hold the lock)
        if (folder / "DONE").exists():
            if not check_finished(folder, record, outer):
                rebuild_metrics(folder, record, outer)
            return folder
        algo, rows, wall = open_run(folder, record, outer,
                                    lambda: build(cfg, settings, progress=progress))
        with _progress(cfg, len(rows), progress) as advance:
            for it in range(len(rows), end):  # one outer iteration, then its checkpoint
                t0 = time.perf_counter()
                row = metrics_row(**algo.iterate())
                wall += time.perf_counter() - t0
                rows.append({"iteration": it, **row, "wall_s": round(wall, 3)})
                state = checkpoint_state(algo, rows, wall, record)
                save_checkpoint(folder / "checkpoint.pt", state)
                write_csv(folder / "metrics.csv", rows)
                advance(row)
        if len(rows) == outer:  # else stopped on request: resumable, not finished
            # re-derived from the checkpoint's rows: a kill between the last checkpoint and its
            # metrics write leaves metrics.csv one row short, and the resume lands here at once
            write_csv(folder / "metrics.csv", rows)
            atomic_write_text(folder / "DONE", time.strftime("%Y-%m-%dT%H:%M:%S%z\n"))
    return folder


def _check_stop_at(stop_at: Any) -> int:
    if not isinstance(stop_at, int) or isinstance(stop_at, bool) or stop_at < 1:
        raise ValueError(f"stop_at must be a positive int (outer iterations), got {stop_at!r}")
    return stop_at


# ---- what else reads a checkpoint: a transfer target (its source's), and compacting ------------
def source_state(source_dir: str | Path) -> dict[str, Any]:
    """What a transfer target keeps from its source's last checkpoint (weights_only load;
    :meth:`~rombrl_lite.algorithms.ModelBased.transfer_state`). Needed only to start a target
    run: a finished target re-uses its results without it. Every problem is named as the
    SOURCE run's (its file, and to re-run the source), not this run's."""
    path = Path(source_dir) / "checkpoint.pt"
    where = f"option transfer_from={str(source_dir)!r}"
    redo = "re-run the source run (delete its folder and run it again), or restore the file"
    if not path.is_file():
        raise ValueError(f"{where}: the source run's checkpoint.pt is missing (only the "
                         f"summaries were kept?); {redo}")
    state = load_checkpoint(path, hint=f"This is the transfer SOURCE's file ({where}): {redo}.")
    try:
        return ModelBased.transfer_state(state["algorithm"])
    except (KeyError, TypeError, AttributeError) as err:
        what = f"no entry {err.args[0]!r}" if isinstance(err, KeyError) and err.args else \
            "not a run's state"
        raise CorruptCheckpoint(f"{path}, the transfer source's checkpoint ({where}), holds no "
                                f"model-based run state ({what}); {redo}") from None


def compact_checkpoint(folder: str | Path) -> tuple[int, int]:
    """Shrink a stopped run's ``checkpoint.pt`` to what resuming it needs; return its size in
    bytes before and after.

    An online run checkpoints its k posterior samples (or ensemble members) because the next
    online fit starts from them, but that fit reads them only through their log-likelihoods of
    the data so far ([k, N], :func:`rombrl_lite.online.data_log_likelihood`). This stores those
    instead (a paper-size BNN's 20 samples of 2x1024 networks: 91-94 MB -> 6-7 MB), computed
    with the torch thread count config.json records (a damaged one is named, nothing written),
    so that the resumed run ends with the same metrics as an uninterrupted one (tested): a long
    run's resume point small enough to commit, and go on with on another machine. The samples
    themselves are gone from the file. A checkpoint without samples (offline and model-free runs
    keep none) or already compact is left as it is. Refused while a process is writing the run
    (its lock)."""
    folder = Path(folder)
    path = folder / "checkpoint.pt"
    if not path.is_file():
        raise BadRunFolder(f"{folder} has no checkpoint.pt to compact")
    with run_lock(folder):
        before = path.stat().st_size
        state = load_checkpoint(path, hint="It was left in place.")
        algorithm = state.get("algorithm") if isinstance(state, dict) else None
        if not isinstance(algorithm, dict) or not isinstance(algorithm.get("data"), dict):
            raise CorruptCheckpoint(f"{path} holds no model-based run state (no algorithm data)")
        threads = recorded_threads(folder)
        previous_threads = torch.get_num_threads()
        torch.set_num_threads(threads or previous_threads)
        try:
            compact = ModelBased.compact_state(algorithm)
        except (KeyError, TypeError, ValueError, RuntimeError, AttributeError):
            raise CorruptCheckpoint(f"{path}: its posterior samples or data cannot be read; it "
                                    f"was left in place") from None
        finally:
            torch.set_num_threads(previous_threads)
        if compact is None:
            return before, before
        save_checkpoint(path, {**state, "algorithm": compact})
        return before, path.stat().st_size


def _plain(doc: Any) -> Any:
    return json.loads(json.dumps(doc))


@contextmanager
def _progress(cfg: ExperimentConfig, start: int, enabled: bool):
    """A tqdm bar over the outer iterations (with ETA) while the block runs: yields the function
    that advances it by one metrics row (nothing when disabled)."""
    if not enabled:
        yield lambda row: None
        return
    from tqdm.auto import tqdm

    bar = tqdm(total=cfg.budget.outer, initial=start, unit="iter",
               desc=f"{cfg.task}/{cfg.method}/seed{cfg.seed}")

    def advance(row: dict[str, Any]) -> None:
        bar.update(1)
        bar.set_postfix(ret=f"{row.get('eval_return_mean', float('nan')):.1f}",
                        steps=row.get("real_steps"))

    try:
        yield advance
    finally:
        bar.close()

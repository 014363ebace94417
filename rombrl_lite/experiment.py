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
of another run.
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import stat
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Protocol

import torch

from .algorithms import ModelBased
from .baselines import build_baseline
from .config import MODEL_FREE, ExperimentConfig, Settings, resolve, resolved_dict
from .precision import DEFAULT_DEVICE, torch_device
from .records import describe, run_diffs
from .results import (
    BadRunFolder,
    CorruptCheckpoint,
    atomic_write_text,
    check_metrics,
    load_checkpoint,
    migrate_record,
    read_config,
    record_resume,
    remove_stale_tmp,
    save_checkpoint,
    write_config,
    write_csv,
)
from .transfer import check_source, source_identity


class Algorithm(Protocol):
    """What :func:`run` drives: one call of ``iterate`` is one outer iteration."""

    def iterate(self) -> dict[str, Any]: ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...


class RunLocked(RuntimeError):
    """Another process is writing this run folder."""


class ConfigMismatch(RuntimeError):
    """The folder (or its checkpoint) holds a run with a different config; nothing was
    overwritten."""


@contextmanager
def run_lock(folder: Path):
    """Hold an exclusive lock on ``folder/.lock`` for the duration of the block. A ``.lock``
    that is a link (symbolic or hard) or not a plain file is refused, never written through."""
    folder.mkdir(parents=True, exist_ok=True)
    lock = folder / ".lock"
    try:
        fd = os.open(lock, os.O_CREAT | os.O_RDWR | os.O_NOFOLLOW, 0o644)
    except OSError as err:
        if err.errno == errno.ELOOP and lock.is_symlink():
            raise BadRunFolder(f"{lock} is a symbolic link (to {os.readlink(lock)}), not a lock "
                               f"file; it was not followed: remove it") from None
        raise
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode) or info.st_nlink != 1:
            raise BadRunFolder(f"{lock} is not a plain file of its own (another file's hard "
                               f"link, or a device or pipe); it was not written: remove it")
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise RunLocked(f"{folder} is being written by another process") from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        yield
    finally:
        os.close(fd)  # closing releases the flock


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
                _rebuild_metrics(folder, record, outer)
            return folder
        algo, rows, wall = _open(folder, cfg, settings, record, build, progress)
        with _progress(cfg, len(rows), progress) as advance:
            for it in range(len(rows), end):  # one outer iteration, then its checkpoint
                t0 = time.perf_counter()
                row = algo.iterate()
                wall += time.perf_counter() - t0
                rows.append({"iteration": it, **row, "wall_s": round(wall, 3)})
                save_checkpoint(folder / "checkpoint.pt", _checkpoint(algo, rows, wall, record))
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


# ---- the checkpoint: {"algorithm": the method's state_dict(), "metrics": the rows so far,
# "wall_s": seconds, "run": the run's record}; only this section reads or writes its layout ----
def _checkpoint(algo: Algorithm, rows: list[dict], wall: float, record: dict) -> dict:
    return {"algorithm": algo.state_dict(), "metrics": rows, "wall_s": wall, "run": record}


def _open(folder: Path, cfg: ExperimentConfig, settings: Settings, record: dict[str, Any],
          build, progress: bool) -> tuple[Algorithm, list[dict], float]:
    """The run's algorithm and its rows and wall seconds so far: restored from the folder's
    checkpoint.pt (checked to be this run's), or fresh, with config.json written (after
    checking that the folder holds nothing of another run, nothing that would be lost)."""
    path = folder / "checkpoint.pt"
    state = None
    if path.exists():
        check_same_config(folder, record)
        state = load_checkpoint(path)
        _check_checkpoint_run(path, state, record)
    else:
        _check_nothing_lost(folder, record)
    # built before config.json is written: a run that cannot be built (out of memory) leaves
    # no config.json that would refuse the same command with smaller sizes
    algo = build(cfg, settings, progress=progress)
    if state is None:
        write_config(folder, record)
        return algo, [], 0.0
    rows, wall = _restore(algo, path, state, cfg)
    if len(rows) < cfg.budget.outer:
        record_resume(folder, len(rows))  # this piece may run on another CPU or commit
    return algo, rows, wall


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
        threads = _recorded_threads(folder)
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


def _check_nothing_lost(folder: Path, record: dict[str, Any]) -> None:
    """A folder without checkpoint.pt (and DONE) is started from scratch only where that loses
    nothing: a config.json there must be this run's, and a metrics.csv cannot be resumed (its
    rows would be overwritten), e.g. a committed summary whose checkpoint is not in the tree."""
    has_config = (folder / "config.json").exists()
    if has_config:
        check_same_config(folder, record)
    if (folder / "metrics.csv").exists():
        what = "this run's results" if has_config else "a run's results (no config.json says which)"
        raise BadRunFolder(f"{folder / 'metrics.csv'} holds {what} but there is no checkpoint.pt "
                           f"to resume from; nothing was overwritten: restore checkpoint.pt to "
                           f"resume it, or move the folder away to start this run from scratch")


def _recorded_threads(folder: Path) -> int | None:
    """The torch thread count the run's config.json records (None: recorded before it was);
    :class:`BadRunFolder` naming the file when it is damaged."""
    path = folder / "config.json"
    provenance = read_config(folder).get("provenance", {})
    if not isinstance(provenance, dict):
        raise BadRunFolder(f"{path}: its provenance is not an object; restore the file")
    threads = provenance.get("threads")
    if threads is not None and (type(threads) is not int or threads < 1):
        raise BadRunFolder(f"{path}: provenance.threads is {threads!r}, not a thread count; "
                           f"restore the file")
    return threads


def check_finished(folder: Path, record: dict[str, Any], outer: int) -> bool:
    """For a folder with ``DONE``: is it this run, finished, with a complete metrics.csv?

    True: re-use it as it is (nothing is written). False: metrics.csv is damaged but the
    folder's checkpoint.pt can rebuild it (:func:`run` does, under the lock). Raises
    :class:`ConfigMismatch` for another run's folder and :class:`BadRunFolder` (saying to delete
    the folder) when nothing can rebuild the damage, e.g. in committed summaries, which have no
    checkpoint."""
    check_same_config(folder, record)
    try:
        check_metrics(folder / "metrics.csv", outer)
        return True
    except BadRunFolder as err:
        problem = str(err)
    if not (folder / "checkpoint.pt").is_file():
        raise BadRunFolder(f"{folder} is marked DONE but {problem}, and it has no checkpoint.pt "
                           f"to rebuild it from: delete the folder to recompute this run")
    return False


def _rebuild_metrics(folder: Path, record: dict[str, Any], outer: int) -> None:
    """Write metrics.csv again from the rows of the finished run's checkpoint."""
    path = folder / "checkpoint.pt"
    todo = "delete the folder to recompute this run"
    state = load_checkpoint(path, hint=f"Its metrics.csv is damaged too: {todo}.")
    try:
        _check_checkpoint_run(path, state, record)
    except ConfigMismatch as err:
        raise BadRunFolder(f"{folder}: metrics.csv is damaged and {err}".replace(
            "move it away to start this run from scratch", todo)) from None
    rows = state["metrics"]
    if not isinstance(rows, list) or len(rows) != outer:
        raise BadRunFolder(f"{folder}: metrics.csv is damaged and checkpoint.pt does not hold "
                           f"the {outer} rows of the finished run: {todo}")
    write_csv(folder / "metrics.csv", rows)
    check_metrics(folder / "metrics.csv", outer)


def _restore(algo: Algorithm, path: Path, state: dict, cfg: ExperimentConfig):
    """Load a checkpoint's state into ``algo``; return its metrics rows and wall seconds. A
    file that does not fit this run's algorithm (another task's or method's, or a torch file
    with other keys) is named, in one message, instead of torch's ``load_state_dict`` text."""
    theirs = state.get("algorithm")
    mine = set(algo.state_dict())  # the entries a state of this algorithm has
    if not isinstance(theirs, dict) or set(theirs) != mine:
        found = sorted(map(str, theirs)) if isinstance(theirs, dict) else []
        what = "; ".join(part for part in (
            _names("missing", sorted(mine - set(found))),
            _names("unexpected", sorted(set(found) - mine))) if part)
        raise CorruptCheckpoint(
            f"{path} is not a checkpoint of a {cfg.task}/{cfg.method} run ({what or 'no state'})."
            f" It was left in place: move it away to start this run from scratch.")
    try:
        algo.load_state_dict(theirs)
        rows, wall = list(state["metrics"]), float(state.get("wall_s", 0.0))
        if len(rows) > cfg.budget.outer or not all(isinstance(r, dict) for r in rows):
            raise ValueError("its metrics rows do not fit this run's budget")
    except (KeyError, IndexError, TypeError, ValueError, AttributeError, RuntimeError) as err:
        what = f"missing entry {err.args[0]!r}" if isinstance(err, KeyError) and err.args else (
            "its tensors do not fit this run's networks" if isinstance(err, RuntimeError)
            else "its contents do not fit this run")
        raise CorruptCheckpoint(
            f"{path} is not a checkpoint of a {cfg.task}/{cfg.method} run ({what}). It was left "
            f"in place: move it away to start this run from scratch.") from None
    return rows, wall


def check_same_config(folder: Path, record: dict[str, Any] | ExperimentConfig) -> None:
    """Raise :class:`ConfigMismatch` unless ``folder/config.json`` holds this run (see
    :func:`_run_diffs`). The message names every differing field with both values."""
    if isinstance(record, ExperimentConfig):
        record = check_config(record)
    diffs = run_diffs(read_config(folder), record)
    if diffs:
        raise ConfigMismatch(f"{folder} holds a run with a different config: {describe(diffs)}; "
                             f"use another output folder (or --experiment), or move that one away")


def _check_checkpoint_run(path: Path, state: dict, record: dict[str, Any]) -> None:
    """A checkpoint belongs to the run that wrote it: refuse one of another run."""
    if not isinstance(state, dict) or "algorithm" not in state or "metrics" not in state:
        raise ConfigMismatch(f"{path} is not a checkpoint of a rombrl_lite run (no algorithm "
                             f"state); move it away to start this run from scratch")
    if "run" not in state:
        return  # written before checkpoints recorded their run: config.json was checked
    run_record = migrate_record(state["run"]) if isinstance(state["run"], dict) else {}
    theirs = run_record.get("config") if isinstance(run_record.get("config"), dict) else {}
    mine = record["config"]
    if (theirs.get("task"), theirs.get("method")) != (mine["task"], mine["method"]):
        raise ConfigMismatch(f"{path} is a checkpoint of a {theirs.get('task')}/"
                             f"{theirs.get('method')} run, not of this {mine['task']}/"
                             f"{mine['method']} run; move it away to start this run from scratch")
    diffs = run_diffs(run_record, record)
    if diffs:
        raise ConfigMismatch(f"{path} belongs to another run: {describe(diffs)}; move it away "
                             f"to start this run from scratch")


def _names(kind: str, names: list[str], limit: int = 4) -> str:
    if not names:
        return ""
    more = f" and {len(names) - limit} more" if len(names) > limit else ""
    return f"{kind} entries {', '.join(names[:limit])}{more}"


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

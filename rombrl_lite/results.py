"""The files of a run folder, written atomically and read back safely (docs/results.md).

``results/<experiment>/<task>/<method>/seed<N>/`` holds ``config.json``, ``metrics.csv``,
``checkpoint.pt`` and ``DONE``. This module knows the folder: its files (what notebooks, plots
and the transfer protocol read), the metrics schema, the checkpoint's layout, and a run
folder's life (its lock; whether a finished one is this run and can be re-used; opening one to
resume from its checkpoint, or fresh where that loses nothing). :func:`rombrl_lite.experiment.run`
drives the run's loop through these.

Every write goes to a temporary file in the same folder, is flushed to disk and then renamed
over the target (``os.replace``), so a reader (or a run killed mid-write) sees either the old or
the new version, never half a file.

A run's config.json also records where it came from (docs/results.md §2; :func:`write_config`,
:func:`record_resume`): the package version, the git commit and the diff of an uncommitted
tree, the library versions, the host and its CPU.
"""

from __future__ import annotations

import csv
import errno
import fcntl
import hashlib
import io
import json
import math
import os
import platform
import re
import secrets
import stat
import subprocess
import time
from collections.abc import Callable
from contextlib import contextmanager
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch

from . import __version__
from .precision import cpu_has_bf16
from .records import describe, run_diffs

if TYPE_CHECKING:  # a type name only: experiment.py imports this module
    from .experiment import Algorithm


class CorruptCheckpoint(RuntimeError):
    """checkpoint.pt cannot be read; nothing was deleted."""


class BadRunFolder(RuntimeError):
    """A run folder's config.json or metrics.csv is missing or unreadable."""


# ---- atomic files -------------------------------------------------------------------------------
def write_temporary(path: str | Path, data: bytes) -> Path:
    """Write ``data`` (flushed to disk) into a new hidden file beside ``path`` and return it, for
    an ``os.replace`` onto ``path``. Its name is fresh and unguessable and it is created, never
    opened (``O_EXCL``, ``O_NOFOLLOW``): a file or link planted at a temporary name is neither
    written through nor removed. A failed write removes it; an OSError names ``path``."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(8)}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o666)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
    except OSError as err:
        tmp.unlink(missing_ok=True)
        if err.filename is not None:
            raise
        raise type(err)(err.errno, err.strerror, str(path)) from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return tmp


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (:func:`write_temporary`, then ``os.replace``)."""
    tmp = write_temporary(path, data)
    try:
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)  # only left when the rename failed


def atomic_write_text(path: str | Path, text: str) -> None:
    atomic_write_bytes(path, text.encode())


# ---- checkpoints --------------------------------------------------------------------------------
def save_checkpoint(path: str | Path, state: dict) -> None:
    buf = io.BytesIO()
    torch.save(state, buf)
    atomic_write_bytes(path, buf.getvalue())


def load_checkpoint(path: str | Path, hint: str | None = None) -> dict:
    """Load safely (``weights_only=True``: tensors and plain containers only, no code); a damaged
    file raises :class:`CorruptCheckpoint` and is left in place.

    The message says what is wrong in our words, never torch's: torch's text suggests
    ``weights_only=False``, i.e. running whatever code the file holds. ``hint`` replaces the
    default advice (move the file away to start this run from scratch)."""
    try:
        return torch.load(path, weights_only=True, map_location="cpu")
    except Exception as err:  # noqa: BLE001 - any unpickling failure means the same to the user
        advice = hint or ("It was left in place: move it away to start this run from scratch, "
                          "or restore it.")
        raise CorruptCheckpoint(f"{path} cannot be read as a checkpoint ({_why(err)}). "
                                f"{advice}") from None


def _why(err: Exception) -> str:
    """What is wrong with an unreadable checkpoint, without torch's advice."""
    if isinstance(err, OSError):
        return err.strerror or type(err).__name__
    text = str(err)
    found = re.search(r"GLOBAL ([\w.]+)", text)
    if found:
        return (f"it holds a Python object ({found.group(1)}); a checkpoint holds only tensors "
                f"and plain containers, and nothing else is loaded")
    if isinstance(err, EOFError) or "zip archive" in text or "central directory" in text:
        return "it is empty or truncated"
    return "it is not a torch checkpoint, or it is damaged"


# ---- metrics and tables -------------------------------------------------------------------------
def csv_text(rows: list[dict]) -> str:
    """Rows as CSV text, the columns in order of first appearance."""
    fields: list[str] = []
    for row in rows:
        fields += [k for k in row if k not in fields]
    out = io.StringIO()
    writer = csv.DictWriter(out, fieldnames=fields)
    writer.writeheader()
    writer.writerows(rows)
    return out.getvalue()


def write_csv(path: str | Path, rows: list[dict]) -> None:
    """A table of dict rows (a run's metrics.csv, a figure's table), atomically."""
    atomic_write_text(path, csv_text(rows))


def read_metrics(path: str | Path) -> list[dict]:
    """metrics.csv rows with numbers parsed (plots read only these files). A row with a value
    missing or extra (its columns would shift) raises :class:`BadRunFolder`."""
    rows = []
    try:
        with open(path, newline="") as f:
            reader = csv.DictReader(f)
            for row in reader:
                fields = [v for k, v in row.items() if k is not None and v is not None]
                fields += row.get(None, [])  # the values beyond the header's columns
                if len(fields) != len(reader.fieldnames):
                    raise BadRunFolder(f"{path}: line {reader.line_num} has {len(fields)} "
                                       f"fields but its header {len(reader.fieldnames)}")
                rows.append({k: _number(v) for k, v in row.items()})
    except (OSError, UnicodeDecodeError, csv.Error) as err:
        raise BadRunFolder(f"{path} cannot be read ({type(err).__name__}: {err})") from None
    return rows


def _number(v: str):
    try:
        return int(v)
    except (TypeError, ValueError):
        try:
            return float(v)
        except (TypeError, ValueError):
            return v


def read_config(folder: str | Path) -> dict[str, Any]:
    """A run folder's config.json as a dict (keys ``config``, ``resolved``, ``provenance``), in
    today's names (:func:`migrate_record`)."""
    path = Path(folder) / "config.json"
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise BadRunFolder(f"{path} is missing or not valid JSON ({type(err).__name__}: "
                           f"{err})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("config"), dict):
        raise BadRunFolder(f"{path} has no 'config' object")
    return migrate_record(doc)


#: Fields renamed since runs were recorded (2026-12-21): dotted path in a run record (a
#: config.json, or a checkpoint's ``run``) -> today's name. The budget's "rollout" and "samples"
#: each meant three things; they are the real training transitions per outer iteration and the
#: simulated steps per TRPO iteration.
RENAMED_FIELDS = {
    "config.budget.rollout": "transitions", "config.budget.samples": "sim_steps",
    "resolved.budget.rollout": "transitions", "resolved.budget.samples": "sim_steps",
}
#: Setting values renamed since runs were recorded: record path -> {old value: new value}
#: (the dynamics prior "original_code" named its source, "per_parameter" names what it does).
RENAMED_VALUES = {
    "config.options.prior": {"original_code": "per_parameter"},
    "resolved.settings.dynamics.prior": {"original_code": "per_parameter"},
}


def migrate_record(record: dict[str, Any]) -> dict[str, Any]:
    """A run record in today's field names and values (:data:`RENAMED_FIELDS`,
    :data:`RENAMED_VALUES`): the same run, so a folder written before a rename is re-used, not
    refused. A record already in today's names comes back unchanged; the input is not
    modified."""
    out = json.loads(json.dumps(record))
    for dotted, new in RENAMED_FIELDS.items():
        node, old = _parent(out, dotted)
        if isinstance(node, dict) and old in node and new not in node:
            node[new] = node.pop(old)
    for dotted, renames in RENAMED_VALUES.items():
        node, key = _parent(out, dotted)
        if isinstance(node, dict) and isinstance(node.get(key), str) and node[key] in renames:
            node[key] = renames[node[key]]
    return out


def _parent(record: dict[str, Any], dotted: str) -> tuple[Any, str]:
    """The node that holds the last key of a dotted record path (None where a parent is
    missing), and that key."""
    *parents, last = dotted.split(".")
    node: Any = record
    for key in parents:
        node = node.get(key) if isinstance(node, dict) else None
    return node, last


def read_runs(folders: dict, expect_rows: dict | None = None) -> dict[Any, list[list[dict]]]:
    """Group the metrics of finished runs: ``folders`` maps a group key (e.g. (task, method))
    to run folders (one per seed); returns key -> one metrics list per seed.

    Checks the invariants every profile must satisfy, naming the file or folder: a complete
    record (:func:`check_metrics`: the columns, finite numbers), ``expect_rows[key]`` rows when
    given, strictly increasing ``train_transitions`` and ``real_steps``."""
    out: dict[Any, list[list[dict]]] = {}
    for key, paths in folders.items():
        for folder in paths:
            rows = check_metrics(Path(folder) / "metrics.csv")
            want = (expect_rows or {}).get(key)
            if want is not None and len(rows) != want:
                raise BadRunFolder(f"{folder}: {len(rows)} rows in metrics.csv, expected {want}")
            for column in ("train_transitions", "real_steps"):
                values = [r[column] for r in rows]
                if any(b <= a for a, b in zip(values, values[1:], strict=False)) or values[0] <= 0:
                    raise BadRunFolder(f"{folder}: {column} does not increase")
            out.setdefault(key, []).append(rows)
    return out


# ---- the metrics schema (docs/results.md §3) ----------------------------------------------------
#: The columns of every metrics row but ``iteration`` and ``wall_s`` (which the driver adds); NaN
#: where a method has none. Per-state-coordinate columns come on top (:data:`PER_DIM`).
COLUMNS = (
    "train_transitions", "real_steps", "eval_return_mean", "eval_return_std",
    "train_return_mean", "model_nll", "model_mse", "ev1_mean", "ev1_reward", "ev1_min",
    "err_h1", "err_h10", "err_h30", "spread_ratio_h1", "spread_ratio_h10", "spread_ratio_h30",
    "eval_len_mean", "eval_done_frac", "sim_out_of_range", "sim_done_frac", "sim_episodes",
    "policy_iters", "best_model_return", "policy_resets",
    "collect_s", "fit_s", "check_s", "sim_s", "score_s", "trpo_s", "eval_s",
)
#: Prefixes of the per-coordinate columns: the models' explained variance of state coordinate i
#: (``ev1_d<i>``) and the fraction of simulated states out of the data range there
#: (``sim_oor_d<i>``).
PER_DIM = ("ev1_d", "sim_oor_d")
#: The columns a metrics.csv must have, whichever code wrote it (runs recorded before a column
#: was added lack it); figures read them by name.
REQUIRED_COLUMNS = ("iteration", "train_transitions", "real_steps", "eval_return_mean")


def metrics_row(**values: Any) -> dict[str, Any]:
    """A metrics row with every column of :data:`COLUMNS` (NaN where a method has none), plus
    the per-coordinate columns (:data:`PER_DIM`)."""
    unknown = {k for k in values if k not in COLUMNS and not k.startswith(PER_DIM)}
    if unknown:
        raise KeyError(f"metrics_row: unknown metric columns {sorted(unknown)}")
    extra = {k: v for k, v in values.items() if k.startswith(PER_DIM)}
    return {c: values.get(c, math.nan) for c in COLUMNS} | extra


def check_metrics(path: str | Path, outer: int | None = None) -> list[dict]:
    """metrics.csv's rows after checking that the file is a complete record: readable, every row
    as long as the header, the :data:`REQUIRED_COLUMNS` with finite numbers in them, and one row
    per outer iteration ``0..outer-1`` in order (``outer=None``: any number of rows, for
    unfinished runs). Raises :class:`BadRunFolder` saying what is wrong."""
    path = Path(path)
    if not path.is_file():
        raise BadRunFolder(f"{path} is missing")
    rows = read_metrics(path)
    if not rows:
        raise BadRunFolder(f"{path} has no rows")
    missing = [c for c in REQUIRED_COLUMNS if c not in rows[0]]
    if missing:
        raise BadRunFolder(f"{path} has no column(s) {', '.join(missing)}")
    for i, row in enumerate(rows):
        bad = [c for c in REQUIRED_COLUMNS if not isinstance(row.get(c), (int, float))
               or not math.isfinite(row[c])]
        if bad:
            raise BadRunFolder(f"{path}: row {i} has no finite number in {', '.join(bad)}")
    iterations = [row["iteration"] for row in rows]
    expected = list(range(outer if outer is not None else len(rows)))
    if iterations != expected:
        raise BadRunFolder(f"{path} has iterations {_span(iterations)}, expected "
                           f"{_span(expected)}")
    return rows


def _span(values: list) -> str:
    if len(values) > 6:
        return f"[{', '.join(map(str, values[:3]))}, ..., {values[-1]}] ({len(values)} rows)"
    return f"{values} ({len(values)} rows)"


def remove_stale_tmp(folder: str | Path) -> None:
    """Delete the temporary files of writes killed half-way (call it holding the folder's
    lock: no other writer is then using them)."""
    for stale in Path(folder).glob(".*.tmp"):
        stale.unlink(missing_ok=True)


# ---- provenance: where a run came from, in its config.json --------------------------------------
#: The diff a run from a dirty tree carries, beside its config.json.
DIFF_FILE = "provenance.diff"
#: What a run's code is: the tracked tree but its outputs and prose (results/, figures/, the
#: executed notebook pairs, docs/), whose changes do not change what a run computes (pathspecs
#: of ``git diff``): `rombrl-lite figures` rewrites the pairs between its notebooks' runs.
_CODE = [".", ":(exclude)results", ":(exclude)figures", ":(exclude)notebooks/*.ipynb",
         ":(exclude)docs"]
_REPO = Path(__file__).resolve().parent.parent


def provenance(repo: Path = _REPO) -> dict:
    """Package version, git commit, whether the tracked code differs from it (``git_dirty``;
    then ``git_diff_sha256``, the hash of that diff), library versions, host and CPU."""
    return _provenance(repo)[0]


def write_config(folder: Path, record: dict[str, Any], repo: Path = _REPO) -> None:
    """Start a run's folder: config.json (``record`` and its provenance), then, from a dirty
    tree, the diff it runs with, ``git diff HEAD`` of the code in ``provenance.diff`` (whose
    sha256 config.json records): every run names its code. A clean tree removes a stale diff."""
    doc, diff = _provenance(repo)
    atomic_write_text(folder / "config.json", json.dumps({**record, "provenance": doc}, indent=2))
    if diff:
        atomic_write_bytes(folder / DIFF_FILE, diff)
    else:
        (folder / DIFF_FILE).unlink(missing_ok=True)


def record_resume(folder: Path, iteration: int, repo: Path = _REPO) -> None:
    """A run resumed from its checkpoint: append this piece's origin to config.json's
    ``provenance.resumed`` (the first iteration it computes, the date, the package version, git
    commit and ``git_dirty``, the library versions, threads and CPU), so a run continued on
    another machine or from other code says where each piece ran; from a dirty tree the piece's
    diff is kept as ``provenance-<iteration>.diff``. The first piece is the top of
    ``provenance``. Not part of what identifies the run (re-use ignores ``provenance``)."""
    doc, diff = _provenance(repo)
    path = folder / "config.json"
    stored = json.loads(path.read_text())
    piece = {"from_iteration": iteration, "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"), **doc}
    stored.setdefault("provenance", {}).setdefault("resumed", []).append(piece)
    atomic_write_text(path, json.dumps(stored, indent=2))
    if diff:
        atomic_write_bytes(folder / f"provenance-{iteration}.diff", diff)


def _provenance(repo: Path) -> tuple[dict, bytes | None]:
    """(:func:`provenance`, the diff it hashes: None outside a git checkout)."""
    commit, diff = None, None
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=repo, capture_output=True,
                                text=True, timeout=5, check=True).stdout.strip()
        diff = subprocess.run(["git", "diff", "HEAD", "--binary", "--", *_CODE], cwd=repo,
                              capture_output=True, timeout=30, check=True).stdout
    except (OSError, subprocess.SubprocessError):
        pass
    libs = {}
    for name in ("torch", "numpy", "gymnasium", "mujoco"):
        try:
            libs[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            libs[name] = None
    doc = {
        "rombrl_lite": __version__, "git_commit": commit,
        "git_dirty": None if diff is None else bool(diff), "libraries": libs,
        "python": platform.python_version(), "machine": platform.machine(),
        "threads": torch.get_num_threads(),
        "cpu": {"model": _cpu_model(), "capability": torch.backends.cpu.get_cpu_capability(),
                "bf16": cpu_has_bf16()},
        # the CUDA GPUs torch sees (a run with device=cuda ran on the first, or the one named)
        "gpus": [torch.cuda.get_device_name(i) for i in range(torch.cuda.device_count())]
        if torch.cuda.is_available() else [],
    }
    if diff:
        doc["git_diff_sha256"] = hashlib.sha256(diff).hexdigest()
    return doc, diff


def _cpu_model() -> str | None:
    """The CPU's model name (/proc/cpuinfo's "model name", or "Model" on ARM boards; else what
    :func:`platform.processor` says, or None)."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith(("model name", "Model")):
                    return line.split(":", 1)[1].strip() or None
    except OSError:
        pass
    return platform.processor() or None


# ---- a run folder's life: its lock, re-use, opening and restoring --------------------------------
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


def checkpoint_state(algo: Algorithm, rows: list[dict], wall: float, record: dict) -> dict:
    """What checkpoint.pt holds: the method's ``state_dict()``, the metrics rows so far, the
    wall seconds and the run's record (the one layout, read by :func:`open_run`)."""
    return {"algorithm": algo.state_dict(), "metrics": rows, "wall_s": wall, "run": record}


def open_run(folder: Path, record: dict[str, Any], outer: int, build: Callable[[], Algorithm]
             ) -> tuple[Algorithm, list[dict], float]:
    """The run's algorithm and its rows and wall seconds so far: restored from the folder's
    checkpoint.pt (checked to be this run's), or fresh, with config.json written (after
    checking that the folder holds nothing of another run, nothing that would be lost)."""
    path = folder / "checkpoint.pt"
    state = None
    if path.exists():
        check_same_config(folder, record)
        state = load_checkpoint(path)
        check_checkpoint_run(path, state, record)
    else:
        check_nothing_lost(folder, record)
    # built before config.json is written: a run that cannot be built (out of memory) leaves
    # no config.json that would refuse the same command with smaller sizes
    algo = build()
    if state is None:
        write_config(folder, record)
        return algo, [], 0.0
    rows, wall = restore(algo, path, state, record, outer)
    if len(rows) < outer:
        record_resume(folder, len(rows))  # this piece may run on another CPU or commit
    return algo, rows, wall


def check_nothing_lost(folder: Path, record: dict[str, Any]) -> None:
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


def recorded_threads(folder: Path) -> int | None:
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
    folder's checkpoint.pt can rebuild it (:func:`rombrl_lite.experiment.run` does, under the
    lock). Raises :class:`ConfigMismatch` for another run's folder and :class:`BadRunFolder`
    (saying to delete the folder) when nothing can rebuild the damage, e.g. in committed
    summaries, which have no checkpoint."""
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


def rebuild_metrics(folder: Path, record: dict[str, Any], outer: int) -> None:
    """Write metrics.csv again from the rows of the finished run's checkpoint."""
    path = folder / "checkpoint.pt"
    todo = "delete the folder to recompute this run"
    state = load_checkpoint(path, hint=f"Its metrics.csv is damaged too: {todo}.")
    try:
        check_checkpoint_run(path, state, record)
    except ConfigMismatch as err:
        raise BadRunFolder(f"{folder}: metrics.csv is damaged and {err}".replace(
            "move it away to start this run from scratch", todo)) from None
    rows = state["metrics"]
    if not isinstance(rows, list) or len(rows) != outer:
        raise BadRunFolder(f"{folder}: metrics.csv is damaged and checkpoint.pt does not hold "
                           f"the {outer} rows of the finished run: {todo}")
    write_csv(folder / "metrics.csv", rows)
    check_metrics(folder / "metrics.csv", outer)


def restore(algo: Algorithm, path: Path, state: dict, record: dict[str, Any], outer: int
            ) -> tuple[list[dict], float]:
    """Load a checkpoint's state into ``algo``; return its metrics rows and wall seconds. A
    file that does not fit this run's algorithm (another task's or method's, or a torch file
    with other keys) is named, in one message, instead of torch's ``load_state_dict`` text."""
    run = f"{record['config']['task']}/{record['config']['method']}"
    theirs = state.get("algorithm")
    mine = set(algo.state_dict())  # the entries a state of this algorithm has
    if not isinstance(theirs, dict) or set(theirs) != mine:
        found = sorted(map(str, theirs)) if isinstance(theirs, dict) else []
        what = "; ".join(part for part in (
            _names("missing", sorted(mine - set(found))),
            _names("unexpected", sorted(set(found) - mine))) if part)
        raise CorruptCheckpoint(
            f"{path} is not a checkpoint of a {run} run ({what or 'no state'})."
            f" It was left in place: move it away to start this run from scratch.")
    try:
        algo.load_state_dict(theirs)
        rows, wall = list(state["metrics"]), float(state.get("wall_s", 0.0))
        if len(rows) > outer or not all(isinstance(r, dict) for r in rows):
            raise ValueError("its metrics rows do not fit this run's budget")
    except (KeyError, IndexError, TypeError, ValueError, AttributeError, RuntimeError) as err:
        what = f"missing entry {err.args[0]!r}" if isinstance(err, KeyError) and err.args else (
            "its tensors do not fit this run's networks" if isinstance(err, RuntimeError)
            else "its contents do not fit this run")
        raise CorruptCheckpoint(
            f"{path} is not a checkpoint of a {run} run ({what}). It was left "
            f"in place: move it away to start this run from scratch.") from None
    return rows, wall


def check_same_config(folder: Path, record: dict[str, Any]) -> None:
    """Raise :class:`ConfigMismatch` unless ``folder/config.json`` holds this run
    (:func:`~rombrl_lite.records.run_diffs`). The message names every differing field with both
    values."""
    if not isinstance(record, dict):
        raise TypeError(f"check_same_config takes a run's record (experiment.check_config(cfg)), "
                        f"got {type(record).__name__}")
    diffs = run_diffs(read_config(folder), record)
    if diffs:
        raise ConfigMismatch(f"{folder} holds a run with a different config: {describe(diffs)}; "
                             f"use another output folder (or --experiment), or move that one away")


def check_checkpoint_run(path: Path, state: dict, record: dict[str, Any]) -> None:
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

"""The files of a run folder, written atomically and read back safely (docs/results.md).

``results/<experiment>/<task>/<method>/seed<N>/`` holds ``config.json``, ``metrics.csv``,
``checkpoint.pt`` and ``DONE``. This module knows only files: it is what notebooks, plots and the
transfer protocol read, and what :mod:`rombrl_lite.experiment` writes.

Every write goes to a temporary file in the same folder, is flushed to disk and then renamed
over the target (``os.replace``), so a reader (or a run killed mid-write) sees either the old or
the new version, never half a file.

A run's config.json also records where it came from (docs/results.md §2; :func:`write_config`,
:func:`record_resume`): the package version, the git commit and the diff of an uncommitted
tree, the library versions, the host and its CPU.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import os
import platform
import re
import secrets
import subprocess
import time
from importlib import metadata
from pathlib import Path
from typing import Any

import torch

from . import __version__
from .precision import cpu_has_bf16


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

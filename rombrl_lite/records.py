"""Is a stored run record this run? A run's record (its config.json, or a checkpoint's ``run``)
against the record of the run asked for (:func:`rombrl_lite.experiment.check_config`): the same
config and resolved settings tree, field by field, with three allowances, each for a record
written by older code: a field added since (at the value the run had), a node the method
records but does not read, and a transfer source named by another path."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import asdict
from pathlib import Path
from typing import Any

from .config import (
    BEFORE_ORIGINAL_RULES,
    METHODS,
    NOT_READ_BY,
    Budget,
    ExperimentConfig,
    tree_nodes,
)


def _declared_default(cls: type, name: str) -> Any:
    for f in dataclasses.fields(cls):
        if f.name == name:
            if f.default is not dataclasses.MISSING:
                return json.loads(json.dumps(f.default))
            if f.default_factory is not dataclasses.MISSING:
                made = f.default_factory()
                return json.loads(json.dumps(asdict(made) if dataclasses.is_dataclass(made)
                                             else made))
    return _NO_DEFAULT


_NO_DEFAULT = object()


def _record_nodes() -> dict[str, list[type]]:
    """The classes a dotted path of a run record can name: every method's settings nodes
    (:func:`~rombrl_lite.config.tree_nodes`) under ``resolved.settings``, the budget and the
    run config."""
    out: dict[str, list[type]] = {"resolved.budget": [Budget], "config.budget": [Budget],
                                  "config": [ExperimentConfig]}
    for method in METHODS:
        for node, cls in tree_nodes(method).items():
            classes = out.setdefault("resolved.settings" + (f".{node}" if node else ""), [])
            if cls not in classes:
                classes.append(cls)
    return out


_RECORD_NODES = _record_nodes()


def declared_default(path: str) -> Any:
    """The declared default of the field a run record's dotted ``path`` names
    (``resolved.settings.dynamics.bias_init``); a sentinel when it has none. A record of another
    shape (notebook 03's runs: ``trpo.gamma``) is read by the node's last name."""
    node, _, name = path.rpartition(".")
    last = node.rsplit(".", 1)[-1]
    classes = _RECORD_NODES.get(node) or _RECORD_NODES.get(f"resolved.settings.{last}", ())
    for cls in classes:
        found = _declared_default(cls, name)
        if found is not _NO_DEFAULT:
            return found
    return _NO_DEFAULT


def added_since(old: Any, new: Any, path: str) -> bool:
    """True when a stored run record lacks a field (dotted ``path``) that the current code has
    at the value the run had: the field was added after the run, which ran with its declared
    default or, for the fields of :data:`BEFORE_ORIGINAL_RULES`, with the behaviour recorded
    there."""
    leaf = path.rsplit(".", 1)[-1]
    had = BEFORE_ORIGINAL_RULES[leaf] if leaf in BEFORE_ORIGINAL_RULES else declared_default(path)
    return old == "<missing>" and had == new


def unread_settings(method: str) -> tuple[str, ...]:
    """Dotted prefixes (in a run record) of the settings nodes that ``method`` records but
    does not read (:data:`NOT_READ_BY`): a difference there is no difference of the run."""
    return tuple(f"resolved.settings.{node}." for node in NOT_READ_BY.get(method, ()))


def diff_dicts(old: Any, new: Any, prefix: str = "") -> list[tuple[str, Any, Any]]:
    """(dotted field, old value, new value) for every leaf where two nested dicts differ."""
    if isinstance(old, dict) and isinstance(new, dict):
        out = []
        for key in sorted(set(old) | set(new), key=str):
            name = f"{prefix}.{key}" if prefix else str(key)
            out += diff_dicts(old.get(key, "<missing>"), new.get(key, "<missing>"), name)
        return out
    return [] if old == new else [(prefix, old, new)]


#: Where a run record holds the transfer source's path as the user typed it.
_TYPED_SOURCE = ("config.options.transfer_from", "resolved.settings.transfer_from")


def run_diffs(stored: dict[str, Any], record: dict[str, Any]) -> list[tuple[str, Any, Any]]:
    """(field, stored value, this run's) for every difference between a stored run record (a
    config.json, or a checkpoint's ``run``) and this run's: the same config and, when the stored
    run has one, the same resolved settings tree.

    The options are compared through that tree: an option given at the value it resolves to
    anyway is the same run. A transfer source is compared by what identifies its run
    (:func:`rombrl_lite.transfer.source_identity`), not by the path typed: the same source run
    named another way (or moved) is the same run, another run under the same relative path is
    not; a stored run that records no identity (written before it was recorded) is compared by
    its typed path resolved here. A field the stored run lacks is accepted at its declared
    default (it was added to the code after the run, and its default is what the run did)."""
    diffs = diff_dicts(stored.get("config"), record["config"], "config")
    if "resolved" in stored:
        diffs = [d for d in diffs if not d[0].startswith("config.options.")]
        diffs += diff_dicts(stored["resolved"], record["resolved"], "resolved")
    mine = record.get("transfer_source")
    if mine is not None:
        diffs = [d for d in diffs if d[0] not in _TYPED_SOURCE]
        theirs = stored.get("transfer_source")
        if isinstance(theirs, dict):
            diffs += diff_dicts(_identity(theirs), _identity(mine), "transfer_source")
        else:
            typed = _typed_source(stored)
            if typed is None or str(Path(typed).resolve()) != mine["folder"]:
                diffs.append((_TYPED_SOURCE[0], typed, _typed_source(record)))
    unread = unread_settings(record["config"]["method"])
    return [d for d in diffs if not added_since(*d[1:], d[0]) and not d[0].startswith(unread)]


def _identity(source: dict[str, Any]) -> dict[str, Any]:
    """What identifies a transfer source's run: all it records but where its folder was."""
    return {k: v for k, v in source.items() if k != "folder"}


def _typed_source(record: dict[str, Any]) -> str | None:
    """The transfer source's path as a run record's options give it (None: none there)."""
    config = record.get("config")
    options = config.get("options") if isinstance(config, dict) else None
    typed = options.get("transfer_from") if isinstance(options, dict) else None
    return typed if isinstance(typed, str) else None


def describe(diffs: list[tuple[str, Any, Any]], limit: int = 6) -> str:
    text = "; ".join(f"{name} is {old!r} there but {new!r} here" for name, old, new in
                     diffs[:limit])
    more = f" (and {len(diffs) - limit} more)" if len(diffs) > limit else ""
    return text + more

"""The transfer protocol (docs/method.md §7): learn a new task on a finished run's data and model.

"Train to convergence on the original task; then keep all real data and the dynamics model, drop
the policy (re-initialise), and learn the new task (new goal, or backward)." A model-based run
does this when its options name the finished source run: ``options={"transfer_from":
"results/forward/snake/bnn_lstm/seed0"}`` (``rombrl-lite run --option transfer_from=...``).

What is kept from the source's last checkpoint: the real training transitions, the real initial
states, the dynamics chain (or ensemble) and its scalers, and (online runs) the last posterior
samples. What is new: the policy (the target run's own seeded initialisation), the random
streams, and the counters: the target's ``real_steps`` count only its own real steps (the
source's are in the source's metrics). The source must be the same method, the same robot
(observation and action sizes) and the same dynamics network settings. The target's config.json
records which run the source was (:func:`source_identity`): re-using a finished target checks
that, not the path as typed, which may name another run from another working directory. This
module reads the source's config.json and DONE (cheap, before any work); the driver loads its
checkpoint when the target starts (:func:`rombrl_lite.experiment.source_state`).
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

from .algorithms import ModelBasedSettings
from .config import ExperimentConfig, resolve
from .envs import get_task
from .results import BadRunFolder, read_config


def check_source(cfg: ExperimentConfig, settings: ModelBasedSettings) -> ExperimentConfig:
    """The source run's config, after checking that ``cfg`` (whose resolved settings are
    ``settings``) can transfer from ``settings.transfer_from`` (ValueError naming the problem
    otherwise). Reads only config.json and DONE: cheap, before any work, and possible from the
    committed summaries (checkpoints are not committed)."""
    source_dir = settings.transfer_from
    folder = Path(source_dir)
    where = f"option transfer_from={str(source_dir)!r}"
    if not (folder / "config.json").is_file():
        raise ValueError(f"{where}: no run there (no config.json)")
    if not (folder / "DONE").is_file():
        raise ValueError(f"{where}: that run is not finished (no DONE); finish it first")
    try:
        doc = read_config(folder)
        source = ExperimentConfig.from_dict(doc["config"])
    except (BadRunFolder, ValueError, TypeError) as err:
        raise ValueError(f"{where}: its config.json cannot be read as a run config ({err})"
                         ) from None
    if source.method != cfg.method:
        raise ValueError(f"{where}: the source ran {source.method!r}, this run is {cfg.method!r} "
                         f"(transfer keeps the dynamics model, so the method must match)")
    src, dst = get_task(source.task), get_task(cfg.task)
    if (src.obs_dim, src.act_dim) != (dst.obs_dim, dst.act_dim):
        raise ValueError(f"{where}: task {source.task!r} has (obs, act) = "
                         f"{(src.obs_dim, src.act_dim)} but {cfg.task!r} has "
                         f"{(dst.obs_dim, dst.act_dim)}: not the same robot")
    stored = doc.get("resolved", {}).get("settings", {}).get("dynamics")
    theirs = stored if stored is not None else _dynamics_dict(resolve(source))
    mine = settings.dynamics
    if (list(mine.hidden), mine.activation) != (list(theirs["hidden"]), theirs["activation"]):
        raise ValueError(f"{where}: the source's dynamics network is {tuple(theirs['hidden'])} "
                         f"{theirs['activation']}, this run's is {mine.hidden} {mine.activation}")
    return source


def source_identity(source_dir: str | Path) -> dict[str, str]:
    """Which run a transfer source is, as its target's config.json records it
    (``transfer_source``): its folder resolved to an absolute path (for the reader), and what
    identifies the run wherever its folder is: the digest of its config.json and its DONE time
    (a re-run of the source writes both anew). A finished target is re-used for the same source
    run only (:func:`rombrl_lite.results.check_same_config`), whatever path names it."""
    folder = Path(source_dir)
    return {"folder": str(folder.resolve()),
            "config_sha256": hashlib.sha256((folder / "config.json").read_bytes()).hexdigest(),
            "done": (folder / "DONE").read_text().strip()}


def _dynamics_dict(settings: ModelBasedSettings) -> dict[str, Any]:
    return {"hidden": list(settings.dynamics.hidden), "activation": settings.dynamics.activation}

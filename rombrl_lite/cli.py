"""Command line: ``rombrl-lite run | sweep | figures | plot | list``.

* ``rombrl-lite run --task hopper --method bnn_lstm --profile quick --seed 0`` runs (or resumes,
  or re-uses) one experiment into ``results/forward-<profile>/<task>/<method>/seed<N>/`` (the
  folder notebook 04 re-uses) and draws its learning curve there (``curve.png``).
* ``rombrl-lite sweep --tasks hopper swimmer --methods bnn_lstm me_trpo --seeds 0 1 2`` runs every
  combination: ``--backend pool`` (default; a bounded local process pool, one thread per worker),
  ``serial``, or ``ray`` (``--address`` of a running cluster; none starts a local one).
* ``rombrl-lite figures [--profile quick] [--only 01 03]`` executes the notebooks with papermill and
  writes the paper's figures into ``figures/``.
* ``rombrl-lite plot RUN_FOLDER [RUN_FOLDER ...] [--out FILE.png]`` draws learning curves (mean ±
  std over seeds) with the authors' curves overlaid; it writes only ``--out``.
* ``rombrl-lite list`` shows the tasks, methods, options, profiles and notebooks.

Errors: a user error or a fault of the machine (a bad option, a folder of another run, a
read-only or full disk, a diverging sampler) ends in ONE line ``rombrl-lite <command>: <problem
and what to do>`` and exit code 2; anything unexpected is a bug: exit code 1, one line, and the
traceback with ``--debug``.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import errno
import os
import re
import signal
import sys
import textwrap
import traceback
from pathlib import Path

from .checks import as_float
from .profiles import PROFILES

#: Command-line words for the JSON-like constants (``--option sample_noise=false``).
_WORDS = {"true": True, "false": False, "none": None, "null": None}


def _options(pairs: list[str], flag: str = "--option") -> dict:
    """``["root_sampling=per_batch", "k=5", "sample_noise=false"]`` -> ``{"root_sampling":
    "per_batch", "k": 5, "sample_noise": False}``: Python literals, the words true/false/none
    (any case), else the string; the config then checks each against its declared type. A key
    given twice is refused (which value was meant?)."""
    out = {}
    for pair in pairs or []:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise ValueError(f"{flag} takes key=value, got {pair!r}")
        if key in out:
            raise ValueError(f"{flag} {key} is given twice: give each once")
        try:
            out[key] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            out[key] = _WORDS.get(value.strip().lower(), value)
    return out


def _budget_changes(pairs: list[str]) -> dict:
    """``["inner=100"]`` -> ``{"inner": 100}``: fields of :class:`~rombrl_lite.config.Budget`
    that replace the profile's (each value is checked by the config)."""
    from .config import Budget

    changes = _options(pairs, flag="--budget")
    fields = [f.name for f in dataclasses.fields(Budget)]
    for key in changes:
        if key not in fields:
            raise ValueError(f"--budget {key}: no such budget field (fields: {', '.join(fields)})")
    return changes


def _config(task, method, seed, args):
    from .config import ExperimentConfig

    cfg = ExperimentConfig(task=task, method=method, profile=args.profile, seed=seed,
                           experiment=_experiment(args),
                           samples_multiplier=args.samples_multiplier,
                           options=_options(args.option))
    changes = _budget_changes(args.budget)
    if changes and cfg.budget is not None:  # None: an unknown task, refused by validate
        cfg = dataclasses.replace(cfg, budget=dataclasses.replace(cfg.budget, **changes))
    return cfg


def _experiment(args) -> str:
    """``--experiment``, by default ``forward-<profile>``: the folder notebook 04 re-uses."""
    return f"forward-{args.profile}" if args.experiment is None else args.experiment


def _run(args) -> int:
    from . import set_threads
    from .experiment import run
    from .results import read_metrics

    if args.out_dir is not None and args.results_dir is not None:
        raise ValueError("--out-dir (the run folder itself) and --results-dir (the root of the "
                         "results tree) contradict each other: give one of them")
    _check_mplbackend()
    set_threads(args.threads)
    cfg = _config(args.task, args.method, args.seed, args)
    folder = run(cfg, out_dir=args.out_dir, results_root=args.results_dir or "results",
                 progress=not args.no_progress, stop_at=args.stop_at)
    if args.stop_at is not None and not (folder / "DONE").exists():
        print(f"stopped after outer iteration {args.stop_at} of {cfg.budget.outer}, as asked; "
              f"the same command without --stop-at (or with a larger one) resumes it")
    rows = read_metrics(folder / "metrics.csv")
    print(f"{'iter':>4} {'real_steps':>10} {'return':>10} {'± std':>8}")
    for row in rows:
        ret, std = as_float(row["eval_return_mean"]), as_float(row.get("eval_return_std"))
        print(f"{row['iteration']:>4} {row['real_steps']:>10} {ret:>10.2f} {std:>8.2f}")
    print(f"results: {folder}\ncurve:   {_curve(folder)}")
    return 0


def _check_mplbackend() -> None:
    """A bad MPLBACKEND fails matplotlib's import, i.e. the drawing of curve.png after the run:
    refuse it before any work instead."""
    backend = os.environ.get("MPLBACKEND")
    if backend is None:
        return
    try:
        import matplotlib  # noqa: F401 - its import checks MPLBACKEND
    except ValueError:
        raise ValueError(f"MPLBACKEND={backend!r} is not a matplotlib backend: unset it, or set "
                         f"MPLBACKEND=Agg (curve.png is drawn with it)") from None


def _curve(folder: Path) -> str:
    """Draw ``folder/curve.png`` unless it is there and up to date; a read-only folder, a
    folder being written, or metrics the figure cannot read get a note instead: the drawing
    never fails a finished run (read-only results stay usable)."""
    from .plotting import plot_run
    from .results import BadRunFolder, RunLocked, remove_stale_tmp, run_lock

    curve = folder / "curve.png"
    try:
        if not curve.exists() or curve.stat().st_mtime < (folder / "metrics.csv").stat().st_mtime:
            with run_lock(folder):  # a curve write killed half-way left a .tmp: ours to remove
                remove_stale_tmp(folder)
                plot_run(folder)
    except (RunLocked, BadRunFolder) as err:
        return f"not drawn ({_one_line(err)})"
    except OSError as err:
        return (f"not drawn ({err.strerror or err}: the folder is not writable); draw it "
                f"elsewhere with `rombrl-lite plot {folder} --out FILE.png`")
    except (KeyError, ValueError) as err:
        what = f"no column {err.args[0]!r}" if isinstance(err, KeyError) else _one_line(err)
        return f"not drawn ({folder / 'metrics.csv'}: {what})"
    return str(curve)


def _sweep(args) -> int:
    from .sweep import sweep

    if args.address is not None and args.backend != "ray":
        raise ValueError(f"--address names a Ray cluster, but --backend is {args.backend!r}: "
                         f"add --backend ray, or drop --address")
    configs = [_config(t, m, s, args) for t in args.tasks for m in args.methods for s in args.seeds]
    folders = sweep(configs, args.results_dir or "results", backend=args.backend,
                    workers=args.workers, address=args.address, progress=not args.no_progress,
                    explain=_failure)
    print("\n".join(folders))
    return 0


def _failure(err: BaseException) -> str:
    """A sweep's failed run in the words of a failed ``run``: a user's or the machine's error
    as :func:`describe` says it (no exception class), a bug as an internal error."""
    if isinstance(err, _user_errors()) or _out_of_memory(err):
        return describe(err, "sweep")
    return f"internal error {type(err).__name__}: {_one_line(err)}"


def _figures(args) -> int:
    from .figures import FiguresInterrupted, regenerate_figures

    try:
        regenerate_figures(args.profile, args.only, args.figures_dir, args.results_dir,
                           progress=not args.no_progress, seeds=args.seeds)
    except FiguresInterrupted as stop:  # Ctrl-C: what stopped and what was kept, in one line
        print(f"rombrl-lite figures: {stop}", file=sys.stderr)
        return 130
    return 0


def _plot(args) -> int:
    from .plotting import plot_runs

    print(plot_runs(args.folders, args.out).resolve())
    return 0


def _compact(args) -> int:
    from .experiment import compact_checkpoint

    for folder in args.folders:
        before, after = compact_checkpoint(folder)
        print(f"{folder}: " + (f"checkpoint.pt {before / 1e6:.1f} MB -> {after / 1e6:.1f} MB"
                               if after < before else
                               f"checkpoint.pt ({before / 1e6:.1f} MB) holds no posterior "
                               f"samples (already compact, or an offline or model-free run)"))
    return 0


def _list(args) -> int:
    from .config import METHODS, option_names
    from .envs import TASKS
    from .figures import NotebooksMissing, list_notebooks

    try:
        notebooks = ", ".join(p.stem for p in list_notebooks())
    except NotebooksMissing as err:
        notebooks = f"none here: {err}"
    wrap = textwrap.TextWrapper(width=100, subsequent_indent=" " * 11, break_on_hyphens=False)
    print(wrap.fill("tasks:     " + ", ".join(TASKS)))
    print(wrap.fill("methods:   " + ", ".join(METHODS)))
    print(wrap.fill("options:   " + ", ".join(option_names()) + " (--option KEY=VALUE, or "
                    "the field's path, e.g. --option dynamics.sghmc_lr=1e-3; not every option "
                    "applies to every method)"))
    print(wrap.fill("profiles:  " + ", ".join(PROFILES)))
    print(wrap.fill("notebooks: " + notebooks))
    return 0


# ---- the parser ---------------------------------------------------------------------------------
class _Parser(argparse.ArgumentParser):
    """argparse, with its usage errors in the CLI's one-line form (exit code 2)."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: {message} (see `{self.prog} --help`)\n")


def _threads(text: str) -> int:
    cap = os.cpu_count() or 1
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an int, got {text!r}") from None
    if not 1 <= n <= cap:
        raise argparse.ArgumentTypeError(f"must be between 1 and {cap} (this machine's cores, "
                                         f"os.cpu_count()), got {n}")
    return n


def _positive(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1:
        raise argparse.ArgumentTypeError(f"must be a positive int, got {text!r}")
    return n


def _debug_flag(p: argparse.ArgumentParser, default) -> None:
    p.add_argument("--debug", action="store_true", default=default,
                   help="show the traceback of an error (before or after the command)")


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--profile", choices=PROFILES, default="quick",
                   help="smoke (seconds), quick (laptop, default) or paper (the appendix table)")
    p.add_argument("--experiment", default=None,
                   help="results sub-folder, one plain name (default forward-<profile>, the "
                        "folder notebook 04 re-uses)")
    p.add_argument("--samples-multiplier", type=int, default=1,
                   help="the paper's ablation: simulated samples x this (5 in the paper)")
    p.add_argument("--option", action="append", metavar="KEY=VALUE",
                   help="method option, e.g. root_sampling=per_batch or dynamics.sghmc_lr=1e-3 "
                        "(repeatable; see `rombrl-lite list`)")
    p.add_argument("--budget", action="append", metavar="KEY=VALUE",
                   help="replace one field of the profile's budget, e.g. inner=100 (TRPO "
                        "iterations per outer iteration) or outer=5 (repeatable; recorded in "
                        "config.json)")
    p.add_argument("--results-dir", default=None, help="root of the results tree (default "
                                                       "results)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    _debug_flag(p, argparse.SUPPRESS)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="rombrl-lite", description=__doc__.splitlines()[0],
                     epilog="See README.md for the figure -> notebook index.")
    _debug_flag(parser, False)
    sub = parser.add_subparsers(dest="command", required=True)

    run = sub.add_parser("run", help="run one experiment (one task, method, seed)")
    run.add_argument("--task", required=True, help="see `rombrl-lite list`")
    run.add_argument("--method", required=True, help="see `rombrl-lite list`")
    run.add_argument("--seed", type=int, default=0)
    run.add_argument("--out-dir", default=None,
                     help="the run folder itself (instead of one under --results-dir)")
    run.add_argument("--threads", type=_threads, default=os.cpu_count() or 1,
                     help="torch threads for this run, 1 to the cores (default: all cores; "
                          "sweeps use 1 each)")
    run.add_argument("--stop-at", type=_positive, default=None, metavar="N",
                     help="stop (resumable, no DONE) once N outer iterations are done: a long "
                          "paper-scale run split over several sittings")
    _common(run)
    run.set_defaults(func=_run)

    sw = sub.add_parser("sweep", help="run every task x method x seed combination")
    sw.add_argument("--tasks", nargs="+", required=True)
    sw.add_argument("--methods", nargs="+", required=True)
    sw.add_argument("--seeds", nargs="+", type=int, default=[0])
    sw.add_argument("--backend", choices=("pool", "serial", "ray"), default="pool")
    sw.add_argument("--workers", type=_positive, default=None,
                    help="processes (default: cores)")
    sw.add_argument("--address", default=None, help="Ray cluster address (--backend ray only)")
    _common(sw)
    sw.set_defaults(func=_sweep)

    fig = sub.add_parser("figures", help="execute the notebooks and write figures/")
    fig.add_argument("--profile", choices=PROFILES, default="quick")
    fig.add_argument("--only", nargs="+", default=None, metavar="NN",
                     help="notebook numbers or names, e.g. 01 03 or 01_toy")
    fig.add_argument("--seeds", nargs="+", type=int, default=None,
                     help="every notebook's seeds (default: each notebook's own, by profile)")
    fig.add_argument("--figures-dir", default=None,
                     help="default: figures/ at quick and paper, notebooks/_build/smoke/figures "
                          "at smoke (never the committed figures)")
    fig.add_argument("--results-dir", default=None,
                     help="default: results/ at quick and paper, notebooks/_build/smoke/results "
                          "at smoke")
    fig.add_argument("--no-progress", action="store_true")
    _debug_flag(fig, argparse.SUPPRESS)
    fig.set_defaults(func=_figures)

    plot = sub.add_parser("plot", help="draw run folders' learning curves into one PNG")
    plot.add_argument("folders", nargs="+", metavar="RUN_FOLDER",
                      help="run folders; seeds of one task and method are averaged")
    plot.add_argument("--out", default=None, metavar="FILE.png",
                      help="the PNG to write (default ./<task>_<method>.png)")
    _debug_flag(plot, argparse.SUPPRESS)
    plot.set_defaults(func=_plot)

    comp = sub.add_parser("compact", help="shrink stopped runs' checkpoints to what resuming "
                                          "needs (to commit a long run's resume point)")
    comp.add_argument("folders", nargs="+", metavar="RUN_FOLDER")
    _debug_flag(comp, argparse.SUPPRESS)
    comp.set_defaults(func=_compact)

    lst = sub.add_parser("list", help="list tasks, methods, options, profiles and notebooks")
    _debug_flag(lst, argparse.SUPPRESS)
    lst.set_defaults(func=_list)
    return parser


# ---- errors -------------------------------------------------------------------------------------
def _user_errors() -> tuple[type[BaseException], ...]:
    """What a user or the machine causes: said in one line, exit code 2."""
    from .figures import NotebookFailed, NotebooksMissing
    from .results import BadRunFolder, ConfigMismatch, CorruptCheckpoint, RunLocked
    from .sweep import RayUnavailable, SweepFailed

    return (ValueError, TypeError, KeyError, OSError, FloatingPointError, ConfigMismatch,
            RunLocked, CorruptCheckpoint, BadRunFolder, RayUnavailable, SweepFailed,
            NotebookFailed, NotebooksMissing)


_OS_HINTS = {
    errno.ENOTDIR: "a part of that path is a file, not a folder",
    errno.EEXIST: "a file is in the way",
    errno.EACCES: "it is read-only for you",
    errno.EPERM: "it is read-only for you",
    errno.EROFS: "the disk is mounted read-only",
    errno.ENOSPC: "the disk is full",
    errno.EDQUOT: "the disk quota is used up",
}
_OS_TARGET = {"run": "--results-dir / --out-dir", "sweep": "--results-dir",
              "figures": "--figures-dir / --results-dir", "plot": "--out",
              "compact": "RUN_FOLDER"}


def describe(err: BaseException, command: str) -> str:
    """The one-line message for a user error or a fault of the machine."""
    if _out_of_memory(err):
        found = re.search(r"tried to allocate (\d+) bytes|tried to allocate ([\d.]+ ?\w+)",
                          str(err), re.IGNORECASE)
        size = "" if found is None else (f"{int(found[1]) / 1e9:.1f} GB" if found[1] else found[2])
        return (f"out of memory{f' (it tried to allocate {size} at once)' if size else ''}: the "
                f"networks or batches are too large for this machine; choose smaller sizes "
                f"(e.g. --option hidden=[...]), a smaller --profile, or a machine with more "
                f"memory")
    if isinstance(err, FileExistsError) and err.filename and os.path.islink(err.filename):
        return (f"{err.filename}: {_link_in_the_way(err.filename)}; remove it or choose another "
                f"folder ({_OS_TARGET.get(command, 'the paths given')})")
    if isinstance(err, OSError):
        where = f"{err.filename}: " if err.filename else ""
        hint = _OS_HINTS.get(err.errno)
        fix = ("free disk space or choose another folder" if err.errno in (errno.ENOSPC,
               errno.EDQUOT) else "choose a writable folder")
        return (f"{where}{err.strerror or err}{f' ({hint})' if hint else ''}; {fix} "
                f"({_OS_TARGET.get(command, 'the paths given')})")
    if isinstance(err, FloatingPointError):
        return (f"{_one_line(err)}: the model fit diverged; rerun with a smaller step size, "
                f"e.g. --option sghmc_lr=<half the current value> (Adam: --option adam_lr=...)")
    if isinstance(err, KeyError):
        return f"missing entry {err.args[0]!r}" if err.args else "missing entry"
    return _one_line(err)


def _out_of_memory(err: BaseException) -> bool:
    """Python's MemoryError, or torch's allocator failing (a RuntimeError; on CUDA its subclass
    OutOfMemoryError): the sizes asked for, not a bug."""
    text = str(err).lower()
    return isinstance(err, MemoryError) or (isinstance(err, RuntimeError) and any(
        words in text for words in ("can't allocate memory", "not enough memory", "out of memory")))


def _link_in_the_way(path: str) -> str:
    """What a symbolic link where a folder should be is: dangling, a loop, or to a file."""
    try:
        os.stat(path)
    except OSError as err:
        if err.errno == errno.ELOOP:
            return "a symbolic link loop (following it never reaches a file or folder)"
        return f"a symbolic link to {os.readlink(path)!r}, which does not exist"
    return f"a symbolic link to {os.readlink(path)!r}, which is not a folder"


def _one_line(err: BaseException) -> str:
    lines = [line.strip() for line in str(err).splitlines() if line.strip()]
    return "; ".join(lines).replace(":; ", ": ") or type(err).__name__


class _Terminated(BaseException):
    """SIGTERM, raised wherever the command is (as Ctrl-C raises KeyboardInterrupt), so that
    every ``finally`` runs before it exits: a write in progress removes its temporary file and
    leaves the previous checkpoint in place, the lock is released, a sweep kills its runs."""


def _terminate(signum, frame):
    raise _Terminated


def main(argv: list[str] | None = None) -> int:
    """Run the command; return its exit code: 0, 2 (a user error or a fault of the machine, in
    one line), 1 (a bug), 130 (Ctrl-C) or 143 (SIGTERM, 128 + 15). A run stopped by either
    signal keeps its last checkpoint and resumes from it."""
    args = build_parser().parse_args(argv)
    previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        return args.func(args)
    except KeyboardInterrupt:
        print(f"rombrl-lite {args.command}: interrupted (a run resumes from its last checkpoint "
              f"when started again)", file=sys.stderr)
        return 130
    except _Terminated:
        print(f"rombrl-lite {args.command}: stopped by SIGTERM (a run resumes from its last "
              f"checkpoint when started again)", file=sys.stderr)
        return 143
    except Exception as err:  # noqa: BLE001 - every error ends in one line
        if args.debug:
            traceback.print_exc()
        if isinstance(err, _user_errors()) or _out_of_memory(err):
            print(f"rombrl-lite {args.command}: {describe(err, args.command)}", file=sys.stderr)
            return 2
        print(f"rombrl-lite {args.command}: internal error {type(err).__name__}: "
              f"{_one_line(err)} (a bug: rerun with --debug for the traceback, and report it)",
              file=sys.stderr)
        return 1
    finally:
        signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    raise SystemExit(main())

"""Bad input and faults through the real command line: one line, exit code 2, nothing damaged.

Every case runs ``python -m rombrl_lite ...`` as a subprocess (smoke profile, differential drive,
ME-TRPO) on real files: damaged folders, foreign and unsafe checkpoints, a held lock, a file in
the way of the results folder, a read-only folder (root without CAP_DAC_OVERRIDE, via setpriv), a
full disk (fsync failing with ENOSPC, injected by strace), a diverging sampler, a dead Ray
address, real SIGKILLs of runs, sweep workers and sweep parents. The table's cases run two at a
time (the machine's two cores) in one module fixture; each case is then checked by its own test.

Also here: the kill-at-every-write test (a SIGKILL injected at each fsync of a smoke run, then a
resume, against an uninterrupted run) and the swapped-checkpoint test.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import stat
import subprocess
import sys
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import pytest
import torch

from rombrl_lite.results import read_metrics

TASK, METHOD = "diff_drive", "me_trpo"
#: The options of the shared finished run: ``false`` arrives as the boolean False.
RUN_OPTIONS = ["--option", "sample_noise=false"]
SMOKE = ["--profile", "smoke", "--no-progress"]
ENV = {**os.environ, "MPLBACKEND": "Agg"}


def rombrl(*args) -> list[str]:
    return [sys.executable, "-m", "rombrl_lite", *map(str, args)]


def run_args(folder, *extra, task=TASK, method=METHOD) -> list[str]:
    """``rombrl-lite run`` of the shared run's config into ``folder``."""
    return rombrl("run", "--task", task, "--method", method, *SMOKE, "--threads", 1,
                  "--out-dir", folder, *RUN_OPTIONS, *extra)


def call(cmd, timeout=180, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=ENV, **kw)


def deterministic(rows):
    """Everything but wall-clock timings (columns ending in _s, wall_s among them); NaN as a
    string, so that equal rows compare equal."""
    return [{k: "nan" if v != v else v for k, v in r.items() if not k.endswith("_s")}
            for r in rows]


def copy_run(src: Path, dst: Path, skip=(".lock", "curve.png")) -> Path:
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns(*skip))
    return dst


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# ---- what the machine offers --------------------------------------------------------------------
def _read_only_prefix() -> list[str] | None:
    """A command prefix under which permission bits bind this process: nothing as a non-root
    user; as root, setpriv dropping CAP_DAC_OVERRIDE (root then cannot write a chmod a-w folder).
    None when neither works here."""
    probe = Path(os.environ.get("TMPDIR", "/tmp")) / f"rombrl-ro-probe-{os.getpid()}"
    probe.mkdir(exist_ok=True)
    probe.chmod(0o555)
    prefix: list[str] = [] if os.geteuid() != 0 else ["setpriv",
                                                      "--bounding-set=-dac_override,-dac_read_search"]
    try:
        if prefix and not shutil.which("setpriv"):
            return None
        test = subprocess.run([*prefix, sys.executable, "-c",
                               f"open({str(probe / 'x')!r}, 'w')"], capture_output=True)
        return prefix if test.returncode != 0 else None
    finally:
        probe.chmod(0o755)
        shutil.rmtree(probe, ignore_errors=True)


READ_ONLY = _read_only_prefix()
needs_read_only = pytest.mark.skipif(
    READ_ONLY is None, reason="cannot make a folder read-only for this process here (root without "
                              "setpriv, or setpriv cannot drop CAP_DAC_OVERRIDE)")
needs_strace = pytest.mark.skipif(shutil.which("strace") is None,
                                  reason="strace is not installed (apt-get install strace)")


def make_read_only(path: Path) -> None:
    for p in [path, *path.rglob("*")]:
        p.chmod(p.stat().st_mode & ~(stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH))


def make_writable(path: Path) -> None:
    for p in [path, *path.rglob("*")]:
        p.chmod(p.stat().st_mode | stat.S_IWUSR)


# ---- the shared finished run --------------------------------------------------------------------
@pytest.fixture(scope="module")
def finished(tmp_path_factory) -> Path:
    """One finished smoke run (config.json, metrics.csv, checkpoint.pt, DONE, curve.png)."""
    folder = tmp_path_factory.mktemp("finished") / "run"
    result = call(run_args(folder))
    assert result.returncode == 0, result.stderr
    settings = json.loads((folder / "config.json").read_text())["resolved"]["settings"]
    assert settings["sample_noise"] is False, "--option sample_noise=false must be the bool False"
    return folder


# ---- the table ----------------------------------------------------------------------------------
@dataclass
class Case:
    """One bad input or fault: ``prepare(tmp, finished)`` builds what it needs and returns the
    command; the outcome must have ``code`` and every fragment in its one line of stderr
    (``absent``: fragments that must not appear); ``check(tmp, finished)`` looks at the files."""

    name: str
    prepare: Callable[[Path, Path], list[str]]
    fragments: tuple[str, ...]
    code: int = 2
    absent: tuple[str, ...] = ()
    check: Callable[[Path, Path], None] | None = None
    one_line: bool = True
    needs: str = ""  # "read_only" or "strace": skipped where the machine lacks it


def simple(*args) -> Callable[[Path, Path], list[str]]:
    return lambda tmp, finished: rombrl(*[str(a).format(tmp=tmp) for a in args])


def run_here(*extra, **kw) -> Callable[[Path, Path], list[str]]:
    """``run`` of the shared config into a fresh folder under the case's tmp, plus ``extra``."""
    return lambda tmp, finished: run_args(tmp / "run", *extra, **kw)


def on_copy(damage: Callable[[Path], None], *extra, keep_checkpoint=True):
    """``run`` on a damaged copy of the finished run."""
    def prepare(tmp: Path, finished: Path) -> list[str]:
        folder = copy_run(finished, tmp / "run",
                          skip=(".lock", "curve.png") + (() if keep_checkpoint else
                                                         ("checkpoint.pt",)))
        damage(folder)
        return run_args(folder, *extra)
    return prepare


def unfinished_with_checkpoint(write: Callable[[Path], None]):
    """``run`` on a copy without DONE whose checkpoint.pt ``write`` replaces."""
    def damage(folder: Path) -> None:
        (folder / "DONE").unlink()
        write(folder / "checkpoint.pt")
    return on_copy(damage)


def short_metrics(folder: Path) -> None:  # a finished run one row short
    lines = (folder / "metrics.csv").read_text().splitlines(keepends=True)
    (folder / "metrics.csv").write_text("".join(lines[:-1]))


def drop_column(folder: Path) -> None:
    rows = read_metrics(folder / "metrics.csv")
    from rombrl_lite.results import write_csv

    write_csv(folder / "metrics.csv", [{k: v for k, v in r.items()
                                            if k != "train_transitions"} for r in rows])


def garbage(path: Path) -> None:
    path.write_bytes(b"not a checkpoint")


def unsafe_pickle(path: Path) -> None:
    torch.save({"algorithm": {"obj": object.__new__(subprocess.Popen)}, "metrics": []}, path)


def wrong_keys(path: Path) -> None:  # a well-formed torch file, written before runs were recorded
    torch.save({"algorithm": {"weights": torch.ones(3)}, "metrics": [], "wall_s": 0.0}, path)


def transfer_from(source: Callable[[Path, Path], Path]):
    """``run`` of the switched-goal task transferring from ``source(tmp, finished)``."""
    def prepare(tmp: Path, finished: Path) -> list[str]:
        return run_args(tmp / "target", "--option", f"transfer_from={source(tmp, finished)}",
                        task="diff_drive_switched")
    return prepare


def source_copy(damage: Callable[[Path], None]):
    def make(tmp: Path, finished: Path) -> Path:
        folder = copy_run(finished, tmp / "source")
        damage(folder)
        return folder
    return make


def metrics_unchanged(tmp: Path, finished: Path) -> None:
    assert (tmp / "run" / "metrics.csv").read_text() == (finished / "metrics.csv").read_text()


def nothing_written(tmp: Path, finished: Path) -> None:
    assert not (tmp / "run").exists() and not (tmp / "results").exists(), \
        "a refused command wrote a folder"


def checkpoint_kept(content: bytes | None = None):
    def check(tmp: Path, finished: Path) -> None:
        folder = tmp / "run"
        assert (folder / "checkpoint.pt").exists() and not (folder / "DONE").exists()
        if content is not None:
            assert (folder / "checkpoint.pt").read_bytes() == content
        assert (folder / "metrics.csv").read_text() == (finished / "metrics.csv").read_text()
    return check


#: Processes a case started (e.g. a lock holder), killed once its command has run.
BACKGROUND: dict[Path, subprocess.Popen] = {}


def hold_lock(tmp: Path, finished: Path) -> list[str]:
    """A second process holding the run folder's lock (killed after the case)."""
    folder = tmp / "run"
    holder = subprocess.Popen(
        [sys.executable, "-c",
         "import sys, time; from pathlib import Path; from rombrl_lite.results import run_lock\n"
         "with run_lock(Path(sys.argv[1])):\n    print('held', flush=True); time.sleep(120)",
         str(folder)], stdout=subprocess.PIPE, text=True, env=ENV)
    BACKGROUND[tmp] = holder
    assert holder.stdout.readline().strip() == "held"
    return run_args(folder)


def results_root_is_a_file(tmp: Path, finished: Path) -> list[str]:
    (tmp / "results").write_text("a file, not a folder")
    return rombrl("run", "--task", TASK, "--method", METHOD, *SMOKE, "--threads", 1,
                  "--results-dir", tmp / "results")


def read_only_results(tmp: Path, finished: Path) -> list[str]:
    (tmp / "results").mkdir()
    make_read_only(tmp / "results")
    return [*READ_ONLY, *rombrl("run", "--task", TASK, "--method", METHOD, *SMOKE, "--threads", 1,
                                "--results-dir", tmp / "results")]


def disk_full(tmp: Path, finished: Path) -> list[str]:
    """The first fsync fails with ENOSPC, as on a full disk."""
    return ["strace", "-f", "-qq", "-o", os.devnull, "-e", "trace=fsync",
            "-e", "inject=fsync:error=ENOSPC:when=1", *run_args(tmp / "run")]


def internal_error(tmp: Path, finished: Path) -> list[str]:
    """A bug (a ZeroDivisionError in a command) reaching main's handler."""
    return [sys.executable, "-c", "import sys\nfrom rombrl_lite import cli\n"
            "cli._list = lambda args: 1 / 0\nsys.exit(cli.main(sys.argv[1:]))", "list"]


def internal_error_debug(tmp: Path, finished: Path) -> list[str]:
    return [*internal_error(tmp, finished), "--debug"]


def no_tmp_left(tmp: Path, finished: Path) -> None:
    assert not list((tmp / "run").glob(".*.tmp")), "a failed write left its .tmp file"


def bad_json_config(folder: Path) -> None:
    (folder / "config.json").write_text("{not json")


def no_checkpoint(folder: Path) -> None:
    (folder / "checkpoint.pt").unlink()


def not_done(folder: Path) -> None:
    (folder / "DONE").unlink()


def empty_folder(tmp: Path, finished: Path) -> list[str]:
    (tmp / "empty").mkdir()
    return rombrl("plot", tmp / "empty", "--out", tmp / "x.png")


def plot_pdf(tmp: Path, finished: Path) -> list[str]:
    return rombrl("plot", finished, "--out", tmp / "x.pdf")


# ---- helpers of the run-folder cases ------------------------------------------------------------
#: A committed summary of another run (config.json and metrics.csv, no checkpoint.pt, no DONE).
COMMITTED = (Path(__file__).resolve().parents[1] /
             "results/forward-paper-earlier-defaults/hopper/online_bnn_mlp/seed0")


def into(source: Callable[[Path, Path], Path], *names, extra=()):
    """``run`` into a folder holding only ``names`` copied from ``source(tmp, finished)``."""
    def prepare(tmp: Path, finished: Path) -> list[str]:
        (tmp / "run").mkdir()
        for name in names:
            shutil.copy(source(tmp, finished) / name, tmp / "run" / name)
        return run_args(tmp / "run", *extra)
    return prepare


def files_kept(source: Callable[[Path, Path], Path], *names):
    """The refused folder's ``names`` are still ``source``'s, and nothing was added."""
    def check(tmp: Path, finished: Path) -> None:
        folder, src = tmp / "run", source(tmp, finished)
        for name in names:
            assert (folder / name).read_bytes() == (src / name).read_bytes(), name
        assert not {"DONE", "checkpoint.pt"} & {p.name for p in folder.iterdir()}
    return check


def committed(tmp: Path, finished: Path) -> Path:
    return COMMITTED


def shared(tmp: Path, finished: Path) -> Path:
    return finished


def edit_row(change: Callable[[list[str]], None]):
    """Damage metrics.csv's second row (its line 3) by ``change`` of its list of values."""
    def damage(folder: Path) -> None:
        lines = (folder / "metrics.csv").read_text().splitlines(keepends=True)
        values = lines[2].rstrip("\r\n").split(",")
        change(values)
        lines[2] = ",".join(values) + "\r\n"
        (folder / "metrics.csv").write_text("".join(lines))
    return damage


def nan_return(folder: Path) -> None:
    from rombrl_lite.results import write_csv

    rows = read_metrics(folder / "metrics.csv")
    rows[1]["eval_return_mean"] = float("nan")
    write_csv(folder / "metrics.csv", rows)


def edit_config(change: Callable[[dict], None]):
    def damage(folder: Path) -> None:
        doc = json.loads((folder / "config.json").read_text())
        change(doc)
        (folder / "config.json").write_text(json.dumps(doc))
    return damage


def compact_copy(damage: Callable[[Path], None]):
    """``compact`` of a copy of the finished run damaged by ``damage``."""
    def prepare(tmp: Path, finished: Path) -> list[str]:
        damage(copy_run(finished, tmp / "run"))
        return rombrl("compact", tmp / "run")
    return prepare


def checkpoint_as_finished(tmp: Path, finished: Path) -> None:
    assert (tmp / "run" / "checkpoint.pt").read_bytes() == \
        (finished / "checkpoint.pt").read_bytes()


def out_dir_link(target: str):
    """``run`` into ``--out-dir`` a symbolic link to ``target`` (relative to the case's tmp)."""
    def prepare(tmp: Path, finished: Path) -> list[str]:
        (tmp / "run").symlink_to(target)
        return run_args(tmp / "run")
    return prepare


def link_lock(folder: Path) -> None:
    """An unfinished copy whose .lock is a symbolic link to another file."""
    (folder / "DONE").unlink()
    (folder.parent / "victim").write_text("precious\n")
    (folder / ".lock").symlink_to(folder.parent / "victim")


def victim_kept(tmp: Path, finished: Path) -> None:
    assert (tmp / "victim").read_text() == "precious\n"
    assert not (tmp / "run" / "DONE").exists()


def started(tmp: Path, finished: Path) -> None:
    assert (tmp / "run" / "DONE").exists()


def damaged_config_kept(tmp: Path, finished: Path) -> None:
    metrics_unchanged(tmp, finished)
    assert (tmp / "run" / "config.json").read_text() == "{not json"


def without_column(name: str):
    def damage(folder: Path) -> None:
        from rombrl_lite.results import write_csv

        rows = read_metrics(folder / "metrics.csv")
        write_csv(folder / "metrics.csv", [{k: v for k, v in r.items() if k != name}
                                               for r in rows])
    return damage


def no_config_written(tmp: Path, finished: Path) -> None:
    assert not (tmp / "run" / "config.json").exists(), "a run that could not start wrote config"


# ---- helpers of the option, plot and sweep cases ------------------------------------------------
def plot_twice(other_name: Callable[[Path], str]):
    """``plot`` of a copy ``run`` of the finished run and ``other_name(tmp)`` (run from ``tmp``):
    another name of the same folder, or of a copy of it."""
    def prepare(tmp: Path, finished: Path) -> list[str]:
        copy_run(finished, tmp / "run")
        return rombrl("plot", "run", other_name(tmp), "--out", tmp / "x.png")
    return prepare


def symlink_to_run(tmp: Path) -> str:
    (tmp / "link").symlink_to(tmp / "run")
    return "link"


def copy_of_run(tmp: Path) -> str:
    copy_run(tmp / "run", tmp / "copy")
    return "copy"


def no_png(tmp: Path, finished: Path) -> None:
    assert not list(tmp.rglob("*.png")) and not list(tmp.parent.glob("*.png")), \
        "a refused plot wrote a PNG"


def plot_crafted(field: str, value):
    """``plot`` (default output name) of a copy whose config.json says ``field`` is ``value``."""
    def prepare(tmp: Path, finished: Path) -> list[str]:
        folder = copy_run(finished, tmp / "run")
        doc = json.loads((folder / "config.json").read_text())
        doc["config"][field] = value
        (folder / "config.json").write_text(json.dumps(doc))
        return rombrl("plot", "run")
    return prepare


def sweep_into_a_locked_run(tmp: Path, finished: Path) -> list[str]:
    """Two writers of one run folder: a sweep whose run another process is writing (its seed0
    folder is a link to the folder hold_lock holds)."""
    hold_lock(tmp, finished)
    seed0 = tmp / "r" / "forward-smoke" / TASK / METHOD / "seed0"
    seed0.parent.mkdir(parents=True)
    seed0.symlink_to(tmp / "run")
    return rombrl("sweep", "--tasks", TASK, "--methods", METHOD, *SMOKE, "--workers", 1,
                  "--results-dir", tmp / "r")


CASES = [
    # ---- the config and its options -------------------------------------------------------------
    Case("unknown_task", run_here(task="hoper"), ("unknown task 'hoper'", "Did you mean 'hopper'"),
         check=nothing_written),
    Case("bool_option_not_a_bool", run_here("--option", "terminal_penalty=no"),
         ("option 'terminal_penalty' must be true or false",), check=nothing_written),
    Case("list_option_an_int", run_here("--option", "hidden=5"),
         ("option 'hidden' must be a list of ints",), check=nothing_written),
    Case("string_option_an_int", run_here("--option", "transfer_from=123"),
         ("option 'transfer_from' must be a string",), check=nothing_written),
    Case("budget_field_as_option", run_here("--option", "holdout=abc"),
         ("unknown option 'holdout'",), check=nothing_written),
    Case("misspelt_option", run_here("--option", "root_samplin=per_batch"),
         ("unknown option 'root_samplin'", "Did you mean 'root_sampling'"), check=nothing_written),
    Case("option_of_another_method", run_here("--option", "burn_in=10"),
         ("option 'burn_in' does not apply to method 'me_trpo'",), check=nothing_written),
    Case("option_without_value", run_here("--option", "noise_scale"),
         ("--option takes key=value",), check=nothing_written),
    Case("misspelt_budget_field", run_here("--budget", "iner=3"),
         ("--budget iner: no such budget field", "inner"), check=nothing_written),
    Case("budget_field_not_an_int", run_here("--budget", "inner=many"),
         ("budget.inner",), check=nothing_written),
    Case("budget_field_negative", run_here("--budget", "outer=-1"),
         ("budget.outer",), check=nothing_written),
    # ---- paths and limits -----------------------------------------------------------------------
    Case("experiment_climbs_out", simple("run", "--task", TASK, "--method", METHOD, *SMOKE,
                                         "--experiment", "../../x", "--results-dir", "{tmp}/r"),
         ("experiment must be one plain folder name",)),
    Case("experiment_absolute", simple("run", "--task", TASK, "--method", METHOD, *SMOKE,
                                       "--experiment", "{tmp}/abs", "--results-dir", "{tmp}/r"),
         ("experiment must be one plain folder name",)),
    Case("experiment_empty", simple("run", "--task", TASK, "--method", METHOD, *SMOKE,
                                    "--experiment", "", "--results-dir", "{tmp}/r"),
         ("experiment must be one plain folder name",)),
    Case("threads_beyond_the_cores", run_here("--threads", "100000"),
         ("--threads: must be between 1 and", "os.cpu_count()")),
    Case("threads_zero", run_here("--threads", "0"), ("--threads: must be between 1 and",)),
    Case("out_dir_and_results_dir", run_here("--results-dir", "elsewhere"),
         ("--out-dir", "--results-dir", "contradict"), check=nothing_written),
    Case("profile_typo", simple("run", "--task", TASK, "--method", METHOD, "--profile", "smok"),
         ("argument --profile: invalid choice: 'smok'",)),
    Case("unknown_command", simple("frobnicate"), ("invalid choice: 'frobnicate'",)),
    Case("figures_only_empty", simple("figures", "--profile", "smoke", "--only", ""),
         ("an empty notebook name selects nothing",)),
    Case("figures_only_zero", simple("figures", "--profile", "smoke", "--only", "0"),
         ("no notebook matches '0'",)),
    Case("figures_only_nothing", simple("figures", "--profile", "smoke", "--only"),
         ("--only: expected at least one argument",)),
    # ---- sweeps ---------------------------------------------------------------------------------
    Case("address_without_ray", simple("sweep", "--tasks", TASK, "--methods", METHOD, *SMOKE,
                                       "--address", "127.0.0.1:6379", "--results-dir", "{tmp}/r"),
         ("--address names a Ray cluster", "--backend ray")),
    Case("workers_zero", simple("sweep", "--tasks", TASK, "--methods", METHOD, "--workers", "0"),
         ("--workers: must be a positive int",)),
    Case("ray_nobody_there", lambda tmp, finished: rombrl(
        "sweep", "--tasks", TASK, "--methods", METHOD, *SMOKE, "--backend", "ray", "--address",
        f"127.0.0.1:{free_port()}", "--results-dir", tmp / "r"), ("no Ray cluster answers at",)),
    # ---- the results folder and the machine -----------------------------------------------------
    Case("results_root_is_a_file", results_root_is_a_file,
         ("Not a directory", "a part of that path is a file", "--results-dir")),
    Case("results_root_read_only", read_only_results,
         ("Permission denied", "choose a writable folder"), needs="read_only"),
    Case("disk_full", disk_full, ("run/config.json: No space left on device", "free disk space"),
         needs="strace",
         check=no_tmp_left),
    Case("run_locked", hold_lock, ("being written by another process",)),
    Case("another_configs_folder", lambda tmp, finished: run_args(finished, "--seed", "1"),
         ("holds a run with a different config", "config.seed is 0 there but 1 here")),
    Case("sampler_diverges", run_here("--option", "sghmc_lr=10000.0", method="bnn_mlp"),
         ("SGHMC diverged", "--option sghmc_lr=")),
    # ---- checkpoints ----------------------------------------------------------------------------
    Case("corrupt_checkpoint", unfinished_with_checkpoint(garbage),
         ("checkpoint.pt cannot be read as a checkpoint", "move it away"),
         absent=("weights_only", "can still be loaded"),
         check=checkpoint_kept(b"not a checkpoint")),
    Case("unsafe_pickle_checkpoint", unfinished_with_checkpoint(unsafe_pickle),
         ("cannot be read as a checkpoint", "holds a Python object"),
         absent=("weights_only", "add_safe_globals", "can still be loaded"),
         check=checkpoint_kept()),
    Case("checkpoint_with_wrong_keys", unfinished_with_checkpoint(wrong_keys),
         ("checkpoint.pt is not a checkpoint of a diff_drive/me_trpo run", "missing entries",
          "unexpected entries weights", "move it away"),
         absent=("KeyError", "load_state_dict", "Error(s) in loading"), check=checkpoint_kept()),
    # ---- DONE is not trusted blindly ------------------------------------------------------------
    Case("done_metrics_short_rebuilt", on_copy(short_metrics), ("results:",), code=0,
         one_line=False, check=metrics_unchanged),
    Case("done_metrics_short_no_checkpoint", on_copy(short_metrics, keep_checkpoint=False),
         ("marked DONE", "expected [0, 1]", "delete the folder to recompute")),
    Case("done_metrics_missing_column", on_copy(drop_column, keep_checkpoint=False),
         ("has no column(s) train_transitions", "delete the folder")),
    Case("done_metrics_missing", on_copy(lambda f: (f / "metrics.csv").unlink(),
                                         keep_checkpoint=False),
         ("metrics.csv is missing", "delete the folder")),
    Case("done_metrics_short_checkpoint_corrupt", on_copy(
        lambda f: (short_metrics(f), garbage(f / "checkpoint.pt"))),
         ("cannot be read as a checkpoint", "delete the folder"), absent=("weights_only",)),
    Case("done_config_not_json", on_copy(bad_json_config),
         ("config.json is missing or not valid JSON",)),
    # ---- transfer sources -----------------------------------------------------------------------
    Case("transfer_source_config_not_json", transfer_from(source_copy(bad_json_config)),
         ("transfer_from=", "source/config.json is missing or not valid JSON")),
    Case("transfer_source_not_finished", transfer_from(source_copy(not_done)),
         ("that run is not finished",)),
    Case("transfer_source_without_checkpoint", transfer_from(source_copy(no_checkpoint)),
         ("the source run's checkpoint.pt is missing", "re-run the source run")),
    Case("transfer_source_checkpoint_corrupt", transfer_from(
        source_copy(lambda f: garbage(f / "checkpoint.pt"))),
         ("source/checkpoint.pt cannot be read", "transfer SOURCE's file", "re-run the source run"),
         absent=("start this run from scratch", "weights_only")),
    # ---- plot -----------------------------------------------------------------------------------
    Case("plot_no_such_folder", simple("plot", "{tmp}/nothing", "--out", "{tmp}/x.png"),
         ("no such run folder",)),
    Case("plot_not_a_run_folder", empty_folder, ("config.json is missing or not valid JSON",)),
    Case("plot_not_a_png", plot_pdf, ("--out must name a .png file",)),
    # ---- bugs -----------------------------------------------------------------------------------
    Case("internal_error", internal_error,
         ("internal error ZeroDivisionError", "rerun with --debug"), code=1,
         absent=("Traceback",)),
    Case("internal_error_debug", internal_error_debug,
         ("Traceback", "internal error ZeroDivisionError"), code=1, one_line=False),
    Case("debug_after_the_command", lambda tmp, finished: run_args(tmp / "run", "--debug",
                                                                    task="hoper"),
         ("Traceback", "unknown task 'hoper'"), one_line=False),
    # ---- second hostile pass: run folders, checkpoints, signals ---------------------------------
    # a folder without checkpoint.pt is overwritten only where nothing is lost
    Case("summary_of_another_run", into(committed, "config.json", "metrics.csv"),
         ("holds a run with a different config", "config.budget.outer is 40 there but 2 here"),
         check=files_kept(committed, "config.json", "metrics.csv")),
    Case("config_of_another_run_alone", into(shared, "config.json", extra=("--seed", "1")),
         ("holds a run with a different config", "config.seed is 0 there but 1 here"),
         check=files_kept(shared, "config.json")),
    Case("metrics_alone", into(shared, "metrics.csv"),
         ("run/metrics.csv holds a run's results", "no config.json", "no checkpoint.pt to resume"),
         check=files_kept(shared, "metrics.csv")),
    Case("metrics_of_this_run_without_checkpoint", into(shared, "config.json", "metrics.csv"),
         ("run/metrics.csv holds this run's results", "no checkpoint.pt to resume from",
          "restore checkpoint.pt"), check=files_kept(shared, "config.json", "metrics.csv")),
    Case("config_not_json_without_checkpoint", on_copy(
        lambda f: (not_done(f), no_checkpoint(f), bad_json_config(f))),
         ("run/config.json is missing or not valid JSON",), check=damaged_config_kept),
    Case("config_of_this_run_alone_starts", into(shared, "config.json"), ("results:",), code=0,
         one_line=False, check=started),
    # damaged metrics are rebuilt from the checkpoint, or refused
    Case("done_metrics_row_short_rebuilt", on_copy(edit_row(lambda v: v.pop(2))), ("results:",),
         code=0, one_line=False, check=metrics_unchanged),
    Case("done_metrics_row_short_no_checkpoint", on_copy(edit_row(lambda v: v.pop(2)),
                                                         keep_checkpoint=False),
         ("run/metrics.csv: line 3 has 44 fields but its header 45", "delete the folder")),
    Case("done_metrics_row_long_no_checkpoint", on_copy(edit_row(lambda v: v.insert(2, "7")),
                                                        keep_checkpoint=False),
         ("run/metrics.csv: line 3 has 46 fields but its header 45", "delete the folder")),
    Case("done_metrics_nan_return_rebuilt", on_copy(nan_return), ("results:",), code=0,
         one_line=False, check=metrics_unchanged),
    Case("done_metrics_nan_return_no_checkpoint", on_copy(nan_return, keep_checkpoint=False),
         ("run/metrics.csv: row 1 has no finite number in eval_return_mean", "delete the folder")),
    # a column only the curve's band reads: re-used, the curve drawn without the band
    Case("done_metrics_without_std_reused", on_copy(without_column("eval_return_std")),
         ("results:", "curve:   ", "run/curve.png"), code=0,
         one_line=False),
    # options at their defaults are the same run
    Case("option_at_its_resolved_value_reused", on_copy(lambda f: None, "--option",
                                                        "scoring_starts=2"),
         ("results:",), code=0, one_line=False, check=metrics_unchanged),
    Case("stored_option_at_its_resolved_value_reused", on_copy(edit_config(
        lambda doc: doc["config"]["options"].update(scoring_starts=2))), ("results:",), code=0,
         one_line=False, check=metrics_unchanged),
    # links in the way
    Case("lock_is_a_symlink", on_copy(link_lock), ("run/.lock is a symbolic link", "remove it"),
         check=victim_kept),
    Case("out_dir_dangling_symlink", out_dir_link("nowhere/run"),
         ("run: a symbolic link to 'nowhere/run', which does not exist",),
         absent=("a file is in the way",)),
    Case("out_dir_symlink_loop", out_dir_link("run"), ("run: a symbolic link loop",),
         absent=("a file is in the way",)),
    # the machine and the environment
    Case("out_of_memory", run_here("--option", "hidden=[300000,300000]"),
         ("out of memory", "GB", "too large for this machine", "--option hidden"),
         absent=("internal error",), check=no_config_written),
    Case("bad_mplbackend", lambda tmp, finished: ["env", "MPLBACKEND=nonsense",
                                                  *run_args(tmp / "run")],
         ("MPLBACKEND='nonsense' is not a matplotlib backend",), check=nothing_written),
    # compact names a damaged config.json
    Case("compact_config_not_json", compact_copy(bad_json_config),
         ("run/config.json is missing or not valid JSON",), check=checkpoint_as_finished),
    Case("compact_provenance_not_an_object", compact_copy(edit_config(
        lambda doc: doc.update(provenance="x"))),
         ("run/config.json", "provenance is not an object"), check=checkpoint_as_finished),
    Case("compact_threads_not_a_count", compact_copy(edit_config(
        lambda doc: doc["provenance"].update(threads="many"))),
         ("run/config.json", "provenance.threads is 'many'"), check=checkpoint_as_finished),
    # (end of run-folder cases)
    # ---- second hostile pass: options, plot, sweeps, provenance ---------------------------------
    Case("option_of_the_lstm_policy_on_mlp", run_here("--option", "lstm_units=16"),
         ("option 'lstm_units' does not apply to method 'me_trpo'", "bnn_lstm"),
         check=nothing_written),
    Case("option_of_the_mlp_policy_on_lstm", run_here("--option", "mlp_hidden=[8]",
                                                      method="bnn_lstm"),
         ("option 'mlp_hidden' does not apply to method 'bnn_lstm'",), check=nothing_written),
    Case("option_of_our_policy_on_ppo", simple("run", "--task", TASK, "--method", "ppo", *SMOKE,
                                               "--option", "init_std=0.5",
                                               "--out-dir", "{tmp}/run"),
         ("option 'init_std' does not apply to method 'ppo'",), check=nothing_written),
    Case("option_fd_step_with_exact_fvp", run_here("--option", "fd_step=0.01"),
         ("option 'fd_step' does not apply to method 'me_trpo'", "fvp is 'exact'"),
         check=nothing_written),
    Case("option_balanced_with_per_batch", run_here("--option", "root_sampling=per_batch",
                                                    "--option", "balanced=false"),
         ("option 'balanced' does not apply to method 'me_trpo'",
          "root_sampling is 'per_batch'"), check=nothing_written),
    Case("option_terminal_penalty_off_diff_drive", run_here("--option", "terminal_penalty=false",
                                                            task="swimmer"),
         ("option 'terminal_penalty' does not apply to method 'me_trpo' on task 'swimmer'",),
         check=nothing_written),
    Case("samples_multiplier_on_model_free", simple("run", "--task", TASK, "--method", "trpo",
                                                    *SMOKE, "--samples-multiplier", "5",
                                                    "--out-dir", "{tmp}/run"),
         ("samples_multiplier applies to the model-based methods only", "'trpo'"),
         check=nothing_written),
    Case("option_given_twice", run_here("--option", "noise_scale=1", "--option", "noise_scale=2"),
         ("--option noise_scale is given twice",), check=nothing_written),
    Case("plot_same_folder_twice", plot_twice(lambda tmp: "run"),
         ("run folder run is given twice",), check=no_png),
    Case("plot_folder_and_its_dot_name", plot_twice(lambda tmp: "./run/"),
         ("run folder ./run/ is given twice", "as 'run'"), check=no_png),
    Case("plot_folder_and_a_link_to_it", plot_twice(symlink_to_run),
         ("run folder link is given twice",), check=no_png),
    Case("plot_copy_of_a_run", plot_twice(copy_of_run),
         ("run folders run and copy are both seed 0 of diff_drive/me_trpo",), check=no_png),
    Case("plot_config_task_climbs_out", plot_crafted("task", "../x"),
         ("run/config.json", "unknown task '../x'"), check=no_png),
    Case("plot_config_method_climbs_out", plot_crafted("method", "x/../../y"),
         ("run/config.json", "unknown method 'x/../../y'"), check=no_png),
    Case("plot_config_multiplier_not_an_int", plot_crafted("samples_multiplier", "1/../../z"),
         ("run/config.json", "samples_multiplier must be a positive int"), check=no_png),
    Case("sweep_run_being_written", sweep_into_a_locked_run,
         ("1 run(s) failed", "seed0: ", "is being written by another process"),
         absent=("RunLocked", "rombrl_lite.experiment")),
    # (end of option/plot cases)
    # ---- second hostile pass: figures --------------------------------------------------------
    # an unwritable figures folder is refused before the first cell runs (nothing_written: the
    # results folder, checked after it, is not even created)
    Case("figures_dir_read_only", lambda tmp, finished: (tmp / "fig").mkdir() or make_read_only(
        tmp / "fig") or [*READ_ONLY, *rombrl("figures", "--profile", "smoke", "--only", "01",
                                             "--no-progress", "--figures-dir", tmp / "fig",
                                             "--results-dir", tmp / "results")],
         ("fig: Permission denied", "it is read-only for you", "--figures-dir"),
         needs="read_only", check=nothing_written),
    Case("figures_dir_is_a_file", lambda tmp, finished: (tmp / "fig").write_text("a file") and [
        *rombrl("figures", "--profile", "smoke", "--only", "01", "--no-progress",
                "--figures-dir", tmp / "fig", "--results-dir", tmp / "results")],
         ("fig: File exists", "a file is in the way", "--figures-dir"), check=nothing_written),
    # (end of figures cases)
]


def _available(case: Case) -> str | None:
    if case.needs == "read_only" and READ_ONLY is None:
        return "no way to make a folder read-only for this process here"
    if case.needs == "strace" and shutil.which("strace") is None:
        return "strace is not installed"
    return None


@pytest.fixture(scope="module")
def outcomes(finished, tmp_path_factory) -> dict[str, tuple[Path, object]]:
    """Every case's folder and outcome (or why it cannot run here), two subprocesses at a time."""
    root = tmp_path_factory.mktemp("cases")

    def one(case: Case):
        tmp = root / case.name
        tmp.mkdir()
        if _available(case):
            return case.name, (tmp, _available(case))
        try:
            return case.name, (tmp, call(case.prepare(tmp, finished), cwd=tmp))
        finally:
            holder = BACKGROUND.pop(tmp, None)
            if holder is not None:
                holder.kill()
                holder.wait()
            if (tmp / "results").is_dir():
                make_writable(tmp / "results")

    with ThreadPoolExecutor(max_workers=2) as pool:
        return dict(pool.map(one, CASES))


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_bad_input_and_faults(case: Case, outcomes, finished):
    tmp, outcome = outcomes[case.name]
    if isinstance(outcome, str):
        pytest.skip(outcome)
    err = outcome.stderr.strip()
    assert outcome.returncode == case.code, f"exit {outcome.returncode}\n{err}\n{outcome.stdout}"
    if case.code == 0:
        text = outcome.stdout
    else:
        text = err.splitlines()[-1] if err else ""
        assert text.startswith("rombrl-lite"), err
        if case.one_line:
            assert len(err.splitlines()) == 1, f"not one line:\n{err}"
    for fragment in case.fragments:
        assert fragment in (err if not case.one_line and case.code else text), (fragment, err)
    for fragment in case.absent:
        assert fragment not in err, (fragment, err)
    if case.check is not None:
        case.check(tmp, finished)


# ---- a kill at every write ----------------------------------------------------------------------
@needs_strace
def test_a_kill_at_every_write_resumes_to_the_same_metrics(tmp_path):
    """SIGKILL at the N-th fsync (every checkpoint, metrics, DONE and config write, before it is
    renamed into place) for N = 1, 2, ... until a run completes unkilled; each killed folder is
    resumed and must end as the uninterrupted run: the same metrics, DONE, no .tmp file. (The
    run is model-free TRPO, the cheapest smoke run: the files and their writes are the same for
    every method; resuming model-based runs exactly is test_experiment.py's.)"""

    def command(folder: Path) -> list[str]:
        return rombrl("run", "--task", TASK, "--method", "trpo", *SMOKE, "--threads", 1,
                      "--out-dir", folder)

    def attempt(n: int):
        folder = tmp_path / f"kill{n}"
        killed = call(["strace", "-f", "-qq", "-o", os.devnull, "-e", "trace=fsync",
                       "-e", f"inject=fsync:signal=SIGKILL:when={n}", *command(folder)])
        resumed = call(command(folder)) if killed.returncode != 0 else None
        return n, folder, killed, resumed

    results, n, complete = [], 1, None
    with ThreadPoolExecutor(max_workers=2) as pool:
        while complete is None:
            assert n < 40, "the run never completed"
            for item in pool.map(attempt, (n, n + 1)):
                results.append(item)
                if item[2].returncode == 0 and complete is None:
                    complete = item
            n += 2
    reference = deterministic(read_metrics(complete[1] / "metrics.csv"))
    kill_points = complete[0] - 1
    assert kill_points >= 2 * 2 + 3, f"only {kill_points} writes in a 2-iteration run?"
    for n, folder, killed, resumed in results:
        if n >= complete[0]:
            continue
        assert killed.returncode in (-signal.SIGKILL, 128 + signal.SIGKILL), (n, killed.stderr)
        assert resumed.returncode == 0, (n, resumed.stderr)
        assert (folder / "DONE").exists(), n
        assert not list(folder.glob(".*.tmp")), f"kill point {n}: a .tmp file was left"
        assert deterministic(read_metrics(folder / "metrics.csv")) == reference, \
            f"kill point {n}: the resumed metrics differ from the uninterrupted run's"
    print(f"\n{kill_points} kill points (one per fsync of a 2-iteration smoke run)")


# ---- a checkpoint of another method ------------------------------------------------------------
@pytest.mark.parametrize("recorded", [True, False], ids=["with_run_record", "legacy_no_record"])
def test_a_swapped_checkpoint_of_another_method_is_named(recorded, finished, tmp_path):
    """A model-free TRPO run's folder (its config.json, as a trpo run writes it first) holding the
    finished ME-TRPO run's checkpoint.pt: with the checkpoint's run record, and without it (as
    written before checkpoints recorded their run, so only loading the state can tell)."""
    from rombrl_lite.config import ExperimentConfig
    from rombrl_lite.experiment import check_config

    folder = tmp_path / "run"
    folder.mkdir()
    trpo = ExperimentConfig(TASK, "trpo", profile="smoke", seed=0, experiment="forward-smoke")
    (folder / "config.json").write_text(json.dumps(check_config(trpo)))
    state = torch.load(finished / "checkpoint.pt", weights_only=True)
    if not recorded:
        del state["run"]
    torch.save(state, folder / "checkpoint.pt")
    swapped = (folder / "checkpoint.pt").read_bytes()
    result = call(rombrl("run", "--task", TASK, "--method", "trpo", *SMOKE, "--threads", 1,
                         "--out-dir", folder))
    err = result.stderr.strip()
    assert result.returncode == 2 and len(err.splitlines()) == 1, err
    expected = ("is a checkpoint of a diff_drive/me_trpo run, not of this diff_drive/trpo run"
                if recorded else "is not a checkpoint of a diff_drive/trpo run")
    assert f"{folder}/checkpoint.pt {expected}" in err, err
    for raw in ("KeyError", "load_state_dict", "Error(s) in loading", "Traceback"):
        assert raw not in err
    assert (folder / "checkpoint.pt").read_bytes() == swapped and not (folder / "DONE").exists()


# ---- sweeps and their processes -----------------------------------------------------------------
def _lock_pid(folder: Path, deadline: float) -> int:
    """The pid a run's .lock names (the process running it), once it is there."""
    while time.time() < deadline:
        try:
            text = (folder / ".lock").read_text().strip()
            if text:
                return int(text)
        except (OSError, ValueError):
            pass
        time.sleep(0.05)
    raise AssertionError(f"no run started in {folder}")


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    return "\nState:\tZ" not in state  # a zombie is dead


def _sweep(results: Path, seeds=(0, 1)) -> subprocess.Popen:
    return subprocess.Popen(
        rombrl("sweep", "--tasks", TASK, "--methods", METHOD, "--seeds", *seeds, *SMOKE,
               "--workers", 2, "--results-dir", results),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)


def test_a_killed_sweep_worker_is_that_run_dying_and_the_others_finish(tmp_path):
    runs = tmp_path / "results" / f"forward-smoke/{TASK}/{METHOD}"
    sweep = _sweep(tmp_path / "results")
    try:
        worker = _lock_pid(runs / "seed0", time.time() + 120)
        os.kill(worker, signal.SIGKILL)
        out, err = sweep.communicate(timeout=180)
    finally:
        sweep.kill()
    lines = err.strip().splitlines()
    assert sweep.returncode == 2 and len(lines) == 1, err
    assert "1 run(s) failed: " in lines[0] and "seed0: the run's process was killed by SIGKILL" \
        in lines[0], err
    assert "seed1" not in lines[0], "only the killed run failed"
    assert (runs / "seed1" / "DONE").exists() and not (runs / "seed0" / "DONE").exists()


def test_killing_the_sweep_kills_its_runs(tmp_path):
    runs = tmp_path / "results" / f"forward-smoke/{TASK}/{METHOD}"
    sweep = _sweep(tmp_path / "results")
    try:
        deadline = time.time() + 120
        workers = [_lock_pid(runs / f"seed{s}", deadline) for s in (0, 1)]
        os.kill(sweep.pid, signal.SIGKILL)
        sweep.wait(timeout=30)
    finally:
        sweep.kill()
    deadline = time.time() + 60
    while any(map(_alive, workers)) and time.time() < deadline:
        time.sleep(0.1)
    assert not any(map(_alive, workers)), "a sweep worker outlived its killed parent"
    # an orphaned worker would have finished its run: none did
    assert not list(runs.glob("seed*/DONE")), "a run went on after its sweep was killed"


# ---- finished results on a read-only disk ---------------------------------------------------
@needs_read_only
def test_finished_results_are_reusable_on_a_read_only_disk(finished, tmp_path):
    """Re-use (``run``), ``plot`` and a notebook's re-draw (``sweep`` of finished configs) on a
    chmod a-w copy, by a process the permission bits bind: nothing in the folder is written,
    the lock file not even created."""
    results = tmp_path / "results"
    folder = copy_run(finished, results / f"forward-smoke/{TASK}/{METHOD}/seed0")
    (tmp_path / "out").mkdir()
    make_read_only(results)
    before = sorted((p.name, p.stat().st_mtime_ns) for p in folder.iterdir())
    try:
        reuse = call([*READ_ONLY, *run_args(folder)])
        assert reuse.returncode == 0, reuse.stderr
        assert "curve:   not drawn" in reuse.stdout and "rombrl-lite plot" in reuse.stdout
        plot = call([*READ_ONLY, *rombrl("plot", folder, "--out", tmp_path / "out" / "c.png")])
        assert plot.returncode == 0 and (tmp_path / "out" / "c.png").stat().st_size > 0, \
            plot.stderr
        redraw = call([*READ_ONLY, sys.executable, "-c",
                       "import sys\nfrom rombrl_lite.config import ExperimentConfig\n"
                       "from rombrl_lite.sweep import sweep\n"
                       f"cfg = ExperimentConfig({TASK!r}, {METHOD!r}, 'smoke', 0, "
                       "experiment='forward-smoke', options={'sample_noise': False})\n"
                       "print(sweep([cfg], sys.argv[1], progress=False))", str(results)])
        assert redraw.returncode == 0 and str(folder) in redraw.stdout, redraw.stderr
    finally:
        make_writable(results)
    assert sorted((p.name, p.stat().st_mtime_ns) for p in folder.iterdir()) == before
    assert not (folder / ".lock").exists()


@needs_strace
def test_reusing_a_finished_run_opens_no_file_for_writing(finished, tmp_path):
    """As root too: strace records every open of the re-use; none in the folder may write."""
    folder = copy_run(finished, tmp_path / "run", skip=(".lock",))
    log = tmp_path / "strace.log"
    result = call(["strace", "-f", "-qq", "-o", log, "-e",
                   "trace=open,openat,creat,mkdir,mkdirat,unlink,unlinkat,rename,renameat,"
                   "renameat2", *run_args(folder)])
    assert result.returncode == 0, result.stderr
    writes = [line for line in log.read_text().splitlines() if str(folder) in line and (
        any(flag in line for flag in ("O_WRONLY", "O_RDWR", "O_CREAT")) or
        any(f"{call_}(" in line for call_ in ("creat", "mkdir", "unlink", "rename")))]
    assert not writes, "re-use wrote into the finished folder:\n" + "\n".join(writes)

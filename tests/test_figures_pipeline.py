"""Results that cannot be clobbered: ``rombrl-lite figures`` against profiles, failures, kills,
Ctrl-C, lost kernel messages and bad seeds.

* Without --figures-dir/--results-dir a profile writes where the notebooks' own defaults say
  (smoke: the git-ignored ``notebooks/_build/smoke/``), never into the committed folders.
* A notebook's figures and tables reach their folder together, once it has succeeded: a failed
  or killed notebook leaves the old ones of that notebook as they were.
* Ctrl-C says one line and removes the build folder.
* The kernel talks over Unix sockets (IPC, no TCP port to lose to another kernel), and a kernel
  that sits idle without replying is an error naming the cell, not a wait for ever.
* Every notebook's setup cell refuses bad ``seeds`` (as papermill's ``-p``/``-y`` give them).

Tiny stand-in notebooks keep the tests to a few seconds; the Ctrl-C test runs one through the
command line.
"""

import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rombrl_lite import figures
from rombrl_lite.figures import REPO, NotebookFailed, execute, list_notebooks, regenerate_figures

NOTEBOOKS = list_notebooks()
PARAMETERS = '''# %% tags=["parameters"]
profile: str = "quick"
seeds: list[int] | None = None
out_dir: str | None = None
results_dir: str | None = None

'''
#: a cell that saves one file into the figures folder
SAVE = '''# %%
from pathlib import Path

Path(out_dir).mkdir(parents=True, exist_ok=True)
(Path(out_dir) / "{name}").write_text("new")

'''


def tiny(tmp_path: Path, *cells: str) -> Path:
    """``tmp_path/nb/01_tiny.py``: the four parameters, then ``cells`` (py:percent)."""
    folder = tmp_path / "nb"
    folder.mkdir(exist_ok=True)
    source = folder / "01_tiny.py"
    source.write_text(PARAMETERS + "".join(cells))
    return source


def sleeping_cell(reached: Path, text: str, imports: str = "") -> str:
    """A cell that writes ``text`` (an f-string's inside, evaluated in the kernel) to
    ``reached`` and then computes on for two minutes: a notebook known to be mid-cell."""
    return (f"# %%\nimport os, time\n{imports}\n"
            f"Path({str(reached)!r}).write_text(f\"{text}\")\ntime.sleep(120)\n")


def wait_until_reached(reached: Path, run: subprocess.Popen) -> None:
    """Wait (at most two minutes) for a :func:`sleeping_cell` to start in ``run``."""
    deadline = time.monotonic() + 120
    while not (reached.exists() and reached.read_text()):
        assert run.poll() is None and time.monotonic() < deadline, run.communicate()
        time.sleep(0.1)


def old_figures(folder: Path, *names: str) -> Path:
    folder.mkdir()
    for name in names:
        (folder / name).write_text("old")
    return folder


def contents(folder: Path) -> dict[str, str]:
    return {p.name: p.read_text() for p in folder.iterdir()}


# ---- where a profile writes --------------------------------------------------------------------
def test_smoke_figures_by_default_go_where_the_notebooks_put_smoke(monkeypatch):
    """``rombrl-lite figures --profile smoke`` without --figures-dir/--results-dir writes into the
    git-ignored ``notebooks/_build/smoke/`` (as a notebook run at smoke by hand does), not into
    the committed figures/; quick and paper keep figures/ and results/. The notebook is a
    stand-in that saves one file into the folder it is given."""
    from rombrl_lite import cli

    name = f"probe-{os.getpid()}.txt"
    told = {}

    def stand_in(source, profile, out_dir, results_dir, **kwargs):
        told["results_dir"] = Path(results_dir).resolve()
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        (Path(out_dir) / name).write_text(profile)
        return figures.NotebookRun(source.stem, Path(out_dir) / name, 0.0)

    monkeypatch.setattr(figures, "execute", stand_in)
    smoke = REPO / "notebooks" / "_build" / "smoke"
    try:
        assert cli.main(["figures", "--profile", "smoke", "--only", "01", "--no-progress"]) == 0
        assert (smoke / "figures" / name).read_text() == "smoke"
        assert told["results_dir"] == (smoke / "results").resolve()
    finally:
        (smoke / "figures" / name).unlink(missing_ok=True)
    assert not (REPO / "figures" / name).exists()
    assert figures.output_dirs("quick") == figures.output_dirs("paper") == (
        REPO / "figures", REPO / "results")


# ---- a notebook's outputs move together ---------------------------------------------------------
def test_a_failed_notebook_leaves_its_old_figures_and_a_good_run_replaces_them_all(tmp_path):
    """The notebook fails after saving the first of its two figures: both old ones stay. Without
    the failure, both are replaced."""
    source = tiny(tmp_path, SAVE.format(name="a.png"),
                  '# %%\nraise RuntimeError("stopped half-way")\n\n', SAVE.format(name="b.png"))
    figures = old_figures(tmp_path / "fig", "a.png", "b.png")
    with pytest.raises(NotebookFailed, match="stopped half-way"):
        regenerate_figures("smoke", None, figures, tmp_path / "res", progress=False,
                           notebooks_dir=source.parent, build_dir=tmp_path / "build")
    assert contents(figures) == {"a.png": "old", "b.png": "old"}
    source.write_text(source.read_text().replace('raise RuntimeError("stopped half-way")', "pass"))
    regenerate_figures("smoke", None, figures, tmp_path / "res", progress=False,
                       notebooks_dir=source.parent)
    assert contents(figures) == {"a.png": "new", "b.png": "new"}


def test_the_pair_names_the_figures_folder_not_the_staging_one(tmp_path):
    """A path a cell prints is written into the pair as where the file ends up."""
    source = tiny(tmp_path, SAVE.format(name="a.png") + 'print(Path(out_dir) / "a.png")\n')
    figures = tmp_path / "fig"
    regenerate_figures("quick", None, figures, tmp_path / "res", progress=False,
                       notebooks_dir=source.parent)
    pair = source.with_suffix(".ipynb").read_text()
    assert str(figures / "a.png") in pair and ".figures" not in pair


def test_a_figures_run_killed_mid_notebook_leaves_its_old_figures(tmp_path):
    """SIGKILL of a ``figures`` run after its notebook saved a figure, while it computes on."""
    reached = tmp_path / "reached"
    source = tiny(tmp_path, SAVE.format(name="a.png"),
                  sleeping_cell(reached, "{os.getpid()} {get_connection_file()}",
                                "\nfrom ipykernel import get_connection_file\n"))
    figures = old_figures(tmp_path / "fig", "a.png")
    code = ("import sys\nfrom pathlib import Path\n"
            "from rombrl_lite.figures import regenerate_figures\n"
            "regenerate_figures('smoke', None, Path(sys.argv[1]), Path(sys.argv[2]), "
            "progress=False, notebooks_dir=Path(sys.argv[3]), build_dir=Path(sys.argv[4]))")
    run = subprocess.Popen([sys.executable, "-c", code, str(figures), str(tmp_path / "res"),
                            str(source.parent), str(tmp_path / "build")],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    wait_until_reached(reached, run)
    run.kill()
    run.communicate()
    pid, connection = reached.read_text().split(" ", 1)
    with contextlib.suppress(ProcessLookupError):  # the kernel, in a session of its own
        os.kill(int(pid), signal.SIGKILL)
    sockets = json.loads(Path(connection).read_text())["ip"]  # what nobody is left to remove
    for leftover in [Path(connection), *Path(sockets).parent.glob(f"{Path(sockets).name}-*")]:
        leftover.unlink()
    assert contents(figures) == {"a.png": "old"}


# ---- Ctrl-C --------------------------------------------------------------------------------------
def test_ctrl_c_during_figures_says_one_line_and_removes_its_build_folder(tmp_path):
    """SIGINT to the command's process group (what Ctrl-C in a terminal does) while a notebook's
    cell runs: exit 130, one line naming the notebook, no build folder left, the old figure kept.
    The command line's own code path (``rombrl-lite figures``) on a stand-in notebook whose cell
    says when it has started, so the signal lands inside the cell, not at a guessed moment."""
    reached = tmp_path / "reached"
    source = tiny(tmp_path, SAVE.format(name="01_tiny.png"), sleeping_cell(reached, "running"))
    figures = old_figures(tmp_path / "fig", "01_tiny.png")
    # Ctrl-C as a terminal's foreground command gets it: a test run in the background (as
    # `.ci/run` started with `&`) hands its children SIGINT ignored, and Python keeps that
    code = ("import signal, sys\nsignal.signal(signal.SIGINT, signal.default_int_handler)\n"
            "from pathlib import Path\nimport rombrl_lite.figures as f\n"
            "f.NOTEBOOKS = Path(sys.argv[1])  # the stand-in's folder\n"
            "from rombrl_lite.cli import main\nraise SystemExit(main(sys.argv[2:]))")
    run = subprocess.Popen(
        [sys.executable, "-c", code, str(source.parent), "figures", "--profile", "smoke",
         "--only", "01", "--no-progress", "--figures-dir", str(figures), "--results-dir",
         str(tmp_path / "res")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
        env={**os.environ, "MPLBACKEND": "Agg"})
    wait_until_reached(reached, run)
    os.killpg(run.pid, signal.SIGINT)
    out, err = run.communicate(timeout=120)
    assert run.returncode == 130, err
    assert len(err.strip().splitlines()) == 1, err
    assert err.startswith("rombrl-lite figures: interrupted in 01_tiny.py"), err
    assert "resumes from its last checkpoint" not in err
    build = re.search(r"building in (\S+)", out).group(1)
    assert not os.path.exists(build), "the interrupted run left its build folder"
    assert contents(figures) == {"01_tiny.png": "old"}


# ---- the kernel: IPC and the watchdog -----------------------------------------------------------
def test_the_kernel_talks_over_ipc_and_stderr_says_nothing_about_tcp(tmp_path, capfd):
    source = tiny(tmp_path, SAVE.format(name="x"), '''# %%
import json

from ipykernel import get_connection_file

info = json.loads(Path(get_connection_file()).read_text())
(Path(out_dir) / "transport.txt").write_text(info["transport"])
''')
    regenerate_figures("smoke", None, tmp_path / "fig", tmp_path / "res", progress=False,
                       notebooks_dir=source.parent)
    assert (tmp_path / "fig" / "transport.txt").read_text() == "ipc"
    assert "TCP" not in capfd.readouterr().err


DROP_REPLIES = '''# %%
kernel = get_ipython().kernel
send = kernel.session.send


def drop_execute_replies(stream, msg_type, content=None, parent=None, *args, **kwargs):
    """The kernel's send, except that an execute_reply never leaves (a message gone astray)."""
    if msg_type == "execute_reply":
        return {"content": content}
    return send(stream, msg_type, content, parent, *args, **kwargs)


kernel.session.send = drop_execute_replies
'''


def test_a_kernel_idle_without_a_reply_is_an_error_naming_the_cell(tmp_path):
    """The last cell makes the kernel drop its replies: it goes idle, the reply never comes. The
    watchdog (hang_timeout 1 s) names the notebook and the cell within seconds, where papermill
    waited for ever; the cell before computes for 3 s, longer than hang_timeout, untouched."""
    source = tiny(tmp_path, "# %%\nimport time\n\ntime.sleep(3)\n\n", DROP_REPLIES)
    start = time.monotonic()
    with pytest.raises(NotebookFailed, match=r"01_tiny\.py hung in cell 3: the kernel is idle"):
        execute(source, "smoke", tmp_path / "fig", tmp_path / "res", build_dir=tmp_path / "b",
                progress=False, hang_timeout=1)
    assert time.monotonic() - start < 60


# ---- seeds ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("source", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_every_notebook_refuses_bad_seeds_in_its_setup_cell(source):
    """The parameters cell, a bad ``seeds`` as papermill injects it (``-p seeds abc``, ``-y
    'seeds: [0, -5]'``, ...), then the setup cell: each is refused naming seeds, before any
    work."""
    import jupytext

    parameters, setup = [c.source for c in jupytext.read(source).cells
                         if c.cell_type == "code"][:2]
    for bad in ("abc", [0, -5], [], 3, [1.5], [True]):
        scope: dict = {}
        exec(parameters, scope)
        scope.update(profile="smoke", seeds=bad)
        with pytest.raises(ValueError, match=re.escape(
                f"seeds must be a non-empty list of non-negative integers, got {bad!r}")):
            exec(setup, scope)


def test_a_notebook_whose_kernel_hung_is_run_once_more(tmp_path, capsys):
    """A hang (the kernel idle, a cell's reply lost) is no fault of the notebook: ``figures`` runs
    it once more from the start, and publishes that run's files; a second hang fails it."""
    flag = tmp_path / "hung-once"
    once = (f"# %%\nfrom pathlib import Path\n\nif not Path({str(flag)!r}).exists():\n"
            f"    Path({str(flag)!r}).write_text('')\n" +
            "".join(f"    {line}\n" if line.strip() else "\n"
                    for line in DROP_REPLIES.removeprefix("# %%\n").splitlines()) + "\n")
    source = tiny(tmp_path, once, SAVE.format(name="a.png"))
    regenerate_figures("smoke", None, tmp_path / "fig", tmp_path / "res", progress=False,
                       notebooks_dir=source.parent, hang_timeout=1)
    assert (tmp_path / "fig" / "a.png").read_text() == "new"
    assert "01_tiny.py hung in cell" in capsys.readouterr().out
    always = tiny(tmp_path, DROP_REPLIES)
    with pytest.raises(NotebookFailed, match=r"01_tiny\.py hung twice, the second time in cell 2"):
        regenerate_figures("smoke", None, tmp_path / "fig2", tmp_path / "res", progress=False,
                           notebooks_dir=always.parent, hang_timeout=1)

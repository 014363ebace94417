"""The notebooks: executed at smoke (01 by papermill, the path of ``rombrl-lite figures``; the
others by nbval on papermill-prepared copies, the CI path), their committed .ipynb pairs in sync
with the .py sources, and the pipeline (selection, build folders, pair writing, installs without
the notebooks).

Figures and results go to temporary folders, so the committed ``figures/`` stay as the quick run
left them. The notebooks' own asserts are the value checks.
"""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from rombrl_lite.figures import (
    REPO,
    NotebookFailed,
    execute,
    list_notebooks,
    notebook_dirs,
    regenerate_figures,
    select,
    to_ipynb,
)

NOTEBOOKS = list_notebooks()
#: 01 runs through papermill's execute() (the `figures` path); the others through nbval only, so
#: CI does not run any notebook twice.
PAPERMILL = [p for p in NOTEBOOKS if p.stem.startswith("01_")]
NBVAL = [p for p in NOTEBOOKS if p not in PAPERMILL]


def _ids(paths):
    return [p.stem for p in paths]


@pytest.mark.notebook
@pytest.mark.parametrize("source", PAPERMILL, ids=_ids(PAPERMILL))
def test_notebook_runs_at_smoke_through_papermill(source, tmp_path):
    run = execute(source, "smoke", tmp_path / "figures", tmp_path / "results",
                  build_dir=tmp_path / "build", progress=False)
    assert run.executed.exists()
    assert list((tmp_path / "figures").glob("*.png")), f"{source.name} wrote no figure"
    outputs = [o for c in json.loads(run.executed.read_text())["cells"]
               for o in c.get("outputs", [])]
    assert any("image/png" in o.get("data", {}) for o in outputs), \
        "the executed notebook carries no figure (the pair would show none)"


@pytest.mark.notebook
@pytest.mark.parametrize("source", NBVAL, ids=_ids(NBVAL))
def test_notebook_passes_nbval_at_smoke(source, tmp_path):
    """papermill ``prepare_only`` injects the smoke parameters into a copy; ``pytest --nbval-lax``
    runs every cell of it in a fresh kernel (in its own rootdir and ini file: the project's
    addopts do not apply) and fails on any error."""
    import papermill as pm

    run = tmp_path / "nbval"
    run.mkdir()
    prepared = run / f"{source.stem}.ipynb"
    pm.execute_notebook(str(to_ipynb(source, tmp_path / "build")), str(prepared),
                        parameters={"profile": "smoke", "out_dir": str(tmp_path / "figures"),
                                    "results_dir": str(tmp_path / "results")},
                        prepare_only=True, kernel_name="python3", progress_bar=False)
    (run / "pytest.ini").write_text("[pytest]\n")
    result = subprocess.run(
        [sys.executable, "-m", "pytest", "--nbval-lax", "--nbval-current-env", "-p",
         "no:cacheprovider", "-q", "-c", str(run / "pytest.ini"), "--rootdir", str(run),
         str(prepared)],
        cwd=run, capture_output=True, text=True, timeout=900,
        env={**os.environ, "MPLBACKEND": "Agg"})
    assert result.returncode == 0, result.stdout[-4000:] + result.stderr[-2000:]
    assert " passed" in result.stdout
    assert list((tmp_path / "figures").glob("*.png")), f"{source.name} wrote no figure"


# ---- the committed pairs -------------------------------------------------------------------------
def _cells(path: Path) -> list[tuple[str, str]]:
    """A notebook's cells as (type, source), outputs ignored, read by jupytext either way."""
    import jupytext

    nb = jupytext.read(path, fmt="ipynb" if path.suffix == ".ipynb" else None)
    return [(c.cell_type, c.source) for c in nb.cells]


@pytest.mark.parametrize("source", NOTEBOOKS, ids=_ids(NOTEBOOKS))
def test_the_paired_notebook_is_in_sync_with_its_source(source):
    number = source.stem.split("_", 1)[0]
    pair = source.with_suffix(".ipynb")
    regenerate = f"rombrl-lite figures --profile quick --only {number}"
    if not pair.exists():
        pytest.fail(f"{pair.relative_to(REPO)} is missing: run `{regenerate}` and commit it")
    mine, theirs = _cells(source), _cells(pair)
    if mine != theirs:
        first = next((i for i, (a, b) in enumerate(zip(mine, theirs, strict=False))
                      if a != b),
                     min(len(mine), len(theirs)))
        pytest.fail(f"{pair.name} is out of sync with {source.name} (first at cell {first}; "
                    f"{len(mine)} vs {len(theirs)} cells): run `{regenerate}`, or keep its outputs "
                    f"with `jupytext --update --to ipynb {source.relative_to(REPO)}`")


TINY = '''# ---
# jupyter:
#   jupytext:
#     cell_metadata_filter: tags,-all
#     formats: ipynb,py:percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # A tiny notebook

# %% tags=["parameters"]
profile: str = "quick"
seeds: list[int] | None = None
out_dir: str | None = None
results_dir: str | None = None

# %%
import time
from pathlib import Path

time.sleep(1.0)
Path(out_dir).mkdir(parents=True, exist_ok=True)
(Path(out_dir) / f"{profile}.txt").write_text("done")
print("the answer is", 6 * 7)
'''


def _tiny(tmp_path: Path) -> Path:
    folder = tmp_path / "nb"
    folder.mkdir()
    (folder / "01_tiny.py").write_text(TINY)
    return folder


def test_a_quick_run_writes_a_clean_pair_and_a_smoke_run_none(tmp_path):
    folder = _tiny(tmp_path)
    source, pair = folder / "01_tiny.py", folder / "01_tiny.ipynb"
    regenerate_figures("smoke", None, tmp_path / "fig", tmp_path / "res", progress=False,
                       notebooks_dir=folder)
    assert (tmp_path / "fig" / "smoke.txt").exists() and not pair.exists(), \
        "a smoke run must not write into the notebook folder"
    regenerate_figures("quick", None, tmp_path / "fig", tmp_path / "res", progress=False,
                       notebooks_dir=folder)
    doc = json.loads(pair.read_text())
    assert _cells(pair) == _cells(source)
    assert not any("injected-parameters" in c["metadata"].get("tags", []) for c in doc["cells"])
    assert all(set(c["metadata"]) <= {"tags"} for c in doc["cells"]), "papermill metadata left"
    counts = [c["execution_count"] for c in doc["cells"] if c["cell_type"] == "code"]
    assert counts == list(range(1, len(counts) + 1))
    assert set(doc["metadata"]) <= {"kernelspec", "jupytext"}
    assert doc["metadata"]["jupytext"]["formats"] == "ipynb,py:percent"
    outputs = [o for c in doc["cells"] for o in c.get("outputs", [])]
    assert any("the answer is 42" in "".join(o.get("text", "")) for o in outputs)
    assert "papermill" not in pair.read_text() and "start_time" not in pair.read_text()
    assert pair.stat().st_mtime_ns == source.stat().st_mtime_ns, \
        "jupytext refuses a pair newer than its source"
    assert sorted(p.name for p in folder.iterdir()) == ["01_tiny.ipynb", "01_tiny.py"]


def test_figures_pass_the_seeds_to_the_notebooks_and_refuse_bad_ones(tmp_path):
    folder = _tiny(tmp_path)
    source = folder / "01_tiny.py"
    source.write_text(source.read_text() + '(Path(out_dir) / "seeds.txt").write_text(str(seeds))\n')
    regenerate_figures("smoke", None, tmp_path / "fig", tmp_path / "res", progress=False,
                       notebooks_dir=folder, seeds=[3, 4])
    assert (tmp_path / "fig" / "seeds.txt").read_text() == "[3, 4]"
    for bad in ([], [-1], [True]):
        with pytest.raises(ValueError, match="seeds must be"):
            regenerate_figures("smoke", None, tmp_path / "fig2", tmp_path / "res", progress=False,
                               notebooks_dir=folder, seeds=bad)
    assert not (tmp_path / "fig2").exists()


def test_two_figure_runs_at_once_build_in_their_own_folders(tmp_path):
    folder = _tiny(tmp_path)
    code = ("import sys\nfrom pathlib import Path\n"
            "from rombrl_lite.figures import regenerate_figures\n"
            "regenerate_figures('smoke', None, Path(sys.argv[1]), Path(sys.argv[1]), "
            "progress=False, notebooks_dir=Path(sys.argv[2]))")
    procs = [subprocess.Popen([sys.executable, "-c", code, str(tmp_path / f"out{i}"), str(folder)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for i in range(2)]
    outs = [p.communicate(timeout=300) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs
    builds = [next(line.split("building in ", 1)[1] for line in out.splitlines()
                   if "building in" in line) for out, _ in outs]
    assert builds[0] != builds[1], "two figure runs shared one build folder"
    assert not any(map(os.path.exists, builds)), "a successful run leaves no build folder"
    assert sorted(p.name for p in folder.iterdir()) == ["01_tiny.py"]


def test_a_non_editable_install_says_figures_need_a_clone(tmp_path):
    """``pip install .`` (here: into a --target folder, from a copy of the sources): ``list``
    works, ``figures`` says in one line to run from a clone."""
    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(REPO / name, src / name)
    shutil.copytree(REPO / "rombrl_lite", src / "rombrl_lite",
                    ignore=shutil.ignore_patterns("__pycache__"))
    site = tmp_path / "site"
    install = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps",
                              "--no-build-isolation", "--target", str(site), str(src)],
                             capture_output=True, text=True, timeout=300)
    assert install.returncode == 0, install.stderr[-2000:]
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {**os.environ, "PYTHONPATH": str(site)}

    def cli(*args):
        return subprocess.run([sys.executable, "-m", "rombrl_lite", *args], cwd=elsewhere,
                              env=env, capture_output=True, text=True, timeout=120)

    where = subprocess.run([sys.executable, "-c", "import rombrl_lite; print(rombrl_lite.__file__)"
                            ], cwd=elsewhere, env=env, capture_output=True, text=True)
    assert where.stdout.startswith(str(site)), where.stdout
    listed = cli("list")
    assert listed.returncode == 0 and "tasks:" in listed.stdout, listed.stderr
    assert "options:" in listed.stdout and "sghmc_lr" in listed.stdout
    assert "run from a clone of the repository" in " ".join(listed.stdout.split())
    figures = cli("figures", "--profile", "smoke", "--only", "01")
    lines = figures.stderr.strip().splitlines()
    assert figures.returncode == 2 and len(lines) == 1, figures.stderr
    assert lines[0].startswith("rombrl-lite figures:") and "run from a clone of the repository" \
        in lines[0]


# ---- selection and parameters ------------------------------------------------------------------
def test_selection_by_number_name_or_unique_prefix(tmp_path):
    assert [p.stem for p in select(["1", "03"])] == [NOTEBOOKS[0].stem, NOTEBOOKS[2].stem]
    assert [p.stem for p in select(["02_bamdp"])] == [NOTEBOOKS[1].stem]
    for only, message in (([""], "empty notebook name"), (["0"], "no notebook matches '0'"),
                          (["99"], "no notebook matches '99'"), ([], "no notebook selected")):
        with pytest.raises(ValueError, match=message):
            select(only)
    folder = tmp_path / "nb"
    folder.mkdir()
    for name in ("01_toy", "01_two"):
        (folder / f"{name}.py").write_text("")
    with pytest.raises(ValueError, match=r"'01_t' matches several notebooks \(01_toy, 01_two\)"):
        select(["01_t"], folder)


def test_typo_in_profile_is_named():
    with pytest.raises(ValueError, match="unknown profile 'smok'.*Did you mean 'smoke'"):
        execute(NOTEBOOKS[0], "smok", "out", "res")


def test_misspelt_parameter_is_named_before_work(tmp_path):
    with pytest.raises(ValueError, match="has no parameter 'sede'.*Did you mean 'seeds'"):
        execute(NOTEBOOKS[0], "smoke", tmp_path, tmp_path, build_dir=tmp_path / "b",
                parameters={"sede": 3}, progress=False)
    assert not list(tmp_path.glob("*.png"))


@pytest.mark.parametrize("stem, parameters, message", [
    ("05_online_transfer", {"methods": ["me_trop"]}, r"methods \['me_trop'\]: this notebook runs"),
    ("06_long_horizon", {"scales": [5, -1]}, r"one positive scale, got .*scales=\[5.0, -1.0\]"),
])
def test_a_bad_notebook_value_is_named_before_any_run(stem, parameters, message, tmp_path):
    source = next(p for p in NOTEBOOKS if p.stem == stem)
    with pytest.raises(NotebookFailed, match=message):
        execute(source, "smoke", tmp_path / "fig", tmp_path / "res", build_dir=tmp_path / "b",
                parameters=parameters, progress=False)
    assert not (tmp_path / "res").exists(), "no run may start before the parameters are checked"


def test_every_notebook_declares_the_same_annotated_parameters():
    """``profile: str``, ``seeds: list[int] | None``, ``out_dir``, ``results_dir`` everywhere,
    annotated (the cell tagged parameters, read by the same parser check_parameters uses)."""
    import ast

    import jupytext

    for source in NOTEBOOKS:
        cell = next(c for c in jupytext.read(source).cells if "parameters" in c.metadata.get(
            "tags", []))
        body = ast.parse(cell.source).body
        assert all(isinstance(node, ast.AnnAssign) for node in body), source.name
        names = {node.target.id: ast.unparse(node.annotation) for node in body}
        assert names["profile"] == "str" and names["seeds"] == "list[int] | None", source.name
        assert names["out_dir"] == names["results_dir"] == "str | None", source.name
        assert "seed" not in names, f"{source.name}: use seeds (a list), not seed"


def test_a_smoke_run_by_hand_writes_only_git_ignored_folders():
    """Without out_dir/results_dir, smoke writes under notebooks/_build/smoke (git-ignored), quick
    and paper into the committed ../figures and ../results; every notebook resolves them so."""
    import jupytext

    assert notebook_dirs("smoke") == ("_build/smoke/figures", "_build/smoke/results")
    assert notebook_dirs("quick") == notebook_dirs("paper") == ("../figures", "../results")
    assert notebook_dirs("smoke", "/a", "/b") == ("/a", "/b")
    if shutil.which("git") and (REPO / ".git").exists():
        for sub in notebook_dirs("smoke"):
            probe = f"notebooks/{sub}/x.png"
            ignored = subprocess.run(["git", "check-ignore", "-q", probe], cwd=REPO)
            assert ignored.returncode == 0, f"{probe} is not git-ignored"
    for source in NOTEBOOKS:
        cells = jupytext.read(source).cells
        first = next(i for i, c in enumerate(cells) if "parameters" in c.metadata.get("tags", []))
        code = next(c.source for c in cells[first + 1:] if c.cell_type == "code")
        assert "out_dir, results_dir = notebook_dirs(profile, out_dir, results_dir)" in code, \
            source.name


def test_failing_cell_is_named(tmp_path):
    src = tmp_path / "00_broken.py"
    src.write_text(
        "# %% tags=[\"parameters\"]\nprofile = 'smoke'\nout_dir = '.'\nresults_dir = '.'\n\n"
        "# %%\nx = 1\n\n# %%\nraise ValueError('the answer is not 42')\n"
    )
    with pytest.raises(NotebookFailed, match=r"00_broken.py failed in cell .*the answer is not 42"):
        execute(src, "smoke", tmp_path, tmp_path, build_dir=tmp_path / "b", progress=False)

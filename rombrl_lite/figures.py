"""The notebook -> figure pipeline: jupytext source -> .ipynb -> papermill execution.

The sources are ``notebooks/NN_topic.py`` (jupytext py:percent). Each is converted to an
``.ipynb`` with the ``python3`` kernel in a build folder of its own (a fresh temporary folder per
``rombrl-lite figures``, so two at once never share one) and executed there by papermill with
the injected parameters ``profile``, ``out_dir`` (where figures go) and ``results_dir`` (where
cached runs live). The ``.py`` is always the source, so a stale ``.ipynb`` cannot win. The kernel
talks over Unix sockets, and a kernel that goes idle without replying is an error naming the
cell, not a wait for ever (:mod:`rombrl_lite.kernel`).

``rombrl-lite figures`` (:func:`regenerate_figures`) writes where the profile's defaults say
(:func:`output_dirs`: smoke into the git-ignored ``notebooks/_build/smoke/``, never the committed
folders) unless told otherwise, refuses an unwritable folder before any cell runs, and lets each
notebook write its figures and tables into a staging folder of the build folder: they are moved
into place together, with its pair, only once it has succeeded (:func:`put_in_place`), so a
failed, killed or interrupted notebook leaves its old set as it was.

Each ``.py`` has a committed pair ``notebooks/NN_topic.ipynb``, executed at ``quick`` with its
outputs: a successful ``rombrl-lite figures --profile quick`` writes it back (:func:`write_pair`:
without papermill's injected-parameters cell, per-cell metadata and time stamps, so diffs stay
clean). Smoke and paper runs never write into ``notebooks/``. In Jupyter, jupytext keeps the
pair in sync (``formats = "ipynb,py:percent"``, README "Jupyter").

The notebooks come with a clone of the repository, not with the installed package: from a
non-editable install, :func:`notebook_folder` looks in ``./notebooks`` and otherwise raises
:class:`NotebooksMissing`.
"""

from __future__ import annotations

import difflib
import hashlib
import logging
import os
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from .profiles import check_profile, check_seeds
from .results import write_temporary

REPO = Path(__file__).resolve().parent.parent
NOTEBOOKS = REPO / "notebooks"
#: Where a profile's notebooks write when run without ``out_dir``/``results_dir``, relative to
#: the notebook folder: quick and paper the committed folders, smoke a git-ignored one.
DEFAULT_DIRS = {"smoke": ("_build/smoke/figures", "_build/smoke/results"),
                "quick": ("../figures", "../results"), "paper": ("../figures", "../results")}
#: The profile whose executed notebooks are committed next to their sources.
PAIRED_PROFILE = "quick"


class NotebookFailed(RuntimeError):
    """A notebook raised: the message names the notebook, the cell and the error."""


class NotebooksMissing(RuntimeError):
    """The notebooks are not here: the package was installed without a clone of the repository."""


class NotebookHung(NotebookFailed):
    """The kernel went idle without the reply of a cell (:class:`rombrl_lite.kernel.KernelHung`):
    a message lost between kernel and client, not a fault of the notebook."""


class FiguresInterrupted(KeyboardInterrupt):
    """Ctrl-C during :func:`regenerate_figures`: the message names the stopped notebook and what
    was kept."""


@dataclass
class NotebookRun:
    name: str
    executed: Path
    seconds: float


def notebook_dirs(profile: str, out_dir: str | None = None,
                  results_dir: str | None = None) -> tuple[str, str]:
    """A notebook's ``out_dir`` and ``results_dir``: the given ones, else the profile's defaults
    (:data:`DEFAULT_DIRS`), so a smoke run by hand leaves nothing untracked in the repository."""
    figures, results = DEFAULT_DIRS[check_profile(profile)]
    return (figures if out_dir is None else out_dir,
            results if results_dir is None else results_dir)


def output_dirs(profile: str, figures_dir: str | Path | None = None,
                results_dir: str | Path | None = None,
                notebooks_dir: Path | None = None) -> tuple[Path, Path]:
    """The figures and results folders of a ``figures`` run, absolute: the given ones (relative
    to the current folder), else the profile's defaults relative to the notebook folder (those
    of :func:`notebook_dirs`, where a notebook run by hand writes)."""
    folder = notebook_folder() if notebooks_dir is None else Path(notebooks_dir)
    defaults = DEFAULT_DIRS[check_profile(profile)]
    figures, results = ((folder / default if given is None else Path(given)).resolve()
                        for given, default in zip((figures_dir, results_dir), defaults,
                                                  strict=True))
    return figures, results


def check_writable(folder: Path) -> None:
    """Raise an OSError naming ``folder`` unless a file can be created in it (made if missing)."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".rombrl-probe-"):
            pass
    except OSError as err:
        raise OSError(err.errno, err.strerror, str(folder)) from None


def notebook_folder() -> Path:
    """The folder of the notebook sources: the clone this package runs from (an editable
    install), else ``./notebooks`` when the current folder is a clone; else
    :class:`NotebooksMissing`, saying what to do."""
    for candidate in (NOTEBOOKS, Path.cwd() / "notebooks"):
        if any(candidate.glob("[0-9][0-9]_*.py")):
            return candidate
    raise NotebooksMissing(f"the notebooks are not installed with the package (neither "
                           f"{NOTEBOOKS} nor ./notebooks exists): run from a clone of the "
                           f"repository (git clone, pip install -e ., and run there)")


def list_notebooks(notebooks_dir: Path | None = None) -> list[Path]:
    """The jupytext sources ``NN_*.py`` in paper order."""
    folder = notebook_folder() if notebooks_dir is None else Path(notebooks_dir)
    return sorted(folder.glob("[0-9][0-9]_*.py"))


def select(only: list[str] | None, notebooks_dir: Path | None = None) -> list[Path]:
    """The notebooks named by ``only`` (all when ``only`` is None): a key is a number (``1``,
    ``01``), a full name, or the start of exactly one name (``01_toy``). An empty key, or one
    that matches several notebooks or none, is refused naming them."""
    every = list_notebooks(notebooks_dir)
    if only is None:
        return every
    names = [p.stem for p in every]
    if not only:
        raise ValueError(f"no notebook selected: name one or more of {', '.join(names)}")
    chosen: list[Path] = []
    for key in only:
        key = str(key).strip()
        if not key:
            raise ValueError(f"an empty notebook name selects nothing: name one of "
                             f"{', '.join(names)}")
        if key.isdigit():
            hits = [p for p in every if int(p.stem.split("_", 1)[0]) == int(key)]
        else:
            hits = [p for p in every if p.stem == key] or [
                p for p in every if p.stem.startswith(key)]
        if len(hits) > 1:
            raise ValueError(f"{key!r} matches several notebooks ({', '.join(p.stem for p in hits)}"
                             f"): name one by its number, e.g. {hits[0].stem.split('_')[0]}")
        if not hits:
            hint = difflib.get_close_matches(key, names, n=1)
            maybe = f" Did you mean {hint[0]!r}?" if hint else ""
            raise ValueError(f"no notebook matches {key!r}; have {', '.join(names)}.{maybe}")
        chosen += [p for p in hits if p not in chosen]
    return chosen


def to_ipynb(source: Path, build_dir: Path) -> Path:
    """Convert a jupytext py:percent file to ``build_dir/<stem>.ipynb`` with kernel ``python3``."""
    import jupytext

    nb = jupytext.read(source)
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3",
                                 "language": "python"}
    build_dir.mkdir(parents=True, exist_ok=True)
    target = build_dir / f"{source.stem}.ipynb"
    jupytext.write(nb, target, fmt="ipynb")
    return target


def declared_parameters(ipynb: Path) -> list[str]:
    """The names the cell tagged ``parameters`` assigns, annotated or not (``seeds: list[int] |
    None = None``; papermill's own inspection skips annotations with ``|``)."""
    import ast

    import nbformat

    nb = nbformat.read(str(ipynb), as_version=4)
    names: list[str] = []
    for cell in nb.cells:
        if cell.cell_type == "code" and "parameters" in cell.get("metadata", {}).get("tags", []):
            for node in ast.parse(cell.source).body:
                targets = node.targets if isinstance(node, ast.Assign) else (
                    [node.target] if isinstance(node, ast.AnnAssign) else [])
                names += [t.id for t in targets if isinstance(t, ast.Name)]
    return names


def check_parameters(ipynb: Path, params: dict) -> None:
    """Raise ValueError for a parameter the notebook's ``parameters`` cell does not declare.

    Papermill would inject a misspelt name as a new variable and silently run the defaults."""
    declared = declared_parameters(ipynb)
    if not declared:
        raise ValueError(f"{Path(ipynb).stem}: no cell tagged 'parameters' to inject into")
    for name in params:
        if name not in declared:
            hint = difflib.get_close_matches(name, declared, n=1)
            maybe = f" Did you mean {hint[0]!r}?" if hint else ""
            raise ValueError(f"{Path(ipynb).stem} has no parameter {name!r}; it declares "
                             f"{', '.join(declared)}.{maybe}")


class _KnownParameters(logging.Filter):
    """Drops papermill's "Passed unknown parameter" warning for parameters the notebook does
    declare (papermill's own inspection misses annotations such as ``str | None``;
    :func:`check_parameters` has refused the really unknown ones)."""

    def __init__(self, declared: list[str]) -> None:
        super().__init__()
        self.declared = set(declared)

    def filter(self, record: logging.LogRecord) -> bool:
        text = record.getMessage()
        prefix = "Passed unknown parameter: "
        return not (text.startswith(prefix) and text[len(prefix):].strip() in self.declared)


#: matplotlib's backend in the notebooks' kernels (matplotlib-inline, which ipykernel installs).
INLINE_BACKEND = "module://matplotlib_inline.backend_inline"


def execute(
    source: Path,
    profile: str,
    out_dir: Path,
    results_dir: Path,
    build_dir: Path | None = None,
    parameters: dict | None = None,
    progress: bool = True,
    hang_timeout: float | None = None,
) -> NotebookRun:
    """Execute one notebook at ``profile``; raise :class:`NotebookFailed` naming the bad cell, or
    the cell after which the kernel sat idle for ``hang_timeout`` seconds (default
    :data:`rombrl_lite.kernel.HANG_TIMEOUT`) without replying.

    ``build_dir`` (default: a fresh temporary folder) receives the converted and the executed
    notebook; the executed one is named in the error when a cell fails."""
    import papermill as pm
    from nbclient.exceptions import DeadKernelError

    from .kernel import ENGINE, HANG_TIMEOUT, KernelHung

    check_profile(profile)
    source = Path(source)
    build_dir = Path(tempfile.mkdtemp(prefix="rombrl-nb-")) if build_dir is None else build_dir
    params = {
        "profile": profile,
        "out_dir": str(Path(out_dir).resolve()),
        "results_dir": str(Path(results_dir).resolve()),
        **(parameters or {}),
    }
    ipynb = to_ipynb(source, build_dir)
    check_parameters(ipynb, params)
    executed = build_dir / f"{source.stem}.{profile}.ipynb"
    start = time.perf_counter()
    env_before = os.environ.get("MPLBACKEND")
    # the kernel's own inline backend: every plt.show() becomes an image output (the committed
    # pairs carry their figures), and nothing needs a display
    os.environ["MPLBACKEND"] = INLINE_BACKEND
    quiet = _KnownParameters(declared_parameters(ipynb))
    logging.getLogger("papermill").addFilter(quiet)
    try:
        pm.execute_notebook(
            str(ipynb),
            str(executed),
            parameters=params,
            kernel_name="python3",
            cwd=str(source.parent),
            progress_bar=progress,
            engine_name=ENGINE,
            hang_timeout=HANG_TIMEOUT if hang_timeout is None else hang_timeout,
        )
    except pm.PapermillExecutionError as err:
        raise NotebookFailed(
            f"notebook {source.name} failed in cell {err.cell_index} "
            f"(execution count {err.exec_count}): {err.ename}: {err.evalue}\n"
            f"executed copy with the traceback: {executed}"
        ) from None
    except KernelHung as err:
        raise NotebookHung(f"notebook {source.name} {err}\nexecuted copy: {executed}") from None
    except DeadKernelError as err:  # e.g. killed for memory: that notebook failed, not the tool
        raise NotebookFailed(f"notebook {source.name}: its kernel died ({err}; out of memory?)"
                             f"\nexecuted copy: {executed}") from None
    finally:
        logging.getLogger("papermill").removeFilter(quiet)
        if env_before is None:
            os.environ.pop("MPLBACKEND", None)
        else:
            os.environ["MPLBACKEND"] = env_before
    return NotebookRun(source.stem, executed, time.perf_counter() - start)


def write_pair(source: Path, executed: Path, target: Path | None = None,
               shown: dict[str, str] | None = None) -> Path:
    """Write ``executed`` (papermill's output) as the committed pair ``<source>.ipynb`` (or as
    ``target``): the source's cells with their outputs, without the injected-parameters cell,
    papermill's metadata and time stamps, with cell ids derived from the cells and execution
    counts 1, 2, ... (clean diffs). ``shown`` rewrites text in it (``{staging folder: figures
    folder}``: the paths a cell printed name where its files end up). Its mtime is the
    source's, so jupytext does not take the pair for newer than its source."""
    import jupytext

    nb = jupytext.read(executed, fmt="ipynb")
    nb.cells = [c for c in nb.cells
                if "injected-parameters" not in c.get("metadata", {}).get("tags", [])]
    seen: dict[str, int] = {}
    count = 0
    for cell in nb.cells:
        for key in ("papermill", "execution", "ExecuteTime"):
            cell.metadata.pop(key, None)
        if not cell.metadata.get("tags", True):
            del cell.metadata["tags"]  # papermill's empty lists
        if cell.cell_type == "code" and cell.get("execution_count") is not None:
            count += 1  # 1, 2, ... without the removed cell's number
            cell.execution_count = count
            for output in cell.get("outputs", []):
                if "execution_count" in output:
                    output["execution_count"] = count
        digest = hashlib.sha1(f"{cell.cell_type}\n{cell.source}".encode()).hexdigest()[:8]
        seen[digest] = seen.get(digest, 0) + 1
        cell["id"] = digest if seen[digest] == 1 else f"{digest}-{seen[digest]}"
    nb.metadata = {k: v for k, v in nb.metadata.items() if k in ("kernelspec", "jupytext")}
    target = Path(source).with_suffix(".ipynb") if target is None else Path(target)
    text = jupytext.writes(nb, fmt="ipynb")
    for old, new in (shown or {}).items():
        text = text.replace(old, new)
    tmp = write_temporary(target, text.encode())
    stat = Path(source).stat()
    os.utime(tmp, ns=(stat.st_atime_ns, stat.st_mtime_ns))
    tmp.replace(target)
    return target


def put_in_place(files: dict[Path, Path]) -> None:
    """Copy each file (a value) to its target (its key), as one set: every file is first copied
    next to its target (:func:`rombrl_lite.results.write_temporary`, with the file's times: the
    build folder may be on another disk), then all are renamed into place (``os.replace``,
    atomic per file)."""
    ready: list[tuple[Path, Path]] = []
    try:
        for target, path in files.items():
            target.parent.mkdir(parents=True, exist_ok=True)
            tmp = write_temporary(target, path.read_bytes())
            ready.append((tmp, target))
            stat = path.stat()
            os.utime(tmp, ns=(stat.st_atime_ns, stat.st_mtime_ns))
    except BaseException:
        for tmp, _ in ready:
            tmp.unlink(missing_ok=True)
        raise
    for tmp, target in ready:
        os.replace(tmp, target)


def _execute_once_more_if_hung(source: Path, profile: str, staging: Path, results_dir: Path,
                               build: Path, parameters, progress: bool, hang_timeout):
    """:func:`execute` into an empty ``staging`` folder; a notebook whose kernel hung (a lost
    message, seen about once in a few quick passes of notebook 02) is run once more from the
    start: its finished runs are cached, so the second pass re-uses them."""
    for attempt in (1, 2):
        shutil.rmtree(staging, ignore_errors=True)  # only this execution's files are published
        try:
            return execute(source, profile, staging, results_dir, build_dir=build,
                           parameters=parameters, progress=progress, hang_timeout=hang_timeout)
        except NotebookHung as err:
            if attempt == 2:
                raise NotebookHung(str(err).replace(" hung in cell", " hung twice, the second "
                                                    "time in cell", 1)) from None
            print(f"[figures] {err.args[0].splitlines()[0]}; running it once more", flush=True)
    return None  # not reached: the second attempt returns or raises


def regenerate_figures(
    profile: str = "quick",
    only: list[str] | None = None,
    figures_dir: str | Path | None = None,
    results_dir: str | Path | None = None,
    progress: bool = True,
    notebooks_dir: Path | None = None,
    build_dir: Path | None = None,
    seeds: list[int] | None = None,
    hang_timeout: float | None = None,
) -> list[NotebookRun]:
    """Run every (or the ``only``) notebook at ``profile``; figures go to ``figures_dir``.

    ``figures_dir`` and ``results_dir`` default to the profile's folders (:func:`output_dirs`:
    quick and paper the committed ``figures/`` and ``results/``, smoke the git-ignored
    ``notebooks/_build/smoke/``); they, and at ``quick`` the notebook folder, must be writable
    before any notebook starts. ``seeds`` (default: each notebook's own, by profile) is passed to
    every notebook's ``seeds`` parameter, e.g. ``[0]`` for a one-seed pass at ``quick``.

    The converted and executed notebooks go to ``build_dir``, by default a temporary folder of
    this call's own (two calls at once never share one), removed when every notebook succeeded
    (the returned runs' ``executed`` copies with it) or Ctrl-C stopped the run
    (:class:`FiguresInterrupted`), and kept, named in the error, when a notebook failed. Each
    notebook writes its figures and tables into ``<build>/<name>.figures``; once it has
    succeeded they go into ``figures_dir`` together, with its pair next to its source at
    ``quick`` (:func:`write_pair`, :func:`put_in_place`). ``hang_timeout``: :func:`execute`'s."""
    check_profile(profile)
    paired = profile == PAIRED_PROFILE
    parameters = None
    if seeds is not None:
        parameters = {"seeds": check_seeds(seeds)}
        if paired:
            print(f"[figures] seeds {parameters['seeds']} for every notebook: the figures and the "
                  f"paired notebooks written show these seeds only", flush=True)
    sources = select(only, notebooks_dir)  # validate the whole selection before any work starts
    figures_dir, results_dir = output_dirs(profile, figures_dir, results_dir, sources[0].parent)
    for folder in (figures_dir, results_dir, *([sources[0].parent] if paired else [])):
        check_writable(folder)
    own_build = build_dir is None
    build = Path(tempfile.mkdtemp(prefix=f"rombrl-figures-{profile}-")) if own_build else \
        Path(build_dir)
    print(f"[figures] building in {build}", flush=True)
    print(f"[figures] figures into {figures_dir}, cached runs in {results_dir}", flush=True)
    runs, failures = [], []
    for source in sources:  # a failing notebook does not stop the others
        print(f"[figures] {source.name} at profile {profile!r} ...", flush=True)
        staging = build / f"{source.stem}.figures"
        try:
            run = _execute_once_more_if_hung(source, profile, staging, results_dir, build,
                                             parameters, progress, hang_timeout)
            files = {figures_dir / p.relative_to(staging): p for p in sorted(staging.rglob("*"))
                     if p.is_file() and not p.name.startswith(".")}
            if paired:
                files[source.with_suffix(".ipynb")] = write_pair(
                    source, run.executed, build / f"{source.stem}.pair.ipynb",
                    shown={str(staging): str(figures_dir)})
            put_in_place(files)
        except NotebookFailed as err:
            print(f"[figures] FAILED: {err}", flush=True)
            failures.append(str(err))
            continue
        except KeyboardInterrupt:
            if own_build and not failures:  # a failed notebook's executed copy is named above
                shutil.rmtree(build, ignore_errors=True)
            done = ", ".join(r.name for r in runs) or "none"
            raise FiguresInterrupted(
                f"interrupted in {source.name}: its figures{' and pair' if paired else ''} are "
                f"as before; notebooks finished and written before it: {done}; runs cached in "
                f"{results_dir} are kept") from None
        print(f"[figures] {source.name} done in {run.seconds:.0f} s ({len(files)} files "
              f"written)", flush=True)
        runs.append(run)
    if failures:
        raise NotebookFailed(f"{len(failures)} notebook(s) failed:\n" + "\n".join(failures))
    if own_build:
        shutil.rmtree(build, ignore_errors=True)
    return runs

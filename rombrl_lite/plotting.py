"""Figure helpers shared by the notebooks: saving, mean ± std curves, reference overlays."""

from __future__ import annotations

import csv
import io
from importlib import resources
from pathlib import Path

import numpy as np

from .checks import as_float

REFERENCE_NOTE = "authors' curves: rllab envs on MuJoCo 1.31 (compare shape and ordering only)"

#: Our task names -> the task names of reference_curves.csv where they differ.
REFERENCE_TASK = {"diff_drive": "goal_switching", "diff_drive_switched": "goal_switching"}


def save_figure(fig, name: str, out_dir: str | Path, formats=("png", "pdf"), dpi: int = 130):
    """Write ``fig`` as ``out_dir/name.png`` and ``.pdf`` and return the paths; each file is
    written atomically, through a fresh temporary that follows no link
    (:func:`rombrl_lite.results.atomic_write_bytes`)."""
    from .results import atomic_write_bytes

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for ext in formats:
        path = out / f"{name}.{ext}"
        # no creation date in PDFs: the same figure gives the same bytes (clean git diffs)
        meta = {"CreationDate": None} if ext == "pdf" else None
        image = io.BytesIO()
        fig.savefig(image, format=ext, dpi=dpi, bbox_inches="tight", metadata=meta)
        atomic_write_bytes(path, image.getvalue())
        paths.append(path)
    return paths


def mean_std_curve(ax, x, runs, label: str, color=None, alpha: float = 0.2, ddof: int = 1,
                   **line):
    """Plot the mean of ``runs`` (seeds x points) against ``x`` with a ±1 std band (``alpha``
    0: no band); ``ddof``: the std's delta degrees of freedom (1, the package's one convention:
    the sample std over seeds, as :func:`rombrl_lite.analysis.seed_std`, and no band for a
    single seed); ``line``: more matplotlib line properties (ls, lw, marker, ...)."""
    runs = np.asarray(runs, dtype=float)
    if runs.ndim == 1:
        runs = runs[None]
    mean = runs.mean(0)
    std = runs.std(0, ddof=ddof) if runs.shape[0] > ddof else None
    (handle,) = ax.plot(x, mean, label=label, color=color, **line)
    if alpha > 0 and std is not None:
        ax.fill_between(x, mean - std, mean + std, color=handle.get_color(), alpha=alpha, lw=0)
    return handle


def reference_curves(figure: str | None = None, task: str | None = None) -> list[dict]:
    """Rows of the authors' curves (``rombrl_lite/data/reference_curves.csv``), optionally filtered.

    Provenance: read off the authors' 2019 result plots (mean of 3 seeds, ±3 % of axis) on the
    rllab centre-of-mass envs with MuJoCo 1.31; see the header lines of the CSV file.
    """
    text = resources.files("rombrl_lite.data").joinpath("reference_curves.csv").read_text()
    lines = [ln for ln in text.splitlines() if ln and not ln.startswith("#")]
    rows = []
    for row in csv.DictReader(lines):
        if figure is not None and row["figure"] != figure:
            continue
        if task is not None and row["task"] != task:
            continue
        row["T"] = int(row["T"])
        row["real_steps"] = float(row["real_steps"])
        row["return"] = float(row["return"])
        rows.append(row)
    return rows


def reference_points(figure: str, task: str) -> dict[str, list[tuple[float, float]]]:
    """The authors' curves of one figure and task: method -> [(real_steps, return)], sorted by
    real steps (one read of the CSV for all methods)."""
    out: dict[str, list[tuple[float, float]]] = {}
    for row in reference_curves(figure=figure, task=task):
        out.setdefault(row["method"], []).append((row["real_steps"], row["return"]))
    return {m: sorted(points) for m, points in out.items()}


def plot_run(folder: str | Path) -> Path:
    """Draw one run's learning curve into ``folder/curve.png``: :func:`runs_figure` of the one
    folder (the authors' axis, ``train_transitions``, with their curve of the same task and
    method overlaid), the same figure as ``rombrl-lite plot FOLDER``."""
    import matplotlib.pyplot as plt

    fig, _ = runs_figure([folder])
    path = save_figure(fig, "curve", Path(folder), formats=("png",))[0]
    plt.close(fig)
    return path


# ---------------------------------------------------------------------------------------------
# method styles and panels shared by the notebooks' figures
# ---------------------------------------------------------------------------------------------
#: Display names of the methods' base names (without ``online_`` or ``_x5``).
BASE_LABEL = {"bnn_lstm": "BNN+LSTM", "bnn_mlp": "BNN+MLP", "me_trpo": "ME-TRPO",
              "trpo": "TRPO", "ppo": "PPO"}
#: One colour per base method, ours and the authors' alike.
BASE_COLOR = {"bnn_lstm": "tab:blue", "bnn_mlp": "tab:orange", "me_trpo": "tab:green",
              "trpo": "tab:red", "ppo": "tab:purple"}
#: One marker per base method for the authors' sparse points.
BASE_MARKER = {"bnn_lstm": "o", "bnn_mlp": "s", "me_trpo": "^", "trpo": "v", "ppo": "D"}


def split_method(key: str) -> tuple[str, bool, int]:
    """``online_bnn_mlp_x5`` -> ("bnn_mlp", True, 5); also the authors' names, where a
    ``_50k``/``_10k`` suffix names their samples per TRPO iteration (50k = 5x, 10k = 1x)."""
    online = key.startswith("online_")
    base = key.removeprefix("online_")
    times = 1
    if "_x" in base:
        base, _, t = base.rpartition("_x")
        times = int(t)
    elif base.endswith("k") and base.rsplit("_", 1)[-1][:-1].isdigit():
        base, _, k = base.rpartition("_")
        times = 5 if k == "50k" else 1
    return base, online, times


def method_label(key: str, who: str = "ours") -> str:
    """'online BNN+MLP, 5x samples (ours)'."""
    base, online, times = split_method(key)
    text = f"{'online ' if online else ''}{BASE_LABEL.get(base, base)}"
    return text + (f", {times}x samples" if times != 1 else "") + f" ({who})"


def method_style(key: str) -> dict:
    """Colour by base method; solid for online (and model-free), dashed for offline; a
    thinner line for the 5x-samples ablation."""
    base, online, times = split_method(key)
    offline_mb = not online and base not in ("trpo", "ppo")
    return {"color": BASE_COLOR.get(base, "k"), "ls": "--" if offline_mb else "-",
            "lw": 1.2 if times != 1 else 1.8}


def draw_reference(ax, figure: str, task: str, only: set[str] | None = None,
                   xmax: float | None = None) -> None:
    """The authors' points of one figure and task: dotted, a marker per base method, in the
    method's colour, filled for the online variants and open for the others (``only``: the
    authors' method names to draw; ``xmax``: leave out their points beyond it, e.g. past our
    budget, so the axis stays at our range)."""
    for name, points in reference_points(figure, task).items():
        if only is not None and name not in only:
            continue
        points = [p for p in points if xmax is None or p[0] <= xmax]
        if not points:
            continue
        base, online, _ = split_method(name)
        x, y = np.array(points).T
        color = BASE_COLOR.get(base, "k")
        ax.plot(x, y, ls=":" if len(points) > 1 else "", lw=1.2, ms=6,
                mfc=color if online else "white", marker=BASE_MARKER.get(base, "x"), color=color,
                label=method_label(name, "authors"))


def style_key(bases, authors: bool = True, offline: bool = True) -> list:
    """Legend handles that say the figures' code once, instead of one entry per curve: a colour
    per base method (``bases``), solid = online (ours), dashed = offline (ours), and the
    authors' points (dotted, filled marker = online, open = offline)."""
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color=BASE_COLOR.get(b, "k"), lw=2.5, label=BASE_LABEL.get(b, b))
               for b in bases]
    handles.append(Line2D([], [], color="0.3", lw=1.8, label="online (ours)"))
    if offline:
        handles.append(Line2D([], [], color="0.3", lw=1.8, ls="--", label="offline (ours)"))
    if authors:
        handles.append(Line2D([], [], color="0.3", ls=":", marker="o", ms=6,
                              label="online (authors)"))
        if offline:
            handles.append(Line2D([], [], color="0.3", ls=":", marker="o", ms=6, mfc="white",
                                  label="offline (authors)"))
    return handles


def panels(n: int, width: float = 5.6, height: float = 3.8, ncols: int = 2):
    """A grid of n axes (unused cells hidden) for one panel per task."""
    import matplotlib.pyplot as plt

    ncols = min(n, ncols)
    nrows = -(-n // ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(width * ncols, height * nrows + 0.8),
                             squeeze=False)
    for ax in axes.flat[n:]:
        ax.set_visible(False)
    return fig, list(axes.flat[:n])


def legend_below(fig, axes, title: str | None = None, ncol: int = 3) -> None:
    """One legend for all panels, below them (duplicate labels merged), 9 pt."""
    entries: dict = {}
    for ax in axes:
        for handle, text in zip(*ax.get_legend_handles_labels(), strict=True):
            entries.setdefault(text, handle)
    fig.legend(list(entries.values()), list(entries), loc="upper center", fontsize=9,
               bbox_to_anchor=(0.5, 0.0), ncol=ncol, frameon=False, title=title,
               title_fontsize=9)


def _finite_range(arrays) -> tuple[float, float] | None:
    """(min, max) of the finite values of all ``arrays``; None when there is none."""
    pts = np.concatenate([np.asarray(v, dtype=float).ravel() for v in arrays])
    pts = pts[np.isfinite(pts)]
    return (float(pts.min()), float(pts.max())) if pts.size else None


def robust_ylim(ax, values, extra=(), pad: float = 0.15) -> float | None:
    """y-limits that show the curves, not one outlying first iteration: the range of every
    value of ``values`` (curves) but each curve's first point, and of ``extra`` (e.g. the
    authors' points), padded. Returns the lowest value of ``values`` left below the axis (for
    a note on the figure), None when nothing is cut."""
    found = _finite_range([np.asarray(v, dtype=float)[1:] for v in values] + list(extra))
    if not found:
        return None
    lo, hi = found
    span = max(hi - lo, 1e-9)
    ax.set_ylim(lo - pad * span, hi + pad * span)
    lowest = _finite_range([np.asarray(v, dtype=float) for v in values])
    return lowest[0] if lowest and lowest[0] < lo - pad * span else None


def floor_ylim(ax, values, pad: float = 0.5) -> bool:
    """Raise the bottom of the y axis to ``pad`` x the range of ``values`` below their minimum
    when other curves reach further down (e.g. model-free runs starting far below the
    model-based ones); the top stays. Returns whether the axis was cut."""
    found = _finite_range(values)
    if not found:
        return False
    lo, hi = found
    bottom = lo - pad * (hi - lo)
    if ax.get_ylim()[0] >= bottom:
        return False
    ax.set_ylim(bottom=bottom)
    return True


#: The figures of reference_curves.csv whose methods are named as ours (the ablation's are not).
REFERENCE_FIGURES = ("forward", "model_free", "transfer")


def plot_runs(folders: list[str | Path], out: str | Path | None = None) -> Path:
    """Learning curves of run folders into one PNG (``rombrl-lite plot``); returns its path.

    The figure is :func:`runs_figure`'s. Only ``out`` is written (default
    ``./<task>_<method>.png``): the folders may be read-only. Raises BadRunFolder for a folder
    that is not a run's, ValueError for an ``out`` that is not a .png file (before drawing).
    """
    import matplotlib.pyplot as plt

    if out is not None and Path(out).suffix.lower() != ".png":
        raise ValueError(f"--out must name a .png file, got {str(out)!r}")
    fig, name = runs_figure(folders)
    path = Path(out) if out is not None else Path(name)
    saved = save_figure(fig, path.stem, path.parent, formats=("png",))[0]
    plt.close(fig)
    return saved


def runs_figure(folders: list[str | Path]):
    """(figure, default file name) of run folders' learning curves.

    Folders of the same task, method, profile and experiment are seeds of one curve: mean ± std
    over the seeds (one seed: its curve, the band its evaluation episodes' std). A run counts
    once: a folder given twice (under any name) or two folders of one seed of one curve are
    refused (BadRunFolder). The x-axis is ``train_transitions``, the authors' axis, so their
    curves of the same task and method (reference_curves.csv) are overlaid dashed. Reads only
    config.json and metrics.csv.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    from .results import BadRunFolder, check_metrics

    if not folders:
        raise ValueError("plot needs at least one run folder")
    groups: dict[tuple, list[tuple[dict, list[dict]]]] = {}
    given: dict[Path, str] = {}  # resolved folder -> the name it was given as
    seeds: dict[tuple, str] = {}  # (curve, seed) -> the folder given for it
    for name in map(str, folders):
        folder = Path(name)
        if not folder.is_dir():
            raise BadRunFolder(f"no such run folder: {folder}")
        real = folder.resolve()
        if real in given:
            raise BadRunFolder(f"run folder {name} is given twice (as {given[real]!r} too): a run "
                               f"counts once")
        given[real] = name
        cfg = _plotted_config(folder)
        rows = check_metrics(folder / "metrics.csv")
        method = cfg["method"]
        if cfg.get("samples_multiplier", 1) != 1:
            method = f"{method}_x{cfg['samples_multiplier']}"
        key = (cfg["task"], method, cfg.get("profile", "?"), cfg.get("experiment", "?"))
        if (key, cfg["seed"]) in seeds:
            raise BadRunFolder(f"run folders {seeds[key, cfg['seed']]} and {name} are both seed "
                               f"{cfg['seed']} of {key[0]}/{key[1]} ({key[3]}): a run counts "
                               f"once; leave one out")
        seeds[key, cfg["seed"]] = name
        groups.setdefault(key, []).append((cfg, rows))
    tasks = list(dict.fromkeys(k[0] for k in groups))
    methods = list(dict.fromkeys(k[1] for k in groups))
    experiments = {k[3] for k in groups}

    fig, ax = plt.subplots(figsize=(6, 3.8))
    for (task, method, _profile, experiment), runs in groups.items():
        n = min(len(rows) for _, rows in runs)
        x = np.mean([[r["train_transitions"] for r in rows[:n]] for _, rows in runs], axis=0)
        returns = [[r["eval_return_mean"] for r in rows[:n]] for _, rows in runs]
        seeds = sorted(cfg.get("seed") for cfg, _ in runs)
        name = f"{method} [{experiment}]" if len(experiments) > 1 else method
        name = f"{task} / {name}" if len(tasks) > 1 else name
        if len(runs) > 1:
            mean_std_curve(ax, x, returns, f"{name}, mean ± std over seeds {seeds}")
        else:
            std = np.array([as_float(r.get("eval_return_std")) for r in runs[0][1][:n]])
            y = np.asarray(returns[0], dtype=float)
            (line,) = ax.plot(x, y, marker="o", label=f"{name}, seed {seeds[0]} (band: std "
                                                       f"over evaluation episodes)")
            ax.fill_between(x, y - std, y + std, color=line.get_color(), alpha=0.2, lw=0)
    overlaid = False
    for task in tasks:
        ref_task = REFERENCE_TASK.get(task, task)
        for figure in REFERENCE_FIGURES:
            for method, points in reference_points(figure, ref_task).items():
                if method in methods:
                    xs, ys = zip(*points, strict=True)
                    ax.plot(xs, ys, "k--", marker="x", lw=1,
                            label=f"authors' {method} ({ref_task}, {figure} figure)")
                    overlaid = True
    ax.set(xlabel="real training transitions (our train_transitions column; the authors' x-axis)",
           ylabel="evaluation return",
           title=f"{', '.join(tasks)} ({', '.join(sorted({k[2] for k in groups}))} profile)")
    if overlaid:
        ax.text(0.01, 0.01, REFERENCE_NOTE, transform=ax.transAxes, fontsize=6, va="bottom")
    ax.legend(fontsize=7)
    return fig, f"{'+'.join(tasks)}_{'+'.join(methods)}.png"


def _plotted_config(folder: Path) -> dict:
    """A run folder's config, checked where the plot builds names from it: a known task and
    method, an int seed and samples multiplier (so a crafted config.json names no path)."""
    from .checks import check_choice, check_int
    from .config import METHODS
    from .envs import TASKS
    from .results import BadRunFolder, read_config

    cfg = read_config(folder)["config"]
    try:
        check_choice("task", cfg.get("task"), TASKS)
        check_choice("method", cfg.get("method"), METHODS)
        check_int("samples_multiplier", cfg.get("samples_multiplier", 1))
        check_int("seed", cfg.get("seed"), low=0)
    except ValueError as err:
        raise BadRunFolder(f"{folder / 'config.json'}: {err}") from None
    return cfg



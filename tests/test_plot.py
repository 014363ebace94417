"""``rombrl-lite plot``: one curve per task and method, mean ± std over its seeds, against
``train_transitions`` with the authors' curve of the same task and method overlaid."""

import json
import re
import subprocess
import sys

import numpy as np
import pytest

from rombrl_lite.config import ExperimentConfig
from rombrl_lite.experiment import check_config
from rombrl_lite.plotting import plot_runs, reference_points, runs_figure
from rombrl_lite.results import write_csv


def _run_folder(root, seed, returns, task="hopper", method="bnn_lstm"):
    """A finished run's files as a run writes them (config.json, metrics.csv, DONE)."""
    cfg = ExperimentConfig(task, method, profile="quick", seed=seed, experiment="forward-quick")
    folder = cfg.run_dir(root)
    folder.mkdir(parents=True)
    (folder / "config.json").write_text(json.dumps(check_config(cfg)))
    write_csv(folder / "metrics.csv", [
        {"iteration": i, "train_transitions": 2000 * (i + 1), "real_steps": 3100 * (i + 1),
         "eval_return_mean": r, "eval_return_std": 1.0} for i, r in enumerate(returns)])
    (folder / "DONE").write_text("done\n")
    return folder


def test_seeds_are_averaged_and_the_authors_curve_is_overlaid(tmp_path):
    import matplotlib.pyplot as plt

    folders = [_run_folder(tmp_path, 0, [10, 20, 30]), _run_folder(tmp_path, 1, [20, 30, 40])]
    fig, name = runs_figure(folders)
    ax = fig.axes[0]
    ours = next(line for line in ax.get_lines() if "mean ± std over seeds [0, 1]" in
                line.get_label())
    assert list(ours.get_xdata()) == [2000, 4000, 6000]
    assert np.allclose(ours.get_ydata(), [15, 25, 35])
    assert len(ax.collections) == 1  # the ±1 std band, the sample std over seeds (ddof = 1)
    band = ax.collections[0].get_paths()[0].vertices
    half = np.std([10, 20], ddof=1)  # 7.07: each point's two seeds differ by 10
    assert np.isclose(band[:, 1].max(), 35 + half) and np.isclose(band[:, 1].min(), 15 - half)
    authors = next(line for line in ax.get_lines() if line.get_label().startswith("authors'"))
    expected = reference_points("forward", "hopper")["bnn_lstm"]
    assert list(authors.get_xdata()) == [x for x, _ in expected]
    assert authors.get_linestyle() == "--"
    assert "train_transitions" in ax.get_xlabel() and "authors' x-axis" in ax.get_xlabel()
    assert name == "hopper_bnn_lstm.png"
    plt.close(fig)


def test_the_command_writes_only_the_png(tmp_path):
    folders = [_run_folder(tmp_path / "results", s, [1, 2]) for s in (0, 1, 2)]
    before = sorted(p.name for f in folders for p in f.iterdir())
    result = subprocess.run([sys.executable, "-m", "rombrl_lite", "plot", *map(str, folders)],
                            cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    png = tmp_path / "hopper_bnn_lstm.png"
    assert result.stdout.strip() == str(png)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for f in folders for p in f.iterdir()) == before


def test_an_out_that_is_not_a_png_is_refused_before_drawing(tmp_path):
    folder = _run_folder(tmp_path, 0, [1, 2])
    with pytest.raises(ValueError, match="must name a .png file"):
        plot_runs([folder], tmp_path / "curve.svg")
    assert not list(tmp_path.glob("*.svg"))


def test_authors_online_and_offline_curves_differ_filled_and_open_markers():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import to_rgba

    from rombrl_lite.plotting import draw_reference

    fig, ax = plt.subplots()
    draw_reference(ax, "transfer", "goal_switching")
    faces = {line.get_label(): to_rgba(line.get_markerfacecolor()) for line in ax.get_lines()}
    colors = {line.get_label(): to_rgba(line.get_color()) for line in ax.get_lines()}
    plt.close(fig)
    assert len(faces) == 6, faces
    for label, face in faces.items():
        online = label.lower().startswith("online")
        assert (face == colors[label]) is online and (face == to_rgba("white")) is not online, \
            label


def test_floor_ylim_raises_the_bottom_only_when_other_curves_reach_below():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rombrl_lite.plotting import floor_ylim

    fig, ax = plt.subplots()
    ax.plot([0, 1], [-2000.0, 300.0])
    top = ax.get_ylim()[1]
    assert floor_ylim(ax, [np.array([0.0, 100.0])], pad=0.5)
    assert ax.get_ylim() == (-50.0, top)  # 0 - 0.5 x (100 - 0); the top is kept
    assert not floor_ylim(ax, [np.array([-3000.0, 100.0])])  # nothing reaches below: unchanged
    assert ax.get_ylim() == (-50.0, top)
    plt.close(fig)


def test_a_run_counts_once(tmp_path):
    """The same folder under two names (twice, ./, a link) or a copy of it (the same seed of
    the same curve) is refused, not averaged as two seeds."""
    from rombrl_lite.results import BadRunFolder

    folder = _run_folder(tmp_path, 0, [1, 2])
    (tmp_path / "link").symlink_to(folder)
    for other in (folder, f"{folder}/.", tmp_path / "link"):
        with pytest.raises(BadRunFolder, match="is given twice"):
            runs_figure([folder, other])
    copy = tmp_path / "copy"
    copy.mkdir()
    for f in folder.iterdir():
        (copy / f.name).write_bytes(f.read_bytes())
    with pytest.raises(BadRunFolder, match="are both seed 0 of hopper/bnn_lstm"):
        runs_figure([folder, copy])


@pytest.mark.parametrize(("field", "value", "message"), [
    ("task", "../../x", "unknown task '../../x'"),
    ("task", "{tmp}/x", "unknown task '{tmp}/x'"),
    ("method", "a/../../../b", "unknown method 'a/../../../b'"),
    ("samples_multiplier", "1/../../../c", "samples_multiplier must be a positive int"),
    ("seed", None, "seed must be a non-negative int"),
])
def test_a_crafted_config_names_no_path(tmp_path, monkeypatch, field, value, message):
    """The default output name comes from config.json: a value that is not a known task,
    method or int is refused naming the file, and nothing is written."""
    from rombrl_lite.results import BadRunFolder

    folder = _run_folder(tmp_path / "results", 0, [1, 2])
    doc = json.loads((folder / "config.json").read_text())
    doc["config"][field] = value if value is None else value.format(tmp=tmp_path)
    (folder / "config.json").write_text(json.dumps(doc))
    (tmp_path / "a" / "b").mkdir(parents=True)
    monkeypatch.chdir(tmp_path / "a" / "b")
    with pytest.raises(BadRunFolder, match=re.escape(f"config.json: {message}".format(
            tmp=tmp_path))):
        plot_runs([folder])
    assert not list(tmp_path.rglob("*.png"))


def test_a_runs_curve_png_is_the_plot_of_its_folder(tmp_path, monkeypatch):
    """``curve.png`` (drawn after every run) uses the same x-axis as ``rombrl-lite plot`` and the
    analysis, ``train_transitions``, not ``real_steps``."""
    import matplotlib.pyplot as plt

    from rombrl_lite import plotting

    folder = _run_folder(tmp_path, 0, [10, 20, 30])
    drawn = {}
    monkeypatch.setattr(plt, "close", lambda fig: drawn.setdefault("fig", fig))
    assert plotting.plot_run(folder) == folder / "curve.png"
    ours = drawn["fig"].axes[0].get_lines()[0]
    assert list(ours.get_xdata()) == [2000, 4000, 6000]  # train_transitions, not real_steps
    assert (folder / "curve.png").stat().st_size > 0

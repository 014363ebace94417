"""The reported numbers: known answers for curves, first reaches and the sample-complexity claim."""

import math

import numpy as np
import pytest

from rombrl_lite.analysis import (
    authors_first_reach,
    compare,
    curve,
    first_reach,
    largest_drop,
    ratio_text,
    sample_complexity,
    value_at,
    values_at,
)


def _runs(returns_per_seed, step=2000):
    return [[{"train_transitions": step * (i + 1), "real_steps": 3500 * (i + 1),
              "eval_return_mean": r} for i, r in enumerate(returns)] for returns in
            returns_per_seed]


def test_authors_first_reach_is_log_linear_with_before_and_beyond():
    points = [(1e4, 0.0), (1e6, 10.0)]
    steps, kind = authors_first_reach(points, 5.0)
    assert kind == "reached" and steps == pytest.approx(1e5)
    assert authors_first_reach(points, 20.0) == (1e6, "beyond")
    assert authors_first_reach(points, -1.0) == (1e4, "before")
    assert authors_first_reach([(1e6, 10.0), (1e4, 0.0)], 2.5)[0] == pytest.approx(10 ** 4.5)


def test_curve_value_at_and_first_reach():
    group = _runs([[1, 5, 9], [3, 5, 7]])
    x, y = curve(group)
    assert x.tolist() == [2000, 4000, 6000] and y.tolist() == [[1, 5, 9], [3, 5, 7]]
    assert value_at(group, 4000) == (5.0, 0.0, 4000.0)
    assert value_at(group, 5000)[0] == 8.0  # the first iteration at or beyond 5000
    mean, std, reached = value_at(group, 10_000)
    assert math.isnan(mean) and reached == 6000
    assert value_at(group, 4000, x="real_steps")[2] == 7000.0
    values, reached = values_at(group, 5000)
    assert values.tolist() == [9, 7] and reached == 6000  # per seed, at the first x >= 5000
    assert values_at(group, 10_000) == (None, 6000.0)
    assert first_reach(x, y.mean(0), 5.0) == 4000 and first_reach(x, y.mean(0), 99) is None


def test_sample_complexity_against_our_curves_and_the_authors_points():
    mb = {"a": curve(_runs([[0, 10, 8]])), "b": curve(_runs([[0, 4, 6]]))}
    x_mf = np.array([1e4, 1e5, 1e6])
    ours = sample_complexity(mb, {"trpo": (x_mf, np.array([[0.0, 5.0, 11.0]]))})
    assert (ours["R_star"], ours["best_mb"], ours["S_mb"]) == (10.0, "a", 4000.0)
    assert (ours["S_mf"], ours["kind"], ours["ratio"], ours["holds"]) == (1e6, "reached",
                                                                           250.0, True)
    never = sample_complexity(mb, {"ppo": (x_mf, np.array([[0.0, 1.0, 2.0]]))})
    assert (never["kind"], never["S_mf"], never["holds"]) == ("beyond", 1e6, True)
    authors = sample_complexity(mb, {"trpo": [(1e4, 0.0), (1e6, 20.0)]})
    assert authors["kind"] == "reached" and authors["S_mf"] == pytest.approx(1e5)
    assert authors["ratio"] == pytest.approx(25.0)
    early = sample_complexity(mb, {"ppo": [(1e4, 50.0)]})
    assert early["kind"] == "before" and early["holds"] is False
    assert ratio_text(25.0, "reached") == "= 25" and ratio_text(41.2, "beyond") == "≥ 41.2"
    assert sample_complexity(mb, {})["kind"] == "missing"


def test_compare_calls_a_difference_beyond_two_standard_errors():
    a, b = np.array([1.0, 2.0, 3.0]), np.array([5.0, 6.0, 7.0])
    diff, se, verdict = compare(a, b)
    assert diff == 4.0 and se == pytest.approx(math.sqrt(2 / 3))  # var 1 / 3 seeds, twice
    assert verdict == "ahead" and compare(b, a)[2] == "behind"
    assert compare(a, a + 1.0)[2] == "tie"  # 1 < 2 x 0.816
    diff, se, verdict = compare([1.0], [9.0])  # one seed: no standard error
    assert diff == 8.0 and math.isnan(se) and verdict == "tie"


def test_largest_drop_is_the_deepest_fall_below_the_running_best():
    y = np.array([[0.0, 5.0, 2.0, 6.0, 4.0],  # falls 3 (5 -> 2), then 2 (6 -> 4)
                  [1.0, 2.0, 3.0, 4.0, 5.0],  # never falls
                  [9.0, -1.0, 9.0, 9.0, 0.0]])
    assert largest_drop(y).tolist() == [3.0, 0.0, 10.0]
    assert largest_drop([3.0, 1.0]).tolist() == [2.0]

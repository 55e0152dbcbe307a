"""The order of a hole sequence: exact (Held-Karp) against every permutation, greedy beyond, refusals."""

import itertools
import math

import numpy as np
import pytest

from deburr.models.errors import ConfigError
from deburr.planning.sequence import best_order, route_time


def _brute(first, between, last):
    n = len(first)
    return min(route_time(p, first, between, last) for p in itertools.permutations(range(n)))


@pytest.mark.parametrize("n", [1, 2, 3, 5, 7])
def test_the_exact_order_is_the_best_permutation(n):
    rng = np.random.default_rng(n)
    for _ in range(5):
        first, last = rng.uniform(1, 10, n), rng.uniform(1, 10, n)
        between = rng.uniform(1, 10, (n, n))  # asymmetric, as a motion and its way back need not take as long
        if n > 2:
            between[rng.random((n, n)) < 0.3] = np.inf  # no motion known between some holes
        order, method = best_order(first, between, last)
        assert method == "exact" and sorted(order) == list(range(n))
        assert route_time(order, first, between, last) == pytest.approx(_brute(first, between, last))


def test_route_time_sums_the_legs():
    between = np.array([[0, 2.0, 9], [5, 0, 3], [1, 7, 0]])
    assert route_time([0, 1, 2], [1, 2, 3], between, [10, 20, 30]) == pytest.approx(1 + 2 + 3 + 30)
    assert route_time([], [1], np.zeros((1, 1)), [1]) == 0.0


def test_beyond_the_exact_size_the_order_is_nearest_neighbour():
    n = 10
    pts = np.arange(n, dtype=float)[::-1]  # holes on a line, hole 9 nearest to rest at 0
    between = np.abs(pts[:, None] - pts[None, :])
    first = last = np.abs(pts) + 0.5
    order, method = best_order(first, between, last, exact_max=8)
    assert method == "greedy"
    assert order == list(range(n - 1, -1, -1))  # from the nearest, along the line
    order2, method2 = best_order(first, between, last, exact_max=10)
    assert method2 == "exact"
    assert route_time(order2, first, between, last) <= route_time(order, first, between, last) + 1e-9


def test_no_finite_order_and_bad_input_are_refused():
    inf = math.inf
    with pytest.raises(ConfigError, match="no order"):
        best_order([1, 1, 1], np.full((3, 3), inf), [1, 1, 1])
    with pytest.raises(ConfigError, match="no order"):
        best_order([1, 1] * 5, np.full((10, 10), inf), [1, 1] * 5, exact_max=8)
    with pytest.raises(ConfigError, match="describe"):
        best_order([1, 2], np.zeros((3, 3)), [1, 2])
    with pytest.raises(ConfigError, match=">= 0"):
        best_order([1, float("nan")], np.zeros((2, 2)), [1, 1])

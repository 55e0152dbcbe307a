"""The order in which a sequence of holes is visited: the one of least total travel time.

The robot starts at rest, visits every hole once and comes back to rest. ``first[j]`` is the travel time [s] from rest
to hole ``j``, ``between[i, j]`` from hole ``i`` to hole ``j``, ``last[i]`` from hole ``i`` back to rest (``inf``
where no motion is known). The order minimising ``first[o_0] + sum between[o_k, o_k+1] + last[o_n-1]`` is found
exactly (Held-Karp dynamic programming over the subsets of holes, 2^n n^2 operations) up to ``EXACT_MAX`` holes,
and by the nearest-neighbour rule beyond (from rest, each time the nearest hole not yet visited).
"""

from __future__ import annotations

import math

import numpy as np

from deburr.models.errors import ConfigError

EXACT_MAX = 8  # holes up to which the order is exact (8: 256 subsets x 64 transitions)


def route_time(order, first, between, last) -> float:
    """Total travel time [s] of visiting the holes in ``order`` (from rest, back to rest)."""
    order = list(order)
    if not order:
        return 0.0
    t = float(first[order[0]]) + float(last[order[-1]])
    return t + sum(float(between[a, b]) for a, b in zip(order[:-1], order[1:]))


def _check(first, between, last) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    first, last = np.asarray(first, dtype=float), np.asarray(last, dtype=float)
    between = np.asarray(between, dtype=float)
    n = len(first)
    if first.shape != (n,) or last.shape != (n,) or between.shape != (n, n):
        raise ConfigError(f"travel times: first {first.shape}, between {between.shape}, last {last.shape} do not "
                          f"describe one set of holes")
    off = ~np.eye(n, dtype=bool)
    for name, a in (("first", first), ("last", last), ("between", between[off])):
        if np.any(np.isnan(a)) or np.any(a < 0):
            raise ConfigError(f"travel times '{name}' must be >= 0 or inf, got {a}")
    return first, between, last


def best_order(first, between, last, exact_max: int = EXACT_MAX) -> tuple[list[int], str]:
    """(order, method): the order of least :func:`route_time` ('exact') for up to ``exact_max`` holes, else the
    nearest-neighbour order ('greedy'). A ConfigError when no order has a finite time."""
    first, between, last = _check(first, between, last)
    n = len(first)
    if n == 0:
        return [], "exact"
    if n <= exact_max:
        order, method = _held_karp(first, between, last), "exact"
    else:
        order, method = _nearest_neighbour(first, between, last), "greedy"
    if order is None or not math.isfinite(route_time(order, first, between, last)):
        raise ConfigError("no order of the holes has a known motion between every two visited in turn")
    return order, method


def _held_karp(first, between, last) -> list[int] | None:
    n = len(first)
    full = (1 << n) - 1
    cost = np.full((1 << n, n), np.inf)  # cost[S, j]: from rest through the holes of S, ending at j (in S)
    prev = np.full((1 << n, n), -1, dtype=int)
    for j in range(n):
        cost[1 << j, j] = first[j]
    for s in range(1, full + 1):
        for j in range(n):
            c = cost[s, j]
            if not (s >> j) & 1 or not math.isfinite(c):
                continue
            for k in range(n):
                if (s >> k) & 1:
                    continue
                t = c + between[j, k]
                s2 = s | (1 << k)
                if t < cost[s2, k]:
                    cost[s2, k], prev[s2, k] = t, j
    total = cost[full] + last
    j = int(np.argmin(total))
    if not math.isfinite(total[j]):
        return None
    order, s = [], full
    while j >= 0:
        order.append(j)
        s, j = s & ~(1 << j), prev[s, j]
    return order[::-1]


def _nearest_neighbour(first, between, last) -> list[int] | None:
    n = len(first)
    order = [int(np.argmin(first))]
    left = set(range(n)) - set(order)
    while left:
        k = min(left, key=lambda c: (between[order[-1], c], c))
        if not math.isfinite(between[order[-1], k]):
            return None
        order.append(k)
        left.remove(k)
    return order

"""OMPL joint-space planning between a start configuration and an IK goal.

Validity = joint limits (the state-space bounds) + the coal collision check of
:class:`deburr.planning.collision.CollisionChecker` (with its margin). OMPL checks motions at a
resolution given as a fraction of the state-space extent; it is set here from ``resolution`` [rad]
(largest joint step between checked states) so that thin walls (1 cm) are not jumped over: with
0.01 rad no point of the arm moves more than about 1 cm between two checks.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou

from deburr.planning.collision import CollisionChecker

PLANNERS = ("RRTConnect", "BITstar", "RRTstar", "InformedRRTstar")
ou.setLogLevel(ou.LOG_ERROR)
_SEEDED = False  # OMPL's generator can be seeded once per process, before its first use


class PlanningError(RuntimeError):
    """No collision-free path was found within the time budget."""


@dataclass
class PlanResult:
    path: np.ndarray  # (K, 7) joint waypoints [rad], start first, goal last
    planner: str
    plan_time: float  # [s]
    simplify_time: float  # [s]
    length: float  # [rad] joint-space path length
    n_checks: int


def _path_length(path: np.ndarray) -> float:
    return float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1)))


def plan(checker: CollisionChecker, q_start: np.ndarray, q_goal: np.ndarray, planner: str = "RRTConnect",
         time_limit: float = 2.0, simplify_time: float = 0.5, resolution: float = 0.01, seed: int = 0,
         range_: float = 0.0) -> PlanResult:
    """Collision-free joint path q_start -> q_goal.

    ``planner``: one of PLANNERS; the asymptotically optimal ones (BITstar, RRTstar, ...) minimise
    the joint-space path length and run for the whole ``time_limit`` [s]; RRTConnect stops at the
    first solution. The path is then simplified (shortcutting + smoothing, ``simplify_time`` [s])
    and checked again. ``seed`` seeds OMPL's random generator (the run is then repeatable up to
    timing effects of the time budget). Raises PlanningError when no exact solution exists."""
    if planner not in PLANNERS:
        raise ValueError(f"planner must be one of {PLANNERS}, got {planner!r}")
    q_start, q_goal = np.asarray(q_start, float), np.asarray(q_goal, float)
    for name, q in (("start", q_start), ("goal", q_goal)):
        if not checker.is_valid(q):
            d, pair = checker.min_distance(q)
            raise PlanningError(f"{name} configuration is invalid (limits or collision: {pair} at {d:.4f} m, "
                                f"margin {checker.margin} m)")
    global _SEEDED
    if not _SEEDED:
        ou.RNG.setSeed(int(seed) % (2**31 - 1) + 1)
        _SEEDED = True
    n = len(q_start)
    space = ob.RealVectorStateSpace(n)
    bounds = ob.RealVectorBounds(n)
    for i in range(n):
        bounds.setLow(i, float(checker.q_lower[i]))
        bounds.setHigh(i, float(checker.q_upper[i]))
    space.setBounds(bounds)
    ss = og.SimpleSetup(space)
    buf = np.zeros(n)
    n0 = checker.n_checks

    def valid(state) -> bool:
        for i in range(n):
            buf[i] = state[i]
        return bool(checker.is_valid(buf))  # OMPL needs a Python bool

    ss.setStateValidityChecker(valid)
    si = ss.getSpaceInformation()
    si.setStateValidityCheckingResolution(resolution / space.getMaximumExtent())
    start, goal = space.allocState(), space.allocState()
    for i in range(n):
        start[i], goal[i] = float(q_start[i]), float(q_goal[i])
    ss.setStartAndGoalStates(start, goal)
    p = getattr(og, planner)(si)
    if range_ > 0 and hasattr(p, "setRange"):
        p.setRange(range_)
    ss.setPlanner(p)
    if planner != "RRTConnect":
        ss.getProblemDefinition().setOptimizationObjective(ob.PathLengthOptimizationObjective(si))
    t0 = time.perf_counter()
    ss.solve(time_limit)
    t_plan = time.perf_counter() - t0
    if not ss.haveExactSolutionPath():
        raise PlanningError(f"{planner} found no collision-free path in {time_limit} s")
    t0 = time.perf_counter()
    ss.simplifySolution(simplify_time)
    t_simp = time.perf_counter() - t0
    sol = ss.getSolutionPath()
    path = np.array([[sol.getState(k)[i] for i in range(n)] for k in range(sol.getStateCount())])
    path[0], path[-1] = q_start, q_goal
    if not checker.path_valid(path, resolution):
        raise PlanningError(f"{planner}: simplified path failed the re-check at {resolution} rad")
    return PlanResult(path, planner, t_plan, t_simp, _path_length(path), checker.n_checks - n0)

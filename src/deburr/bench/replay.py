"""The measurements an MPC sees during a Scenario 1 deburring pass, synthesised along the nominal motion.

The tool tip sits in the seat of the first hole of scene ``scenario1`` while the tool axis precesses on the
tilted circular pass of :class:`deburr.task.timeline.HoleTask`. Joint positions come from IK of the reference
pose (tip at the seat, tool rotation ``R_ref(t)``) on a coarse time grid, interpolated by a cubic spline whose
derivative gives the joint velocities; the measured force is the reference normal force along the hole axis.
Small Gaussian noise is added to every sample (fixed seed), so that no two steps solve the same problem.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from scipy.interpolate import CubicSpline

from deburr.models.errors import ConfigError
from deburr.models.robot import FOREARM, Q_HOME, RobotModel
from deburr.models.scene import Scene
from deburr.planning.ik import solve_ik
from deburr.scenarios.scenario1 import WALL_TAG, plan_hole
from deburr.task.timeline import DEBURRING, HoleTask, TaskTiming

IK_GRID_S = 0.01  # [s] spacing of the IK samples the spline passes through


@dataclass(frozen=True)
class NoiseLevels:
    q: float = 1e-4  # [rad] joint position noise (std)
    v: float = 2e-3  # [rad/s] joint velocity noise (std)
    force: float = 0.3  # [N] filtered F/T force noise per world axis (std)


@dataclass
class Replay:
    """Measurements (t, q, v, force_world) at the MPC's solve times."""

    t: np.ndarray  # (S,) [s] task time
    q: np.ndarray  # (S, 7) [rad]
    v: np.ndarray  # (S, 7) [rad/s]
    force_world: np.ndarray  # (S, 3) [N] environment on robot, world axes

    def __len__(self) -> int:
        return len(self.t)


@dataclass
class DeburringPass:
    """The task of scene ``scenario1``'s first hole and the smooth nominal joint motion of its deburring phase."""

    robot: RobotModel
    scene: Scene
    task: HoleTask
    t_start: float  # [s] first time of the synthesised window
    t_end: float  # [s]
    spline: object  # scipy CubicSpline q(t), (7,) per time

    @property
    def wall_pairs(self) -> tuple[tuple[str, str], ...]:
        return tuple((FOREARM, o.name) for o in self.scene.obstacles if o.tag == WALL_TAG)

    def replay(self, period: float, n: int, seed: int = 0, noise: NoiseLevels = NoiseLevels()) -> Replay:
        """``n`` measurements ``period`` seconds apart from ``t_start``, with noise from ``seed``."""
        t = self.t_start + period * np.arange(n)
        if t[-1] > self.t_end + 1e-9:
            raise ConfigError(f"replay of {n} steps at {period} s needs {t[-1] - self.t_start:.3f} s, the window "
                              f"has {self.t_end - self.t_start:.3f} s")
        rng = np.random.default_rng(seed)
        q = self.spline(t) + rng.normal(0.0, noise.q, (n, 7))
        v = self.spline(t, 1) + rng.normal(0.0, noise.v, (n, 7))
        f = np.array([self.task.at(float(ti)).f_ref * self.task.n for ti in t]) + rng.normal(0.0, noise.force, (n, 3))
        return Replay(t, q, v, f)


def deburring_pass(robot: RobotModel, scene: Scene, window_s: float, offset_s: float = 1.0,
                   timing: TaskTiming | None = None) -> DeburringPass:
    """IK of the deburring references of scene's first hole over ``window_s`` seconds, starting ``offset_s``
    into the deburring phase (past the phase-weight blend and the tilt ramp-in)."""
    timing = timing or TaskTiming()
    q_start = scene.start_q if scene.start_q is not None else Q_HOME
    task = plan_hole(robot, scene, 0, q_start, timing)
    t0 = task.t0 + task.bounds[DEBURRING] + offset_s
    t1 = t0 + window_s
    if t1 > task.t0 + task.bounds[DEBURRING + 1]:
        raise ConfigError(f"a replay window of {window_s:.2f} s from {offset_s:.2f} s into the deburring phase "
                          f"runs past its end ({timing.deburring:.1f} s)")
    n_grid = int(np.ceil((t1 - t0) / IK_GRID_S)) + 3
    grid = t0 - IK_GRID_S + IK_GRID_S * np.arange(n_grid + 1)  # one sample either side of the window
    data = robot.model.createData()
    q_seed = task.q_path[-1]
    qs = []
    for ti in grid:
        ref = task.at(float(ti))
        q, ok = solve_ik(robot, pin.SE3(ref.R_ref, task.seat), q_seed, free_roll=False, data=data)
        if not ok:
            raise ConfigError(f"no IK solution for the deburring pose at t = {ti:.3f} s")
        qs.append(q)
        q_seed = q
    return DeburringPass(robot, scene, task, float(t0), float(t1), CubicSpline(grid, np.array(qs), axis=0))

"""The run configuration: one typed object that holds every setting a closed-loop run depends on.

:class:`RunConfig` gathers the controller's settings (:class:`~deburr.control.mpc.MPCSettings`), the simulated
world's physics (:class:`~deburr.models.mujoco_world.WorldParams`), the sensor noise
(:class:`~deburr.sim.world.SensorNoise`), the task timing (:class:`~deburr.task.timeline.TaskTiming`) and the
seed. Each of those dataclasses is the only home of its defaults; the named controller presets of the paper are
:data:`MPC_PRESETS`. A configuration is resolved in this order, each step overriding the one before:

1. the scenario's preset (``scenario1``: 200 Hz / 300 ms / 3 SQP x 150 QP iterations, ``scenario2``: 500 Hz / 30 ms /
   one SQP iteration x up to 150 QP iterations);
2. the scene file's sections ``mpc:``, ``world:``, ``sensor:``, ``timing:`` (if any);
3. a run file given with ``--config FILE`` (a YAML mapping with any of ``mpc``, ``world``, ``sensor``, ``timing``,
   ``seed``);
4. the command-line flags.

Every override is checked: an unknown field, a value of the wrong shape or out of range ends with one line naming
the file and the field (:class:`~deburr.models.errors.ConfigError`). The resolved configuration is written into
every run's ``manifest.json`` (:mod:`deburr.scenarios.manifest`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from deburr.control.mpc import MPCSettings
from deburr.models.errors import ConfigError
from deburr.models.mujoco_world import WorldParams
from deburr.sim.world import SensorNoise
from deburr.task.timeline import TaskTiming

# The paper's controllers. Scenario 1: 200 Hz, 300 ms horizon of 15 nodes, 3 SQP / at most 150 QP iterations (the
# defaults of MPCSettings), the paper's single collision pair. Scenario 2: 500 Hz, 30 ms (the paper's 15 nodes; here 10,
# SCENARIO2_NODES), 3 SQP / 25 QP
# iterations with mim-solvers' QP settings (check every 25, unconstrained initial guess), whole-body collision
# avoidance. A cap of 5 QP checked at the 5th made its step about 1.5x cheaper with the same tracking under ideal
# timing, but under measured timing most of its plans were rejected (README, "Solver settings"): not the default.
# Force-rate weight [s/N^2]: Scenario 1 keeps the published 3e-5 (its 20 ms nodes already cap the planned
# force loop; more slows it and costs force RMSE: 3D with wall, ideal timing, 1.03 N at 3e-5, 1.61 at 3e-4,
# 2.34 at 1e-3). Scenario 2's 2 ms nodes do not cap it: 1e-3 plans a 37 ms force time constant (9 ms at
# 3e-5), slower than the 20-30 ms the measured force takes through the 10 Hz filter; at 3e-5 hole 5 (run
# alone, tip on the plate 8 mm off its seat) diverged at insertion (joint speed 1.8x the limit), at 1e-3 it
# held 30 N (RMSE 1.18 N), hole 1 1.68 N; five holes in turn (ideal timing): 1.76 / 15.9 / 27.9 / 1.39 /
# 1.37 N.
# Both take the whole controller step in one native call (native_step, MPCSettings' default; README, "The controller
# step in one native call").
SCENARIO2_FORCE_RATE = 1e-3
# Scenario 1's soft-contact stiffness [N/m] in the controller's model. The seat the tip presses is far stiffer than
# any of these (about 1e7 N/m in the simulator), so K sets how fast the MPC believes its torques change the force.
# Robustness campaign, 20 trials (seed 0, ideal timing), 3D with wall: K = 3000 (the default) 13 / 20 succeeded; of
# the 6 slips without a strong push, the 5 looked at were the tip chattering off its seat (true force 0-115 N at 20-30
# Hz, in worlds with a stiffer contact or the workpiece 1.8-2.9 mm from the model); K = 6000: 19 / 20, normal-force
# RMSE p50 / p90 1.54 / 2.18 N (K = 3000: 1.59 / 5.53); K = 1e4: 19 / 20, 1.51 / 2.43. Nominal world, ideal timing,
# RMSE [N] at 3000 / 6000 / 1e4: 3D with wall 1.16 / 1.14 / 1.43, 3D without 1.06 / 1.13 / 1.28; the 1D model with the
# wall, which does not regulate the tangential force, slipped at 6000 and 1e4 with the 0.5 s tilt ramp of then, not
# with TaskTiming's 1.5 s. Scenario 2: SCENARIO2_STIFFNESS (with 1e4, before the latency compensation, hole 4 diverged:
# ideal timing, joint speed 30 x the limit).
SCENARIO1_STIFFNESS = 6000.0
# Scenario 2's soft-contact stiffness [N/m] in the controller's model. With the latency compensation (plans applied
# 2 ms after their measurement), ideal timing, five holes in turn (one run each): K = 3000 3/5 (hole 2 lost its seat
# in the 7.5 deg pass, true force 18-86 N, then the velocity reflex; hole 3 started from there), 4500 5/5, 6000 4/5
# (hole 2: one 0.04 s slip). Hole 2 alone: 3000 three slips (0.09-0.23 s), 6000 none.
SCENARIO2_STIFFNESS = 4500.0
# Scenario 2's soft-contact damping B [N s/m] in the controller's model (lambda = -K (p - p0) - B v, so lambda_dot =
# -K v - B a: a larger B makes the plan avoid tip accelerations that would change the force). With the default 100,
# the far holes 2 and 3 (tip mobility along the axis a third of the others') ran a 22-23 Hz limit cycle in contact:
# true normal force std 12.3 / 8.8 N, the tip off the countersink 2.7 / 1.6 % of the time, which the 10 Hz filter
# hides (measured-force std 2.5 N). Five holes in turn, ideal timing: B = 100 true-force RMSE 0.81 / 12.3 / 8.8 / 1.6 /
# 1.2 N, 300: 1.07 / 2.39 / 3.53 / 1.85 / 1.42 N, 5/5 both; hole 3 alone: 200 17.8 N (seated 0.87 in the 15 deg pass), 300 4.3 N,
# 500 3.1 N. Scenario 1 keeps 100: there B = 300 / 500 raised its nominal RMSE (3D, wall) from 1.06 to 1.86 / 2.37 N.
SCENARIO2_DAMPING = 300.0
# Share of the 2 ms period the whole Scenario 2 step may use (the solver stops at what is left after ranking the pairs
# and building the references): with 0.6 of the period for the solver alone the step took 2.1-2.3 ms at the median
# (native step, idle machine) and 4055-4696 of about 5000 steps per hole missed the deadline. 0.8 kept most steps
# within the period with a second SQP iteration just fitting (4/5 in three runs), so that a host 4 % slower collapsed
# it: the same code 1/5, 0/5, 2/5, one step in four left with a single SQP iteration. 0.95 gives the second iteration
# room at the cost of the deadline (most steps take 2-3 ms, so a plan comes every 3 ms and 1 ms later than predicted):
# 4/5, 4/5, 4/5 and 3/5; 0.9 gave 4/5, 3/5 and 1.0 2/5, 2/5 in the same session (README, "Why measured timing swung
# between runs").
SCENARIO2_STEP_BUDGET = 0.95
# [s] Scenario 2's latency compensation: one period (each plan is solved from the state predicted at the next tick and
# applied there). Hole 1, first 8 s (approach into insertion), plans applied exactly 2 ms after their measurement (no
# budget, no deadline miss), joint-space distance to the reference p50 / p99: 0.42 / 0.93 rad without (the first
# control of every plan never reached the motors), 0.017 / 0.044 rad with; applied at once (ideal timing): 0.009 /
# 0.044 rad; 1 ms after: 0.024 / 0.043 rad.
SCENARIO2_LATENCY = 0.002
# Scenario 2's nodes over its 30 ms horizon: 10 (3 ms each) instead of the paper's 15 (2 ms). Five holes in turn, ideal
# timing: 5/5 with either, true-force RMSE 1.04 / 2.45 / 1.64 / 1.86 / 1.44 N with 10 against 1.09 / 2.39 / 1.62 / 1.85 /
# 1.42 N with 15 (smallest clearance 0.3 against 0.9 mm). Measured timing (nothing else on the cores), three runs each:
# 10 nodes 4/5, 2/5, 3/5, 15 nodes 1/5, 2/5, 2/5 (and 2/5 before this round): with fewer nodes more steps fit a
# second SQP iteration into the budget (README, "Scenario 2 under measured timing").
SCENARIO2_NODES = 10
# Scenario 2's solve: one SQP iteration (one linearisation) whose QP runs up to 150 ADMM iterations, cut by the step
# budget under measured timing but never below 25 (FastCSQP::min_qp_iters), on two solver threads where the machine
# has them (the linearisation in parallel over the nodes), instead of the paper's 3 SQP x 25 QP on one thread. Ideal
# timing, five holes: 5/5 with either, true-force RMSE 0.73 / 2.44 / 1.64 / 1.86 / 1.43 N against 1.71 / 2.46 / 1.64 /
# 1.86 / 1.44 N (hole 1's QPs run to 150 for the 0.65 s from the last of the descent through the force ramp, 35-50
# otherwise; with 75 the force never built at hole 1, 4/5). Measured timing, a slow host (the preset step 2.2-2.3 ms
# at the median), the same evening: 4/5 and 2/5 against 0/5 for 3 x 25 on one thread (README, "One linearisation,
# the QP to the budget").
SCENARIO2_SQP_ITERS = 1
SCENARIO2_QP_ITERS = 150
SCENARIO2_MIN_QP_ITERS = 25
SCENARIO2_SOLVER_THREADS = 0  # "auto": two where the machine and the process allow it
# Scenario 2's pre-contact descent with a joint velocity reference (MPCSettings.descent_velocity): at the far holes the
# zero velocity reference braked the 30 ms horizon's descent (Scenario 3, hole 2: the tip 6 mm behind and 3.8 mm
# beside its reference at the touch; with it 3 mm and 2.6 mm). Ideal timing: Scenario 2 5/5 (RMSE within 0.05 N),
# Scenario 3 3/5 with the prior instead of 2/5 (hole 1 seated); measured timing, 10 nodes: 4/5, 4/5, 4/5 (one slip
# each) against 4/5, 2/5, 3/5 without. Scenario 1 keeps it off (3D with wall, ideal: true-force RMSE 1.67 against
# 1.15 N).
SCENARIO2_DESCENT_VELOCITY = True
# [1/(rad^2 s)] MPCSettings.contact_posture: the insertion and the deburring track the joint path of the planned
# passes (kept dexterous and clear, deburr.planning.passes) with this posture weight. Ideal timing, 50 with the
# dexterity floor 0.06: 5/5, no slip; but measured timing (one run each, a slower host than the runs that gave the
# preset's 4/5): 3/5, 0/5, against 1/5 without it in the same hour (README, "The passes' joint path"). Off until it
# measures better where it counts.
SCENARIO2_CONTACT_POSTURE = 0.0
# Scenario 2 ranks every robot-scene pair at every 4th step (MPCSettings.collision_rank_every); the three steps between
# keep the slots' pairs and refresh their distances only. Hole 1 alone, ideal timing, all 8394 steps of the run: pair
# selection p50 0.28 -> 0.14 ms, mean 0.33 -> 0.19 ms, and the same run to the last reported digit (the slots held
# the same pairs). A pair joins the slots up to 6 ms late, at the 8 cm activation distance (3 mm of travel at 0.5 m/s).
SCENARIO2_RANK_EVERY = 4
# Scenario 2's initial ADMM penalty: 0.01 instead of mim-solvers' 0.1. The budget cuts the QP to its floor of 25
# iterations where the step is slow, and rho changes only at the checks every rho_update_interval = 25 iterations, so
# such a QP runs at the initial rho alone. At 0.1 it under-solves the descent into hole 1 (the collision rows of the
# links near the ribs active): ideal timing with the QP held at 25 iterations, the tip froze while its reference went
# down, lagged it by 19.5 mm, then fell at 117 mm/s and hit the seat with 107 N (measured timing, 13 of 14 runs: 10-19
# mm, 117-212 mm/s, up to 106 N); five holes at 25 iterations 0/5. At 0.01: a 6.3 mm lag, 82 mm/s, 30 N, and 4/5; at
# 0.003 5.9 mm and 69 mm/s (hole 1 only); at 1.0 the plan lost the arm. With the preset's 150 iterations, ideal
# timing: 5/5 at 0.01 (true-force RMSE 2.67 / 2.44 / 1.64 / 1.86 / 1.44 N; README, "The descent's QP at its floor").
SCENARIO2_RHO = 0.01
MPC_PRESETS: dict[str, MPCSettings] = {
    "scenario1": MPCSettings(native_step=True, stiffness=SCENARIO1_STIFFNESS),
    "scenario2": replace(MPCSettings(), rate_hz=500.0, horizon_s=0.03, n_nodes=SCENARIO2_NODES,
                         max_sqp_iters=SCENARIO2_SQP_ITERS, max_qp_iters=SCENARIO2_QP_ITERS,
                         min_qp_iters=SCENARIO2_MIN_QP_ITERS, solver_threads=SCENARIO2_SOLVER_THREADS,
                         rho_update_interval=25,
                         equality_qp_initial_guess=True, force_rate=SCENARIO2_FORCE_RATE, collision="wholebody",
                         native_step=True, solve_budget=SCENARIO2_STEP_BUDGET, latency_s=SCENARIO2_LATENCY,
                         stiffness=SCENARIO2_STIFFNESS, damping=SCENARIO2_DAMPING,
                         descent_velocity=SCENARIO2_DESCENT_VELOCITY, contact_posture=SCENARIO2_CONTACT_POSTURE,
                         collision_rank_every=SCENARIO2_RANK_EVERY, rho=SCENARIO2_RHO),
}

SECTIONS = ("mpc", "world", "sensor", "timing")


def mpc_preset(name: str) -> MPCSettings:
    try:
        return MPC_PRESETS[name]
    except KeyError:
        raise ConfigError(f"unknown MPC preset '{name}', allowed: {sorted(MPC_PRESETS)}") from None


@dataclass(frozen=True)
class RunConfig:
    mpc: MPCSettings = field(default_factory=MPCSettings)
    world: WorldParams = field(default_factory=WorldParams)
    sensor: SensorNoise = field(default_factory=SensorNoise)
    timing: TaskTiming = field(default_factory=TaskTiming)
    seed: int = 0

    def __post_init__(self) -> None:
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"seed must be an integer >= 0, got {self.seed!r}")

    @classmethod
    def preset(cls, name: str, **mpc_changes) -> "RunConfig":
        """The configuration of the MPC preset ``name``, with ``mpc_changes`` (MPCSettings fields) applied."""
        return cls(mpc=replace(mpc_preset(name), **mpc_changes))

    def to_dict(self) -> dict:
        """The resolved configuration as plain JSON-able data (tuples become lists)."""
        return _plain(dataclasses.asdict(self))

    def with_overrides(self, raw: Any, where: str) -> "RunConfig":
        """This configuration with the sections of ``raw`` (a mapping, e.g. a parsed YAML) applied.

        ``where`` names the source in error messages (a file name, ``"--config"``...)."""
        if raw is None:
            return self
        if not isinstance(raw, dict):
            raise ConfigError(f"{where}: a run configuration must be a mapping of {list(SECTIONS) + ['seed']}")
        unknown = sorted(set(raw) - set(SECTIONS) - {"seed"})
        if unknown:
            raise ConfigError(f"{where}: unknown section(s) {unknown}, allowed: {list(SECTIONS) + ['seed']}")
        changes: dict[str, Any] = {}
        for name in SECTIONS:
            if raw.get(name) is not None:
                changes[name] = _override(getattr(self, name), raw[name], f"{where}: {name}")
        if "seed" in raw:
            changes["seed"] = raw["seed"]
        try:
            return replace(self, **changes)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"{where}: {exc}") from None

    def with_file(self, path: str | Path) -> "RunConfig":
        """This configuration with a run file (YAML) applied."""
        p = Path(path)
        try:
            raw = yaml.safe_load(p.read_text())
        except OSError as exc:
            raise ConfigError(f"run configuration '{p}' cannot be read ({exc.strerror or exc})") from None
        except yaml.YAMLError as exc:
            raise ConfigError(f"run configuration '{p}' is not valid YAML ({str(exc).splitlines()[0]})") from None
        return self.with_overrides(raw, f"run configuration '{p}'")


def _override(obj, raw: Any, where: str):
    """``obj`` (a dataclass) with the fields of mapping ``raw`` replaced, each converted to the field's type."""
    if not isinstance(raw, dict):
        raise ConfigError(f"{where} must be a mapping of field: value")
    known = {f.name: f for f in fields(obj)}
    unknown = sorted(set(raw) - set(known))
    if unknown:
        raise ConfigError(f"{where}: unknown field(s) {unknown}, allowed: {sorted(known)}")
    changes = {}
    for name, value in raw.items():
        changes[name] = _convert(getattr(obj, name), value, f"{where}.{name}")
    try:
        return replace(obj, **changes)
    except (TypeError, ValueError) as exc:  # the dataclass's own validation (ConfigError passes through)
        raise ConfigError(f"{where}: {exc}") from None


def _convert(current: Any, value: Any, where: str):
    """``value`` in the shape of the field's current value (a number, a string, a tuple of numbers...)."""
    if isinstance(current, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{where} must be true or false, got {value!r}")
        return value
    if isinstance(current, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where} must be an integer, got {value!r}")
        return value
    if isinstance(current, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
            raise ConfigError(f"{where} must be a finite number, got {value!r}")
        return float(value)
    if isinstance(current, str):
        if not isinstance(value, str):
            raise ConfigError(f"{where} must be a string, got {value!r}")
        return value
    if isinstance(current, tuple):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where} must be a list, got {value!r}")
        if current and all(isinstance(c, (int, float)) and not isinstance(c, bool) for c in current):
            if len(value) != len(current):
                raise ConfigError(f"{where} must have {len(current)} numbers, got {len(value)}")
            return tuple(_convert(c, v, f"{where}[{i}]") for i, (c, v) in enumerate(zip(current, value)))
        return tuple(tuple(v) if isinstance(v, list) else v for v in value)
    raise ConfigError(f"{where} cannot be set from a file")


def _plain(x):
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    return x

"""What a trial of the robustness campaign changes in the simulated world beyond its physics parameters:
the workpiece pose error (the controller keeps the nominal scene), a push on a robot link and an F/T sensor
dropout and a stall of the controller's computer, all timed as fractions of one hole's deburring phase (resolved to
seconds once the tasks are known, so that one description fits every timeline)."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import pinocchio as pin

from deburr.models.errors import ConfigError
from deburr.models.scene import Scene
from deburr.scenarios.loop import ComputeStall
from deburr.sim.world import Disturbance, SensorDropout
from deburr.task.timeline import DEBURRING, HoleTask


@dataclass(frozen=True)
class WorldPerturbation:
    shift_m: tuple[float, float, float] = (0.0, 0.0, 0.0)  # [m] workpiece translation, world
    rotvec_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)  # [deg] rotation vector about the pivot
    push_body: str = ""  # robot body pushed ("" for none)
    push_force_N: tuple[float, float, float] = (0.0, 0.0, 0.0)  # [N] world
    push_at: float = 0.5  # [-] start, as a fraction of the room left in the deburring phase
    push_duration_s: float = 0.3  # [s]
    dropout_at: float = -1.0  # [-] start of the F/T dropout, same convention (< 0: none)
    dropout_s: float = 0.01  # [s]
    stall_at: float = -1.0  # [-] start of a stall of the controller's computer, same convention (< 0: none)
    stall_s: float = 0.08  # [s] (ComputeStall: the plan of the step it hits reaches the motors that much later)
    hole: int = 0  # the task (position in the sequence) whose deburring phase the events fall in

    def __post_init__(self) -> None:
        for name in ("shift_m", "rotvec_deg", "push_force_N"):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.shape != (3,) or not np.all(np.isfinite(v)):
                raise ConfigError(f"perturbation {name} needs 3 finite numbers, got {getattr(self, name)!r}")
            object.__setattr__(self, name, tuple(float(x) for x in v))
        if not (0.0 <= self.push_at <= 1.0 and self.dropout_at <= 1.0 and self.stall_at <= 1.0):
            raise ConfigError("perturbation push_at must be in [0, 1], dropout_at and stall_at <= 1")
        if not (self.push_duration_s > 0 and self.dropout_s > 0 and self.stall_s > 0 and self.hole >= 0):
            raise ConfigError("perturbation durations must be > 0 and hole >= 0")

    def to_dict(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict) -> "WorldPerturbation":
        try:
            return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})
        except TypeError as exc:
            raise ConfigError(f"perturbation: {exc}") from None

    def world_scene(self, scene: Scene, pivot: np.ndarray) -> Scene:
        """The scene the simulated world is built from: ``scene`` moved by the pose error about ``pivot``."""
        if not any(self.shift_m) and not any(self.rotvec_deg):
            return scene
        R = pin.exp3(np.radians(np.asarray(self.rotvec_deg)))
        return scene.transformed(R, np.asarray(self.shift_m), pivot=np.asarray(pivot, float))

    def _at(self, tasks: list[HoleTask], duration: float | None, frac: float, length: float) -> float:
        """[s] an event of ``length`` at ``frac`` of the room left in the deburring phase of task ``hole`` (cut at
        ``duration`` when the run stops earlier)."""
        task = tasks[min(self.hole, len(tasks) - 1)]
        start = task.t0 + float(task.bounds[DEBURRING])
        end = start + task.timing.deburring
        if duration is not None:
            end = min(end, duration)
        return start + frac * max(end - start - length, 0.0)

    def events(self, tasks: list[HoleTask], duration: float | None = None) -> tuple[tuple, tuple]:
        """(disturbances, dropouts) in seconds for this timeline: inside the deburring phase of task ``hole``
        (cut at ``duration`` when the run stops earlier)."""
        def at(frac: float, length: float) -> float:
            return self._at(tasks, duration, frac, length)

        dist = ()
        if self.push_body and any(self.push_force_N):
            t = at(self.push_at, self.push_duration_s)
            dist = (Disturbance(self.push_body, np.concatenate([self.push_force_N, np.zeros(3)]), t,
                                t + self.push_duration_s),)
        drop = ()
        if self.dropout_at >= 0:
            t = at(self.dropout_at, self.dropout_s)
            drop = (SensorDropout(t, t + self.dropout_s),)
        return dist, drop

    def stalls(self, tasks: list[HoleTask], duration: float | None = None) -> tuple[ComputeStall, ...]:
        """The stall of the controller's computer in seconds for this timeline (none when ``stall_at`` < 0)."""
        if self.stall_at < 0:
            return ()
        return (ComputeStall(self._at(tasks, duration, self.stall_at, self.stall_s), self.stall_s),)

    def describe(self) -> dict:
        """Magnitudes, for tables: shift [mm], rotation [deg], push [N]."""
        return {"pose_shift_mm": 1e3 * float(np.linalg.norm(self.shift_m)),
                "pose_rot_deg": float(np.linalg.norm(self.rotvec_deg)),
                "push_N": float(np.linalg.norm(self.push_force_N))}

"""Run log of one closed-loop simulation: the container, a cheap 1 kHz recorder, and file I/O.

Conventions (written once, used by metrics and plots):

* every position is in the world frame = robot base frame [m];
* ``force_true`` / ``force_meas`` are the contact force exerted by the environment ON the robot at
  the tip, in the world frame [N]; with the hole axis ``n`` (unit outward surface normal) the normal
  force is ``n @ force`` (positive when pressing, reference +30 N) and the tangential force is
  ``(I - n n^T) @ force``.

A log is two tables and two dictionaries:

* per physics step (N rows, 1 kHz): :data:`STEP_FIELDS`;
* per MPC solve (K rows): :data:`SOLVE_FIELDS`;
* ``limit_counters``: counts kept by the loop (``torque_clips``, ``torque_rate_violations``,
  ``velocity_violations``);
* ``meta``: anything JSON-serialisable (scenario, condition, contact, obstacle, holes, mu,
  mpc_rate_hz, passes_completed, ...).

Optionally, per physics step, ``pair_clearance`` (N, P): the signed distance [m] of P robot-obstacle
pairs in the controller's collision model (capsules), sampled every few steps and held in between
(NaN before the first sample): the pairs of ``meta["clearance_pairs"]`` (each ``[robot, obstacle,
constrained]``), or, without that key, those the MPC constrains (``meta["collision_pairs"]``), in
that order. A log without such pairs, or written before this column existed, has P = 0.

On disk (:meth:`RunLog.save`): ``<dir>/runlog.npz`` holds the arrays, ``<dir>/meta.json`` holds
``{"meta": ..., "limit_counters": ...}``.
"""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np

from deburr.ocp.phases import Phase  # noqa: F401  (the run log's phase column holds these)


NO_HOLE = -1  # value of ``hole_index`` when no hole is active

# name -> (shape after the leading row axis, dtype)
STEP_FIELDS: dict[str, tuple[tuple[int, ...], Any]] = {
    "t": ((), np.float64),  # [s]
    "q": ((7,), np.float64),  # [rad]
    "v": ((7,), np.float64),  # [rad/s]
    "tau": ((7,), np.float64),  # applied torque [Nm]
    "tip_pos": ((3,), np.float64),  # true tip centre, world [m]
    "force_true": ((3,), np.float64),  # true contact force on the robot, world [N]
    "force_meas": ((3,), np.float64),  # filtered measured force (what the MPC sees), world [N]
    "p_ref": ((3,), np.float64),  # reference tip position, world [m]
    "f_ref": ((), np.float64),  # normal force reference [N]
    "phase": ((), np.int8),  # Phase
    "hole_index": ((), np.int8),  # index into meta["holes"], NO_HOLE when none
    "clearance": ((), np.float64),  # min robot-scene clearance excluding the tip [m], NaN = n/a
    "other_collision": ((), np.bool_),  # any contact other than tip-workpiece
    "tip_in_hole": ((), np.bool_),
    "slip": ((), np.bool_),
    "ee_pos": ((3,), np.float64),  # end effector (the F/T sensor frame, on the tool axis), world [m]
    "ee_ref": ((3,), np.float64),  # its reference (tip reference moved up the reference tool axis) [m]
    "q_ref": ((7,), np.float64),  # joint reference of the task at t (the state reference's q) [rad]
}
OPTIONAL_STEP_FIELDS = ("ee_pos", "ee_ref", "q_ref")  # NaN when a log does not carry them

SOLVE_FIELDS: dict[str, tuple[tuple[int, ...], Any]] = {
    "solve_t": ((), np.float64),  # simulation time of the solve [s]
    "solve_ms": ((), np.float64),  # wall time of the solve [ms]
    "sqp_iters": ((), np.int32),
    "qp_iters": ((), np.int32),
    "deadline_miss": ((), np.bool_),
    "fallback": ((), np.bool_),
}

LIMIT_COUNTERS = ("torque_clips", "torque_rate_violations", "velocity_violations")

def _empty(fields: dict, n: int) -> dict[str, np.ndarray]:
    return {k: np.zeros((n, *shape), dtype=dt) for k, (shape, dt) in fields.items()}


def to_jsonable(x: Any) -> Any:
    """Convert numpy scalars/arrays (recursively) to plain Python; non-finite floats -> None."""
    if isinstance(x, dict):
        return {str(k): to_jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [to_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return to_jsonable(x.tolist())
    if isinstance(x, (np.bool_, bool)):
        return bool(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        x = float(x)
        return x if np.isfinite(x) else None
    return x


@dataclasses.dataclass
class RunLog:
    """Everything one closed-loop run recorded. Arrays are numpy; see :data:`STEP_FIELDS`."""

    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    tau: np.ndarray
    tip_pos: np.ndarray
    force_true: np.ndarray
    force_meas: np.ndarray
    p_ref: np.ndarray
    f_ref: np.ndarray
    phase: np.ndarray
    hole_index: np.ndarray
    clearance: np.ndarray
    other_collision: np.ndarray
    tip_in_hole: np.ndarray
    slip: np.ndarray
    solve_t: np.ndarray
    solve_ms: np.ndarray
    sqp_iters: np.ndarray
    qp_iters: np.ndarray
    deadline_miss: np.ndarray
    fallback: np.ndarray
    limit_counters: dict = dataclasses.field(default_factory=dict)
    meta: dict = dataclasses.field(default_factory=dict)
    ee_pos: np.ndarray | None = None
    ee_ref: np.ndarray | None = None
    q_ref: np.ndarray | None = None
    pair_clearance: np.ndarray | None = None  # (N, P) [m], see the module docstring

    def __post_init__(self) -> None:
        n_rows = np.asarray(self.t).reshape(-1).shape[0]
        for name in OPTIONAL_STEP_FIELDS:
            if getattr(self, name) is None:
                shape = STEP_FIELDS[name][0]
                setattr(self, name, np.full((n_rows, *shape), np.nan))
        pc = np.zeros((n_rows, 0)) if self.pair_clearance is None else np.asarray(self.pair_clearance, float)
        if pc.ndim == 1:
            pc = pc[:, None]
        if pc.ndim != 2 or pc.shape[0] != n_rows:
            raise ValueError(f"RunLog.pair_clearance: shape {pc.shape}, expected ({n_rows}, P)")
        self.pair_clearance = pc
        for fields in (STEP_FIELDS, SOLVE_FIELDS):
            n = None
            for name, (shape, dt) in fields.items():
                a = np.asarray(getattr(self, name), dtype=dt)
                if a.ndim == 0 and shape == ():
                    a = a.reshape(1)
                if a.shape[1:] != shape:
                    raise ValueError(f"RunLog.{name}: shape {a.shape}, expected (rows, *{shape})")
                if n is None:
                    n = a.shape[0]
                elif a.shape[0] != n:
                    first = next(iter(fields))
                    raise ValueError(f"RunLog.{name}: {a.shape[0]} rows but {first} has {n}")
                setattr(self, name, a)
        for k in LIMIT_COUNTERS:
            self.limit_counters.setdefault(k, 0)
        self.limit_counters = {k: int(v) for k, v in self.limit_counters.items()}

    # ---- sizes and helpers -------------------------------------------------------------------
    @property
    def n_steps(self) -> int:
        return int(self.t.shape[0])

    @property
    def n_solves(self) -> int:
        return int(self.solve_t.shape[0])

    @property
    def dt(self) -> float:
        """Physics step [s]: meta["dt"] if given, else the median spacing of ``t``."""
        if "dt" in self.meta:
            return float(self.meta["dt"])
        if self.n_steps < 2:
            return float("nan")
        return float(np.median(np.diff(self.t)))

    @property
    def holes(self) -> list[dict]:
        return list(self.meta.get("holes", []))

    def hole_axis(self, hole_index: int) -> np.ndarray:
        """Unit outward normal ``n`` of hole ``hole_index`` (3,)."""
        n = np.asarray(self.holes[hole_index]["axis"], dtype=float)
        return n / np.linalg.norm(n)

    @property
    def clearance_pairs(self) -> list[tuple[str, str, bool]]:
        """(robot body, obstacle, constrained by the MPC) of each column of ``pair_clearance``."""
        m = self.meta
        if m.get("clearance_pairs"):
            out = [(str(p[0]), str(p[1]), bool(p[2]) if len(p) > 2 else True) for p in m["clearance_pairs"]]
        else:
            out = [(str(p[0]), str(p[1]), True) for p in m.get("collision_pairs", []) or []]
        out += [(f"pair {k + 1}", "", True) for k in range(len(out), self.pair_clearance.shape[1])]
        return out[: self.pair_clearance.shape[1]]

    def hole_center(self, hole_index: int) -> np.ndarray:
        return np.asarray(self.holes[hole_index]["center"], dtype=float)

    @classmethod
    def empty(cls, meta: dict | None = None) -> "RunLog":
        return cls(**_empty(STEP_FIELDS, 0), **_empty(SOLVE_FIELDS, 0), meta=dict(meta or {}))

    # ---- I/O ---------------------------------------------------------------------------------
    def save(self, directory: str | Path) -> Path:
        """Write ``runlog.npz`` and ``meta.json`` into ``directory`` (created). Returns it."""
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        arrays = {k: getattr(self, k) for k in (*STEP_FIELDS, *SOLVE_FIELDS)}
        if self.pair_clearance.shape[1]:
            arrays["pair_clearance"] = self.pair_clearance
        np.savez_compressed(d / "runlog.npz", **arrays)
        doc = {"meta": to_jsonable(self.meta), "limit_counters": to_jsonable(self.limit_counters)}
        (d / "meta.json").write_text(json.dumps(doc, indent=2))
        return d

    @classmethod
    def load(cls, directory: str | Path) -> "RunLog":
        d = Path(directory)
        with np.load(d / "runlog.npz") as z:
            missing = [k for k in (*STEP_FIELDS, *SOLVE_FIELDS) if k not in z.files and k not in OPTIONAL_STEP_FIELDS]
            if missing:
                raise ValueError(f"{d / 'runlog.npz'}: missing arrays {missing}")
            arrays = {k: z[k] for k in (*STEP_FIELDS, *SOLVE_FIELDS, "pair_clearance") if k in z.files}
        doc = json.loads((d / "meta.json").read_text())
        return cls(**arrays, limit_counters=doc.get("limit_counters", {}), meta=doc.get("meta", {}))


class RunLogRecorder:
    """Append-style recorder for the 1 kHz loop: preallocated buffers that double when full.

    ``step(...)`` writes one row per physics step (a handful of numpy row assignments, a few
    microseconds), ``solve(...)`` one row per MPC solve, ``count(name)`` bumps a limit counter and
    ``finish()`` returns the trimmed :class:`RunLog`.
    """

    def __init__(self, capacity_steps: int = 16384, capacity_solves: int = 4096,
                 meta: dict | None = None) -> None:
        self._steps = _empty(STEP_FIELDS, max(1, int(capacity_steps)))
        self._solves = _empty(SOLVE_FIELDS, max(1, int(capacity_solves)))
        self._pairs: np.ndarray | None = None  # (capacity, P) once a step carries pair_clearance
        self._n = 0
        self._k = 0
        self.limit_counters = {k: 0 for k in LIMIT_COUNTERS}
        self.meta: dict = dict(meta or {})

    @staticmethod
    def _grow(buf: dict[str, np.ndarray]) -> None:
        for k, a in buf.items():
            new = np.zeros((2 * a.shape[0], *a.shape[1:]), dtype=a.dtype)
            new[: a.shape[0]] = a
            buf[k] = new

    def step(self, t: float, q, v, tau, tip_pos, force_true, force_meas, p_ref, f_ref: float,
             phase: int, hole_index: int = NO_HOLE, clearance: float = np.nan,
             other_collision: bool = False, tip_in_hole: bool = False,
             slip: bool = False, ee_pos=None, ee_ref=None, q_ref=None, pair_clearance=None) -> None:
        """Record one physics step (units and frames: see :data:`STEP_FIELDS`; ``pair_clearance``:
        the constrained pairs' distances [m], same length at every step that gives it)."""
        i = self._n
        b = self._steps
        if i == b["t"].shape[0]:
            self._grow(b)
            if self._pairs is not None:
                grown = np.full((b["t"].shape[0], self._pairs.shape[1]), np.nan)
                grown[: self._pairs.shape[0]] = self._pairs
                self._pairs = grown
        if pair_clearance is not None:
            if self._pairs is None:
                self._pairs = np.full((b["t"].shape[0], len(pair_clearance)), np.nan)
            self._pairs[i] = pair_clearance
        b["t"][i] = t
        b["q"][i] = q
        b["v"][i] = v
        b["tau"][i] = tau
        b["tip_pos"][i] = tip_pos
        b["force_true"][i] = force_true
        b["force_meas"][i] = force_meas
        b["p_ref"][i] = p_ref
        b["f_ref"][i] = f_ref
        b["phase"][i] = phase
        b["hole_index"][i] = hole_index
        b["clearance"][i] = clearance
        b["other_collision"][i] = other_collision
        b["tip_in_hole"][i] = tip_in_hole
        b["slip"][i] = slip
        b["ee_pos"][i] = np.nan if ee_pos is None else ee_pos
        b["ee_ref"][i] = np.nan if ee_ref is None else ee_ref
        b["q_ref"][i] = np.nan if q_ref is None else q_ref
        self._n = i + 1

    def solve(self, solve_t: float, solve_ms: float, sqp_iters: int = 0, qp_iters: int = 0,
              deadline_miss: bool = False, fallback: bool = False) -> None:
        """Record one MPC solve: sim time [s], wall time [ms], iterations, miss/fallback flags."""
        k = self._k
        b = self._solves
        if k == b["solve_t"].shape[0]:
            self._grow(b)
        b["solve_t"][k] = solve_t
        b["solve_ms"][k] = solve_ms
        b["sqp_iters"][k] = sqp_iters
        b["qp_iters"][k] = qp_iters
        b["deadline_miss"][k] = deadline_miss
        b["fallback"][k] = fallback
        self._k = k + 1

    def count(self, name: str, n: int = 1) -> None:
        """Add ``n`` to limit counter ``name`` (e.g. ``torque_clips``)."""
        self.limit_counters[name] = self.limit_counters.get(name, 0) + int(n)

    def __len__(self) -> int:
        return self._n

    def finish(self, meta: dict | None = None) -> RunLog:
        """Trimmed copy of what was recorded; ``meta`` is merged over the recorder's meta."""
        m = dict(self.meta)
        m.update(meta or {})
        steps = {k: a[: self._n].copy() for k, a in self._steps.items()}
        solves = {k: a[: self._k].copy() for k, a in self._solves.items()}
        pairs = None if self._pairs is None else self._pairs[: self._n].copy()
        return RunLog(**steps, **solves, limit_counters=dict(self.limit_counters), meta=m,
                      pair_clearance=pairs)

"""The deburring task of the paper for one hole, as a time-indexed schedule of references.

Phases (the paper's four, plus a retract):

0. trajectory following: the joint-space reference ``x_ref(t)`` (a prior sample, or the baseline
   interpolation) carries the arm from the start configuration to the pre-contact configuration;
1. pre-contact: the tool tip goes to ``standoff`` metres above the seat on the hole axis, tool axis
   along ``-n``, then down to ``approach_clearance`` above the seat (0: the seat; the controller's guarded insertion
   goes on from there until it feels the touch);
2. insertion: the normal force reference ramps to ``force`` (30 N) at ``force_rate`` [N/s];
3. deburring: circular passes, the tool axis tilted by each angle of ``tilts_deg`` (7.5 and 15 deg)
   away from ``-n`` and precessing once around it per ``pass_duration`` (5 s), the tip pivoting in
   the seat (so the flange traces a circle in a plane orthogonal to ``n``);
4. retract: the force reference ramps down and the tip lifts back to the stand-off point.

Transitions between phases are blended over ``blend`` seconds (a smoothstep), so that the weights
the OCP sees change smoothly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from deburr.models.scene import Hole, frame_from_axis
from deburr.ocp.phases import Phase

TRAJECTORY, PRE_CONTACT, INSERTION, DEBURRING, RETRACT = Phase  # the phases, by their short names


# [s] HoleTask.tabulate: a time this close to the table's grid reads the grid time's row
REF_TABLE_SNAP = 1e-9
POSTURE_TABLE_STEP = 1e-3  # [s] sampling of a task's tabulated deburring joint path (HoleTask.contact_posture)


def smoothstep(s: float) -> float:
    s = min(max(s, 0.0), 1.0)
    return s * s * (3.0 - 2.0 * s)


@dataclass(frozen=True)
class TaskTiming:
    approach: float = 3.0  # [s] trajectory following
    precontact: float = 1.5  # [s] to the stand-off point, then down to the seat
    insertion: float = 1.5  # [s]
    pass_duration: float = 5.0  # [s] per circular pass
    tilts_deg: tuple[float, ...] = (7.5, 15.0)  # [deg] tool tilt of each pass
    # [s] the tilt ramps in at the start of each pass (a smoothstep from the previous pass's tilt). Over 0.5 s the
    # 7.5 -> 15 deg ramp (peak 22 deg/s while precessing) bounced the tip off its seat at its end in 6 of the 19
    # failed trials of a Scenario 1 robustness campaign (72 trials, seed 0, ideal timing); over 1.5 s the four of
    # them rerun all kept their seat.
    tilt_ramp: float = 1.5
    retract: float = 1.5  # [s]
    blend: float = 0.3  # [s] phase-weight blending
    standoff: float = 0.03  # [m] pre-contact distance of the tip from the seat, along n
    # [m] the pre-contact descent ends this far above the seat, along n; the insertion then starts with the
    # controller's guarded move (MPCSettings.guard_speed) from there. 0 (the default): down to the seat. Measured with
    # 5 mm: Scenario 3's hole 1 (the part 1 mm higher than the model, the tip landing on the countersink's rim) was met
    # at 10 mm/s instead of pressed at 31 N, but still walked off the rim onto the plate; in the robustness campaign
    # two stiff worlds (contact x1.9 and x3) lost their seats that keep them with 0 (README, "Guarded insertion").
    approach_clearance: float = 0.0
    force: float = 30.0  # [N] normal force reference
    force_rate: float = 60.0  # [N/s] force ramp

    @property
    def deburring(self) -> float:
        return self.pass_duration * len(self.tilts_deg)

    @property
    def total(self) -> float:
        return self.approach + self.precontact + self.insertion + self.deburring + self.retract


@dataclass(frozen=True)
class TaskRef:
    """References at one instant."""

    phase: Phase  # the phase that holds at t
    prev_phase: Phase  # the phase blended from
    blend: float  # 0 = prev_phase weights, 1 = phase weights
    p_ref: np.ndarray  # (3,) tip position [m]
    R_ref: np.ndarray  # (3, 3) tool_to_world
    f_ref: float  # [N] normal force
    q_ref: np.ndarray  # (7,) joint reference [rad]
    v_ref: np.ndarray  # (7,) its velocity [rad/s]
    in_contact: bool  # the contact model is active (insertion, deburring, retract)


@dataclass
class HoleTask:
    """Schedule for one hole, starting at ``t0``.

    ``q_path`` (K, 7) with times ``t_path`` (K,) relative to t0 is the joint reference of the
    trajectory-following phase (it ends at the pre-contact configuration ``q_path[-1]``)."""

    hole: Hole
    tip_radius: float
    q_path: np.ndarray
    t_path: np.ndarray
    timing: TaskTiming = field(default_factory=TaskTiming)
    t0: float = 0.0
    tool_x: np.ndarray | None = None  # tool x axis at pre-contact (fixes the free rotation about n)
    # (passes, M) [deg]: the planned tilt of each pass at M azimuths evenly spaced over the circle from e1
    # (:func:`deburr.planning.passes.plan_passes`: what the posture reaches with its links clear of the scene);
    # the reference tilt is the smaller of it and the pass's nominal tilt. None: the nominal circles.
    tilt_limit_deg: np.ndarray | None = None
    # (passes, M, 7) [rad]: the joint path of the passes, the posture at each pass's planned tilt at the azimuths of
    # tilt_limit_deg (:attr:`deburr.planning.passes.PassPlan.q`), and (7,) the seated posture they start from
    # (``PassPlan.q_seated``): the joint reference of the insertion (the seated posture) and of the deburring (the path,
    # blended from the previous pass's over each tilt ramp, with its rate as the velocity reference). None: the
    # pre-contact configuration at rest, as in the other phases.
    pass_q: np.ndarray | None = None
    seated_q: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.n = np.asarray(self.hole.axis, float)
        self.seat = self.hole.seated_tip_center(self.tip_radius)
        r0 = frame_from_axis(-self.n)
        if self.tool_x is not None:
            x = self.tool_x - r0[:, 2] * (self.tool_x @ r0[:, 2])
            if np.linalg.norm(x) > 1e-6:
                x /= np.linalg.norm(x)
                r0 = np.column_stack([x, np.cross(r0[:, 2], x), r0[:, 2]])
        self.R0 = r0  # nominal tool_to_world: z along -n
        self.e1, self.e2 = r0[:, 0], r0[:, 1]  # in-plane directions of the hole
        tm = self.timing
        self.bounds = np.cumsum([0.0, tm.approach, tm.precontact, tm.insertion, tm.deburring, tm.retract])
        if self.tilt_limit_deg is not None:
            lim = np.asarray(self.tilt_limit_deg, dtype=float)
            if lim.ndim != 2 or lim.shape[0] != len(tm.tilts_deg) or lim.shape[1] < 2 or not np.all(np.isfinite(lim)):
                raise ValueError(f"tilt_limit_deg must be a finite ({len(tm.tilts_deg)}, M >= 2) array, got shape "
                                 f"{lim.shape}")
            self.tilt_limit_deg = lim
        if (self.pass_q is None) != (self.seated_q is None):
            raise ValueError("pass_q and seated_q come together")
        if self.pass_q is not None:
            pq, sq = np.asarray(self.pass_q, dtype=float), np.asarray(self.seated_q, dtype=float)
            if self.tilt_limit_deg is None or pq.shape != (*self.tilt_limit_deg.shape, 7) or sq.shape != (7,) \
                    or not (np.all(np.isfinite(pq)) and np.all(np.isfinite(sq))):
                raise ValueError(f"pass_q must be a finite (passes, M, 7) array on the azimuths of tilt_limit_deg and "
                                 f"seated_q a finite (7,) one, got shapes {pq.shape} and {sq.shape}")
            self.pass_q, self.seated_q = pq, sq
            # the deburring's joint path tabulated every POSTURE_TABLE_STEP (a controller step reads it by one linear
            # interpolation: 11 nodes in about a third of the time of the exact path)
            s_tab = np.arange(int(math.ceil(tm.deburring / POSTURE_TABLE_STEP)) + 2) * POSTURE_TABLE_STEP
            self._posture_table = self.contact_posture_exact(np.full(s_tab.shape, int(DEBURRING)), s_tab)

    @property
    def has_contact_posture(self) -> bool:
        """The task carries a joint path for its contact phases (``pass_q``)."""
        return self.pass_q is not None

    def contact_posture(self, phase: np.ndarray, s_phase: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(q_ref (M, 7), v_ref (M, 7)) of the contact phases from ``pass_q``, at the instants ``s_phase`` [s] into
        their ``phase`` (INSERTION or DEBURRING, int arrays), as :meth:`contact_posture_exact` gives them, the
        deburring's read from its table (linear interpolation every POSTURE_TABLE_STEP)."""
        s_phase = np.asarray(s_phase, dtype=float)
        M = s_phase.shape[0]
        q, v = np.empty((M, 7)), np.zeros((M, 7))
        q[:] = self.seated_q
        deb = np.asarray(phase) == DEBURRING
        if deb.any():
            Q, V = self._posture_table
            x = np.clip(s_phase[deb] / POSTURE_TABLE_STEP, 0.0, Q.shape[0] - 1)
            i = np.minimum(x.astype(int), Q.shape[0] - 2)
            a = (x - i)[:, None]
            q[deb] = Q[i] + a * (Q[i + 1] - Q[i])
            v[deb] = V[i] + a * (V[i + 1] - V[i])
        return q, v

    def contact_posture_exact(self, phase: np.ndarray, s_phase: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(q_ref (M, 7), v_ref (M, 7)) of the contact phases from ``pass_q``, at the instants ``s_phase`` [s] into
        their ``phase`` (INSERTION or DEBURRING, int arrays): the seated posture at rest in the insertion; in the
        deburring the path at each pass's azimuth (periodic linear interpolation between the samples), blended from
        the previous pass's (the seated posture before the first) with the tilt ramp's smoothstep."""
        tm = self.timing
        s_phase = np.asarray(s_phase, dtype=float)
        M = s_phase.shape[0]
        q, v = np.tile(self.seated_q, (M, 1)), np.zeros((M, 7))
        deb = np.asarray(phase) == DEBURRING
        if not deb.any():
            return q, v
        k, s_pass, phi = self._pass_clock(s_phase[deb])
        m = self.pass_q.shape[1]
        j, j1, a = _periodic_samples(phi, m)
        a = a[:, None]
        rate = m / tm.pass_duration  # [samples/s]

        def path(kk):
            lo, hi = self.pass_q[kk, j], self.pass_q[kk, j1]
            return (1.0 - a) * lo + a * hi, (hi - lo) * rate

        q_cur, v_cur = path(k)
        q_prev, v_prev = path(np.maximum(k - 1, 0))
        first = (k == 0)[:, None]
        q_prev, v_prev = np.where(first, self.seated_q, q_prev), np.where(first, 0.0, v_prev)
        r = np.clip(s_pass / tm.tilt_ramp, 0.0, 1.0)
        b = _smoothstep_v(r)[:, None]  # the tilt ramp's blend (_tilt_deg), and its rate
        db = np.where(s_pass < tm.tilt_ramp, 6.0 * r * (1.0 - r) / tm.tilt_ramp, 0.0)[:, None]
        q[deb] = q_prev + b * (q_cur - q_prev)
        v[deb] = v_prev + b * (v_cur - v_prev) + db * (q_cur - q_prev)
        return q, v

    def pass_tilts(self, k: np.ndarray, phi: np.ndarray) -> np.ndarray:
        """[deg] The tilt of pass ``k`` (int array, -1: before the first pass, 0 deg) at azimuth ``phi`` [rad]: the
        nominal tilt, truncated by ``tilt_limit_deg`` (periodic linear interpolation over the azimuth)."""
        k, phi = np.asarray(k, dtype=int), np.asarray(phi, dtype=float)
        nominal = np.concatenate([[0.0], np.asarray(self.timing.tilts_deg, dtype=float)])[k + 1]
        if self.tilt_limit_deg is None:
            return nominal
        lim = self.tilt_limit_deg
        j, j1, a = _periodic_samples(phi, lim.shape[1])
        kk = np.maximum(k, 0)
        planned = (1.0 - a) * lim[kk, j] + a * lim[kk, j1]
        return np.where(k < 0, 0.0, np.minimum(nominal, planned))

    def _tilt_deg(self, s_deb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(tilt [deg], azimuth [rad]) of the tool, ``s_deb`` [s] into the deburring phase: each pass ramps from the
        previous pass's tilt (at the same azimuth) to its own over ``tilt_ramp`` and precesses once around n."""
        k, s_pass, phi = self._pass_clock(s_deb)
        prev, cur = self.pass_tilts(k - 1, phi), self.pass_tilts(k, phi)
        return prev + (cur - prev) * _smoothstep_v(s_pass / self.timing.tilt_ramp), phi

    def _pass_clock(self, s_deb: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(pass index, seconds into that pass, azimuth [rad]) ``s_deb`` [s] into the deburring phase."""
        tm = self.timing
        s_deb = np.asarray(s_deb, dtype=float)
        k = np.minimum((s_deb // tm.pass_duration).astype(int), len(tm.tilts_deg) - 1)
        s_pass = s_deb - k * tm.pass_duration
        return k, s_pass, 2.0 * math.pi * s_pass / tm.pass_duration

    @property
    def duration(self) -> float:
        return float(self.bounds[-1])

    def phase_at(self, t: float) -> Phase:
        s = t - self.t0
        k = int(np.searchsorted(self.bounds, s, side="right") - 1)
        return Phase(min(max(k, 0), RETRACT))

    def _q_ref(self, s: float) -> tuple[np.ndarray, np.ndarray]:
        """Joint reference (position, velocity) at ``s`` seconds into the task: linear between
        waypoints (velocity = the segment's slope), held at rest beyond the ends."""
        tp = self.t_path
        if s <= tp[0]:
            return self.q_path[0].copy(), np.zeros(self.q_path.shape[1])
        if s >= tp[-1]:
            return self.q_path[-1].copy(), np.zeros(self.q_path.shape[1])
        k = int(np.searchsorted(tp, s, side="right")) - 1
        h = tp[k + 1] - tp[k]
        a = (s - tp[k]) / h
        return (1.0 - a) * self.q_path[k] + a * self.q_path[k + 1], (self.q_path[k + 1] - self.q_path[k]) / h

    def tilted(self, tilt: float, phi: float) -> np.ndarray:
        """tool_to_world tilted by ``tilt`` [rad] about the in-plane axis at azimuth ``phi`` [rad] from e1 (no spin
        about the hole axis); the vectorised twin is :func:`_rotations_about`."""
        k_axis = math.cos(phi) * self.e1 + math.sin(phi) * self.e2
        return pin.exp3(tilt * k_axis) @ self.R0

    def tilt_rotation(self, s_deb: float) -> np.ndarray:
        """tool_to_world during deburring, ``s_deb`` seconds into the deburring phase."""
        tilt_deg, phi = self._tilt_deg(np.array([s_deb]))
        return self.tilted(math.radians(float(tilt_deg[0])), float(phi[0]))

    def _retract_tilt_deg(self, s_ret: np.ndarray) -> np.ndarray:
        """[deg] The tilt ``s_ret`` [s] into the retract: from where the last pass ended (its tilt at azimuth 0, the
        tilt axis e1) down to upright over ``tilt_ramp`` (a step to upright kicked the arm: Scenario 2, hole 4, joint 4
        at 1.27 x its speed limit at the start of the retract)."""
        tm = self.timing
        last = self.pass_tilts(np.array([len(tm.tilts_deg) - 1]), np.array([0.0]))[0]
        return last * (1.0 - _smoothstep_v(np.asarray(s_ret, dtype=float) / tm.tilt_ramp))

    def pass_index(self, t: float) -> int:
        """Index of the circular pass under way at t (-1 outside the deburring phase)."""
        if self.phase_at(t) != DEBURRING:
            return -1
        s_deb = t - self.t0 - self.bounds[DEBURRING]
        return min(int(s_deb // self.timing.pass_duration), len(self.timing.tilts_deg) - 1)

    def at(self, t: float) -> TaskRef:
        tm = self.timing
        s = t - self.t0
        phase = self.phase_at(t)
        s_phase = s - self.bounds[phase]
        blend = smoothstep(s_phase / tm.blend) if phase > TRAJECTORY else 1.0
        prev = Phase(max(phase - 1, TRAJECTORY))
        standoff_point = self.seat + tm.standoff * self.n
        R = self.R0
        f = 0.0
        if phase == TRAJECTORY:
            p = standoff_point
        elif phase == PRE_CONTACT:
            # hold the stand-off point for the first half, then descend to approach_clearance above the seat
            down = smoothstep((s_phase - 0.5 * tm.precontact) / (0.5 * tm.precontact))
            p = standoff_point + (self.seat + tm.approach_clearance * self.n - standoff_point) * down
        elif phase == INSERTION:
            p = self.seat.copy()
            f = min(tm.force, tm.force_rate * s_phase)
        elif phase == DEBURRING:
            p = self.seat.copy()
            f = tm.force
            R = self.tilt_rotation(s_phase)
        else:
            f = max(0.0, tm.force - tm.force_rate * s_phase)
            R = self.tilted(math.radians(float(self._retract_tilt_deg(np.array([s_phase]))[0])), 0.0)
            lift = smoothstep((s_phase - tm.force / tm.force_rate) / max(tm.retract - tm.force / tm.force_rate, 1e-3))
            p = self.seat + (standoff_point - self.seat) * lift
        in_contact = phase in (INSERTION, DEBURRING) or (phase == RETRACT and f > 0.0)
        if self.pass_q is not None and phase in (INSERTION, DEBURRING):
            q_ref, v_ref = (a[0] for a in self.contact_posture(np.array([int(phase)]), np.array([s_phase])))
        else:
            q_ref, v_ref = self._q_ref(s)
        return TaskRef(phase, prev, blend, p, R, f, q_ref, v_ref, in_contact)

    def at_many(self, ts) -> "TaskRefs":
        """:meth:`at` at every time of ``ts`` (M,) as arrays, vectorised (row k equals ``at(ts[k])``). After
        :meth:`tabulate`, times on its grid read the table's rows instead."""
        table = getattr(self, "_ref_table", None)
        if table is not None:
            step, i0, refs = table
            ts = np.asarray(ts, dtype=float).reshape(-1)
            x = ts / step
            k = np.rint(x)
            idx = k.astype(np.int64) - i0
            if np.all(np.abs(x - k) <= REF_TABLE_SNAP / step) and idx.min() >= 0 and idx.max() < len(refs.f_ref):
                return refs.take(idx)
        return _at_many(self, ts)

    def at_grid(self, t: float, dt: float, m: int) -> "TaskRefs":
        """:meth:`at_many` at the m times t + k dt (k = 0 .. m-1), as a controller's nodes ask. After :meth:`tabulate`,
        where t and dt fall on the table's grid (within REF_TABLE_SNAP over the m times), the table's rows by one
        strided slice, checked with scalars (the closed loop of Scenario 2's hole 1, 11 nodes: 0.04 ms a step at the
        median against at_many's 0.09 ms, most of it array checks); otherwise at_many's."""
        table = getattr(self, "_ref_table", None)
        if table is not None and m > 0:
            step, i0, refs = table
            x, s = t / step, dt / step
            k, stride = round(x), round(s)
            a = k - i0
            b = a + stride * (m - 1)
            tol = REF_TABLE_SNAP / step
            if (stride >= 1 and abs(x - k) + (m - 1) * abs(s - stride) <= tol and a >= 0 and b < len(refs.f_ref)):
                return refs.take(slice(a, b + 1, stride))
        return self.at_many(t + dt * np.arange(m))

    def tabulate(self, step: float, margin: float = 1.0) -> None:
        """Compute :meth:`at_many` once on the grid of multiples of ``step`` [s] (absolute time) from ``t0`` to
        ``margin`` [s] past the task's end (a controller's last horizons reach past it): afterwards at_many reads
        the rows of times within REF_TABLE_SNAP of that grid (exactly the grid time's references) and computes any
        other. A controller whose node times fall on the physics step's grid then builds its references by one
        indexing instead of the vectorised evaluation (11 nodes: 0.15 ms in a Scenario 2 step). About 30 floats per
        row (a 25 s task at 1 ms: 6 MB)."""
        if not (math.isfinite(step) and step > 0):
            raise ValueError(f"tabulate: step must be > 0 [s], got {step!r}")
        i0 = int(math.floor(self.t0 / step))
        i1 = int(math.ceil((self.t0 + self.duration + margin) / step))
        self._ref_table = (float(step), i0, _at_many(self, np.arange(i0, i1 + 1) * step))


@dataclass(frozen=True)
class TaskRefs:
    """References at M instants (the vectorised :class:`TaskRef`; row k is ``HoleTask.at(ts[k])``)."""

    phase: np.ndarray  # (M,) int, Phase values
    prev_phase: np.ndarray  # (M,) int
    blend: np.ndarray  # (M,)
    p_ref: np.ndarray  # (M, 3) [m]
    R_ref: np.ndarray  # (M, 3, 3) tool_to_world
    f_ref: np.ndarray  # (M,) [N]
    q_ref: np.ndarray  # (M, 7) [rad]
    v_ref: np.ndarray  # (M, 7) [rad/s]
    in_contact: np.ndarray  # (M,) bool

    def __len__(self) -> int:
        return int(self.f_ref.shape[0])

    def take(self, idx) -> "TaskRefs":
        """The rows ``idx`` (an index array or a slice; copies either way)."""
        if isinstance(idx, slice):
            return TaskRefs(*(a[idx].copy() for a in (self.phase, self.prev_phase, self.blend, self.p_ref, self.R_ref,
                                                       self.f_ref, self.q_ref, self.v_ref, self.in_contact)))
        return TaskRefs(self.phase[idx], self.prev_phase[idx], self.blend[idx], self.p_ref[idx], self.R_ref[idx],
                        self.f_ref[idx], self.q_ref[idx], self.v_ref[idx], self.in_contact[idx])

    def replaced(self, **changes) -> "TaskRefs":
        """A copy with the fields ``changes`` replaced: dataclasses.replace without its per-call field machinery
        (about 17 us a call on the project's machine; a controller step makes up to four)."""
        unknown = changes.keys() - self.__dict__.keys()
        if unknown:
            raise TypeError(f"TaskRefs has no field {sorted(unknown)[0]!r}")
        new = object.__new__(TaskRefs)
        new.__dict__.update(self.__dict__)
        new.__dict__.update(changes)
        return new

    def row(self, k: int) -> TaskRef:
        """Row k as a :class:`TaskRef`."""
        return TaskRef(Phase(int(self.phase[k])), Phase(int(self.prev_phase[k])), float(self.blend[k]),
                       self.p_ref[k].copy(), self.R_ref[k].copy(), float(self.f_ref[k]), self.q_ref[k].copy(),
                       self.v_ref[k].copy(), bool(self.in_contact[k]))


def _periodic_samples(phi: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(j, j + 1 mod m, weight of j + 1) of the azimuths ``phi`` [rad] among m samples evenly spaced over the circle
    from 0: the periodic linear interpolation of a per-azimuth array."""
    x = np.mod(phi, 2.0 * math.pi) / (2.0 * math.pi) * m
    j = np.floor(x).astype(int) % m
    return j, (j + 1) % m, x - np.floor(x)


def _smoothstep_v(s: np.ndarray) -> np.ndarray:
    s = np.clip(s, 0.0, 1.0)
    return s * s * (3.0 - 2.0 * s)


_I = np.eye(3)
_TRAJ, _PRE, _INS, _DEB, _RET = (int(p) for p in Phase)


def _rotations_about(u: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """(M, 3, 3) rotations by ``angle`` (M,) [rad] about the unit axes ``u`` (M, 3) or (3,):
    exp3(angle u) = cos I + sin [u]x + (1 - cos) u u^T (Rodrigues)."""
    angle = np.asarray(angle, dtype=float)
    u = np.broadcast_to(np.asarray(u, dtype=float), (angle.shape[0], 3))
    c, sn = np.cos(angle)[:, None, None], np.sin(angle)[:, None, None]
    ux = np.zeros((u.shape[0], 3, 3))
    ux[:, 0, 1], ux[:, 0, 2], ux[:, 1, 2] = -u[:, 2], u[:, 1], -u[:, 0]
    ux[:, 1, 0], ux[:, 2, 0], ux[:, 2, 1] = u[:, 2], -u[:, 1], u[:, 0]
    return c * _I + sn * ux + (1.0 - c) * (u[:, :, None] * u[:, None, :])


def _at_many(self: "HoleTask", ts) -> TaskRefs:
    """:meth:`HoleTask.at` at every time of ``ts`` (M,), as arrays (no per-instant Python loop). The times may come
    in any order; each phase's rows are computed at once."""
    tm = self.timing
    s = np.asarray(ts, dtype=float).reshape(-1) - self.t0
    M = s.shape[0]
    phase = np.clip(np.searchsorted(self.bounds, s, side="right") - 1, _TRAJ, _RET)
    s_phase = s - self.bounds[phase]
    blend_ = _smoothstep_v(s_phase / tm.blend)
    blend_[phase == _TRAJ] = 1.0
    prev = np.maximum(phase - 1, _TRAJ)
    standoff_point = self.seat + tm.standoff * self.n
    p = np.empty((M, 3))
    f = np.zeros(M)
    R = np.empty((M, 3, 3))
    R[:] = self.R0
    in_contact = np.zeros(M, dtype=bool)
    for ph in np.unique(phase):
        sel = phase == ph
        sp = s_phase[sel]
        if ph == _TRAJ:
            p[sel] = standoff_point
        elif ph == _PRE:
            down = _smoothstep_v((sp - 0.5 * tm.precontact) / (0.5 * tm.precontact))
            p[sel] = standoff_point + down[:, None] * (self.seat + tm.approach_clearance * self.n - standoff_point)
        elif ph == _INS:
            p[sel] = self.seat
            f[sel] = np.minimum(tm.force, tm.force_rate * sp)
            in_contact[sel] = True
        elif ph == _DEB:
            p[sel] = self.seat
            f[sel] = tm.force
            in_contact[sel] = True
            tilt_deg, phi = self._tilt_deg(sp)
            tilt = np.radians(tilt_deg)
            u = np.cos(phi)[:, None] * self.e1 + np.sin(phi)[:, None] * self.e2
            R[sel] = _rotations_about(u, tilt) @ self.R0
        else:
            fr = np.maximum(0.0, tm.force - tm.force_rate * sp)
            f[sel] = fr
            R[sel] = _rotations_about(self.e1, np.radians(self._retract_tilt_deg(sp))) @ self.R0
            in_contact[sel] = fr > 0.0
            lift = _smoothstep_v((sp - tm.force / tm.force_rate) / max(tm.retract - tm.force / tm.force_rate, 1e-3))
            p[sel] = self.seat + lift[:, None] * (standoff_point - self.seat)
    # joint reference: linear between waypoints, held at rest beyond the ends
    tp, qp = self.t_path, self.q_path
    if s.min() >= tp[-1]:  # past the path (every contact phase): the final configuration at rest
        q_ref = np.empty((M, qp.shape[1]))
        q_ref[:] = qp[-1]
        v_ref = np.zeros((M, qp.shape[1]))
    else:
        kseg = np.clip(np.searchsorted(tp, s, side="right") - 1, 0, max(len(tp) - 2, 0))
        if len(tp) >= 2:
            h = tp[kseg + 1] - tp[kseg]
            a = ((s - tp[kseg]) / h)[:, None]
            q_ref = (1.0 - a) * qp[kseg] + a * qp[kseg + 1]
            v_ref = (qp[kseg + 1] - qp[kseg]) / h[:, None]
        else:
            q_ref, v_ref = np.tile(qp[0], (M, 1)), np.zeros((M, qp.shape[1]))
        before, after = s <= tp[0], s >= tp[-1]
        q_ref[before], v_ref[before] = qp[0], 0.0
        q_ref[after], v_ref[after] = qp[-1], 0.0
    if self.pass_q is not None:
        sel = (phase == _INS) | (phase == _DEB)
        if sel.any():
            q_ref[sel], v_ref[sel] = self.contact_posture(phase[sel], s_phase[sel])
    return TaskRefs(phase, prev, blend_, p, R, f, q_ref, v_ref, in_contact)

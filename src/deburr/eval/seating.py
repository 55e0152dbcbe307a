"""The slip and pass-completion rule of one hole, from the seat classification of every physics step.

Pure bookkeeping (no simulator): the closed loop feeds one :class:`SeatSample` per physics step and reads
the verdicts; tests feed constructed sequences.

* the tip is *seated* on a step when the world classifies it in its hole (touching the countersink,
  nothing else, centre within the lateral tolerance of the axis), *off its seat* when it has left the
  axis or lost the countersink;
* a **slip** is any episode of at least ``slip_min_s`` (20 ms) in a row off the seat, during the phases
  where the tip must stay seated, after it was first seated there (a tip still sliding into its seat has
  not slipped out; a single bounce on the stiff seat shorter than that is not a slip);
* a **pass is complete** only when the tip was seated on at least ``pass_fraction`` (95 %) of its
  steps; ``seated_fraction`` is reported per pass.
"""

from __future__ import annotations

from dataclasses import dataclass

SLIP_MIN_S = 0.02  # [s] shortest time off the seat that counts as a slip
# [s] the tip must be in its seat this long after the later of the insertion's start and its first touch of the
# countersink in a contact phase (the insertion's guarded move touches the seat some 0.5 s into the phase: a bounce
# as it settled then counted as a slip when the time ran from the phase start alone)
SEAT_SETTLE_S = 0.5
PASS_SEATED_FRACTION = 0.95  # [-] share of a pass the tip must be seated for the pass to count


@dataclass(frozen=True)
class SeatSample:
    must_be_seated: bool  # the task expects the tip in its seat now (insertion settled, deburring)
    seated: bool  # the world classifies the tip in its hole
    off_seat: bool  # the tip left the axis or lost the countersink
    pass_index: int | None = None  # the deburring pass under way, None outside the passes


class SeatMonitor:
    """Slip episodes and per-pass seated fractions of one hole."""

    def __init__(self, dt: float, n_passes: int, slip_min_s: float = SLIP_MIN_S,
                 pass_fraction: float = PASS_SEATED_FRACTION):
        if not (dt > 0 and n_passes >= 0 and slip_min_s > 0 and 0 < pass_fraction <= 1):
            raise ValueError("SeatMonitor needs dt > 0, n_passes >= 0, slip_min_s > 0 and 0 < pass_fraction <= 1")
        self.dt = float(dt)
        self.n_passes = int(n_passes)
        self.slip_min_steps = max(1, int(round(slip_min_s / dt)))
        self.pass_fraction = float(pass_fraction)
        self.seated_once = False
        self._run = 0  # steps off the seat in a row
        self.episodes: list[tuple[int, int]] = []  # (first step, length in steps) of every slip episode
        self._step = 0
        self._seated = [0] * self.n_passes
        self._total = [0] * self.n_passes

    def update(self, s: SeatSample) -> None:
        if s.must_be_seated and s.seated:
            self.seated_once = True
        if s.must_be_seated and self.seated_once and s.off_seat:
            self._run += 1
            if self._run == self.slip_min_steps:
                self.episodes.append((self._step - self._run + 1, self._run))
            elif self._run > self.slip_min_steps:
                first, _ = self.episodes[-1]
                self.episodes[-1] = (first, self._run)
        else:
            self._run = 0
        p = s.pass_index
        if p is not None and 0 <= p < self.n_passes:
            self._total[p] += 1
            self._seated[p] += int(s.seated)
        self._step += 1

    @property
    def slipped(self) -> bool:
        return len(self.episodes) > 0

    @property
    def seated_fraction(self) -> list[float]:
        """Per pass: share of its steps with the tip seated (nan for a pass that never ran)."""
        return [self._seated[p] / self._total[p] if self._total[p] else float("nan") for p in range(self.n_passes)]

    @property
    def passes_complete(self) -> list[bool]:
        return [bool(self._total[p] and self._seated[p] >= self.pass_fraction * self._total[p])
                for p in range(self.n_passes)]

    @property
    def all_passes_complete(self) -> bool:
        return self.n_passes > 0 and all(self.passes_complete)

    @classmethod
    def from_sequence(cls, samples, dt: float, n_passes: int, **kw) -> "SeatMonitor":
        mon = cls(dt, n_passes, **kw)
        for s in samples:
            mon.update(s)
        return mon


def must_be_seated(in_contact_phase: bool, t: float, t_insertion: float, t_touch: float | None,
                   settle: float = SEAT_SETTLE_S) -> bool:
    """Whether the task expects the tip in its seat at ``t`` [s]: in a contact phase (insertion, deburring), ``settle``
    after the later of the insertion's start ``t_insertion`` and the tip's first touch of its countersink ``t_touch``
    (None: not touched yet; then from the insertion's start alone)."""
    if not in_contact_phase:
        return False
    t_from = t_insertion if t_touch is None else max(t_insertion, t_touch)
    return t - t_from > settle

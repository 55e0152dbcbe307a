"""The slip and pass-completion rule on constructed per-step sequences (1 ms steps)."""

import numpy as np

from deburr.eval.seating import SEAT_SETTLE_S, SeatMonitor, SeatSample, must_be_seated

DT = 0.001


def seq(off_pattern, pass_index=0, n_settle=50):
    """n_settle seated steps, then one step per entry of off_pattern (True: off the seat)."""
    out = [SeatSample(True, True, False, pass_index) for _ in range(n_settle)]
    out += [SeatSample(True, not off, bool(off), pass_index) for off in off_pattern]
    return out


def test_chattering_off_the_seat_is_a_slip():
    pattern = ([False] * 40 + [True] * 40) * 10  # 40 ms off in every 80 ms
    mon = SeatMonitor.from_sequence(seq(pattern), DT, n_passes=1)
    assert mon.slipped
    assert len(mon.episodes) == 10 and all(n == 40 for _, n in mon.episodes)
    assert not mon.all_passes_complete


def test_a_single_short_bounce_is_not_a_slip():
    pattern = [False] * 200 + [True] * 10 + [False] * 800
    mon = SeatMonitor.from_sequence(seq(pattern), DT, n_passes=1)
    assert not mon.slipped
    assert mon.seated_fraction[0] > 0.95 and mon.all_passes_complete


def test_twenty_ms_off_is_a_slip_nineteen_is_not():
    assert SeatMonitor.from_sequence(seq([True] * 20 + [False] * 100), DT, 1).slipped
    assert not SeatMonitor.from_sequence(seq([True] * 19 + [False] * 100), DT, 1).slipped


def test_seated_94_percent_is_an_incomplete_pass():
    n = 1000
    off = np.zeros(n, dtype=bool)
    off[np.arange(0, n, 16)[:60] + 5] = True  # 60 single-step bounces: 6 % off, none a slip
    samples = [SeatSample(True, True, False, None)] * 10 + [SeatSample(True, not o, bool(o), 0) for o in off]
    mon = SeatMonitor.from_sequence(samples, DT, n_passes=1)
    assert not mon.slipped
    assert abs(mon.seated_fraction[0] - 0.94) < 1e-12
    assert mon.passes_complete == [False]


def test_not_seated_yet_is_not_a_slip_and_unrun_pass_is_incomplete():
    # sliding into the seat (never seated) is not a slip; the second pass never ran
    samples = [SeatSample(True, False, True, 0) for _ in range(100)] + [SeatSample(True, True, False, 0)] * 900
    mon = SeatMonitor.from_sequence(samples, DT, n_passes=2)
    assert not mon.slipped
    assert mon.seated_fraction[0] == 0.9 and np.isnan(mon.seated_fraction[1])
    assert mon.passes_complete == [False, False]


def test_off_seat_outside_the_seated_phases_is_ignored():
    samples = seq([False] * 10) + [SeatSample(False, False, True, None)] * 100
    assert not SeatMonitor.from_sequence(samples, DT, 1).slipped


def test_the_seat_is_required_from_the_later_of_the_insertion_start_and_the_first_touch():
    t_ins = 10.0
    assert not must_be_seated(False, t_ins + 5.0, t_ins, t_ins + 0.1)  # outside the contact phases: never
    # not touched yet: from the insertion's start alone
    assert not must_be_seated(True, t_ins + SEAT_SETTLE_S - 1e-3, t_ins, None)
    assert must_be_seated(True, t_ins + SEAT_SETTLE_S + 1e-3, t_ins, None)
    # the guarded move touches 0.5 s into the insertion: the settling time runs from the touch
    touch = t_ins + 0.5
    assert not must_be_seated(True, touch + SEAT_SETTLE_S - 1e-3, t_ins, touch)
    assert must_be_seated(True, touch + SEAT_SETTLE_S + 1e-3, t_ins, touch)
    # a touch before the insertion (pressing at the end of the pre-contact descent): from the insertion's start
    assert must_be_seated(True, t_ins + SEAT_SETTLE_S + 1e-3, t_ins, t_ins - 0.2)

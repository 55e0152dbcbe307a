"""Task-phase weights: each phase changes exactly the weights the paper says it does."""

from dataclasses import fields

import pytest

from deburr.models.errors import ConfigError
from deburr.ocp import phases
from deburr.ocp.phases import (DEBURRING_WEIGHTS, INSERTION_WEIGHTS, PHASE_WEIGHTS, PRE_CONTACT_WEIGHTS,
                               TRAJECTORY_WEIGHTS, Phase, PhaseWeights, blend)


def changed(a: PhaseWeights, b: PhaseWeights) -> set[str]:
    return {f.name for f in fields(a) if getattr(a, f.name) != getattr(b, f.name)}


def test_trajectory_following_tracks_state_only():
    w = TRAJECTORY_WEIGHTS
    assert w.state_q > 0 and w.state_v > 0
    for name in ("position", "position_terminal", "orientation", "orientation_terminal", "normal_force",
                 "normal_force_terminal", "tangential_force", "tangential_force_terminal", "force_rate"):
        assert getattr(w, name) == 0.0, name


def test_pre_contact_raises_pose_and_lowers_state_reference():
    assert changed(TRAJECTORY_WEIGHTS, PRE_CONTACT_WEIGHTS) == {
        "position", "position_terminal", "orientation", "orientation_terminal", "state_q", "state_v",
        "state_terminal_scale"}
    assert PRE_CONTACT_WEIGHTS.position > 0 and PRE_CONTACT_WEIGHTS.orientation > 0
    assert PRE_CONTACT_WEIGHTS.state_q < TRAJECTORY_WEIGHTS.state_q
    assert PRE_CONTACT_WEIGHTS.state_v < TRAJECTORY_WEIGHTS.state_v
    assert PRE_CONTACT_WEIGHTS.normal_force == 0 and PRE_CONTACT_WEIGHTS.tangential_force == 0
    assert PRE_CONTACT_WEIGHTS.force_rate == 0  # no contact yet: the force-rate cost is a contact-phase term


def test_insertion_builds_force_keeps_orientation_and_drops_configuration():
    assert changed(PRE_CONTACT_WEIGHTS, INSERTION_WEIGHTS) == {
        "normal_force", "normal_force_terminal", "tangential_force", "tangential_force_terminal", "state_q",
        "position", "position_terminal", "orientation_terminal", "force_rate"}
    assert INSERTION_WEIGHTS.normal_force > 0 and INSERTION_WEIGHTS.tangential_force > 0
    assert INSERTION_WEIGHTS.orientation == PRE_CONTACT_WEIGHTS.orientation > 0
    assert INSERTION_WEIGHTS.state_q == 0.0


def test_deburring_tracks_circle_with_force_and_tangential_suppression():
    assert changed(INSERTION_WEIGHTS, DEBURRING_WEIGHTS) == {"position", "position_terminal", "tangential_force",
                                             "tangential_force_terminal"}
    assert DEBURRING_WEIGHTS.position > INSERTION_WEIGHTS.position
    assert DEBURRING_WEIGHTS.normal_force > 0 and DEBURRING_WEIGHTS.tangential_force > 0 and DEBURRING_WEIGHTS.orientation > 0
    assert DEBURRING_WEIGHTS.state_q == 0.0


def test_published_starting_values():
    # running weights are cost rates [1/s]: the published values are the cost of one 20 ms node
    node = 0.02
    # force weights: the published ones; the force-rate cost sets the force loop's speed (see phases.py)
    assert DEBURRING_WEIGHTS.normal_force * node == pytest.approx(0.01)
    assert DEBURRING_WEIGHTS.normal_force_terminal == pytest.approx(0.05)
    assert DEBURRING_WEIGHTS.tangential_force * node == pytest.approx(0.05)
    assert INSERTION_WEIGHTS.tangential_force * node == pytest.approx(0.1)
    # force rate: at least the published 6e-7 per 20 ms node (the rate 3e-5 s/N^2), in every contact phase
    assert phases.FORCE_RATE >= 6e-7 / node
    for ph in (Phase.INSERTION, Phase.DEBURRING, Phase.RETRACT):
        assert PHASE_WEIGHTS[ph].force_rate == phases.FORCE_RATE
    for ph in (Phase.TRAJECTORY, Phase.PRE_CONTACT):
        assert PHASE_WEIGHTS[ph].force_rate == 0.0
    assert DEBURRING_WEIGHTS.position * node == pytest.approx(65.0) and DEBURRING_WEIGHTS.position_terminal == 100.0
    assert DEBURRING_WEIGHTS.orientation * node == pytest.approx(20.0) and DEBURRING_WEIGHTS.control * node == pytest.approx(1e-4)
    # tracking weight (see phases.py), not posture regularisation
    assert TRAJECTORY_WEIGHTS.state_q * node == pytest.approx(10.0)
    # terminal state weights: the running rates over one 20 ms node, as before the rates; trajectory
    # following: over a Scenario 1 horizon (the cost-to-go a 30 ms horizon lacks, see phases.py)
    assert DEBURRING_WEIGHTS.state_terminal_scale == pytest.approx(node)
    assert TRAJECTORY_WEIGHTS.state_terminal_scale == pytest.approx(0.3)
    assert set(PHASE_WEIGHTS) == set(Phase)  # every phase has its weights
    # the retract: the force ramps down as it ramped up, then the lift gets the pre-contact terminal pose weights
    retract, pre = PHASE_WEIGHTS[Phase.RETRACT], PHASE_WEIGHTS[Phase.PRE_CONTACT]
    assert retract.position_terminal == pre.position_terminal and retract.orientation_terminal == pre.orientation_terminal
    for name in ("position", "orientation", "normal_force", "normal_force_terminal", "tangential_force", "state_v",
                 "control", "force_rate"):
        assert getattr(retract, name) == getattr(INSERTION_WEIGHTS, name)


def test_blend_is_smooth_and_hits_the_ends():
    a, b = PRE_CONTACT_WEIGHTS, INSERTION_WEIGHTS
    assert blend(a, b, 0.0) == a and blend(a, b, 1.0) == b
    mid = blend(a, b, 0.5)
    assert mid.normal_force == pytest.approx(0.5 * (a.normal_force + b.normal_force))
    vals = [blend(a, b, s / 20).normal_force for s in range(21)]
    assert all(y >= x for x, y in zip(vals, vals[1:]))
    # zero slope at both ends (smoothstep)
    assert blend(a, b, 1e-3).normal_force - a.normal_force < 1e-4 * b.normal_force
    with pytest.raises(ConfigError, match="blend"):
        blend(a, b, 1.5)


def test_bad_weight_is_rejected():
    with pytest.raises(ConfigError, match="position"):
        PhaseWeights(position=-1.0)

"""The native (C++) twin of an OCP node, and the glue that keeps it equal to the Python one.

The Python objects (:mod:`deburr.ocp.residuals`, :mod:`deburr.ocp.constraints`) stay the source of the parameters:
:func:`native_twin` builds the C++ model of a Python :class:`~deburr.contact.action.SoftContactActionModel` (same
terms, same order) and :func:`push_params` copies the Python terms' current weights, references and bounds into it.
"""

from __future__ import annotations

import numpy as np

from deburr.native import (CollisionSet, LinkedDynamics, NativeDynamics, SoftContactActionModel, _native,
                           native_dynamics, push_dynamics)
from deburr.ocp.constraints import CollisionConstraint, JointLimitConstraint, TorqueLimitConstraint
from deburr.ocp.residuals import (
    ForceRateResidual,
    GravityControlResidual,
    NormalForceResidual,
    OrientationResidual,
    StateResidual,
    TangentialForceResidual,
    TipPositionResidual,
)

__all__ = ["LinkedDynamics", "native_twin", "push_dynamics", "push_params"]

_COST_KINDS = {
    TipPositionResidual: _native.COST_POSITION,
    OrientationResidual: _native.COST_ORIENTATION,
    NormalForceResidual: _native.COST_NORMAL_FORCE,
    TangentialForceResidual: _native.COST_TANGENTIAL_FORCE,
    StateResidual: _native.COST_STATE,
    GravityControlResidual: _native.COST_GRAVITY_CONTROL,
    ForceRateResidual: _native.COST_FORCE_RATE,
}
_CONSTRAINT_KINDS = {
    TorqueLimitConstraint: _native.CON_TORQUE,
    JointLimitConstraint: _native.CON_JOINT,
    CollisionConstraint: _native.CON_COLLISION,
}


def _collision_set(con: CollisionConstraint, cache: dict) -> CollisionSet:
    key = (id(con.gm), tuple((p[2], p[3], p[5]) for p in con.pairs))
    if key not in cache:
        cs = CollisionSet(con.gm)
        for _, _, idx, ga, _, robot_first in con.pairs:
            cs.add_pair(int(idx), int(ga), bool(robot_first))
        cache[key] = cs
    return cache[key]


def native_twin(model, ndyn: NativeDynamics | None = None, collision_cache: dict | None = None):
    """The C++ model equal to the Python :class:`~deburr.contact.action.SoftContactActionModel` ``model``.

    ``ndyn`` (shared by the nodes of one problem) defaults to a new twin of ``model.dynamics``. Raises TypeError
    on a term or constraint that has no native counterpart.
    """
    ndyn = native_dynamics(model.dynamics) if ndyn is None else ndyn
    cache = {} if collision_cache is None else collision_cache
    cost_kinds = []
    for term in model.costs:
        kind = _COST_KINDS.get(type(term))
        if kind is None:
            raise TypeError(f"no native counterpart of cost term {type(term).__name__}")
        cost_kinds.append(kind)
    con_kinds, collision = [], None
    for con in model.constraints:
        kind = _CONSTRAINT_KINDS.get(type(con))
        if kind is None:
            raise TypeError(f"no native counterpart of constraint {type(con).__name__}")
        if kind == _native.CON_COLLISION:
            if collision is not None:
                raise TypeError("the native model takes at most one collision constraint per node")
            collision = _collision_set(con, cache)
        con_kinds.append(kind)
    nmodel = SoftContactActionModel(ndyn, float(model.dt), bool(model.terminal), cost_kinds, con_kinds, collision)
    push_params(model, nmodel)
    return nmodel


def _cost_ref(term) -> np.ndarray:
    if isinstance(term, TipPositionResidual):
        return np.asarray(term.p_ref, dtype=float).reshape(3)
    if isinstance(term, OrientationResidual):
        return np.asarray(term.R_ref, dtype=float).reshape(9)  # row-major
    if isinstance(term, NormalForceResidual):
        return np.concatenate([np.asarray(term.n, dtype=float).reshape(3), [float(term.f_ref)]])
    if isinstance(term, TangentialForceResidual):
        return np.asarray(term.n, dtype=float).reshape(3)
    if isinstance(term, StateResidual):
        return np.asarray(term.x_ref, dtype=float).reshape(-1)
    return np.zeros(0)


def push_params(model, nmodel) -> None:
    """Copy the current weights, references and constraint bounds of Python ``model`` into C++ ``nmodel``."""
    for i, term in enumerate(model.costs):
        nmodel.set_cost_params(i, np.asarray(term.weight, dtype=float), _cost_ref(term))
    if model.constraints:
        lb = np.concatenate([np.asarray(c.lb, dtype=float) for c in model.constraints])
        ub = np.concatenate([np.asarray(c.ub, dtype=float) for c in model.constraints])
        nmodel.set_bounds(lb, ub)

"""The native (C++) twin of an OCP node, and the glue that keeps it equal to the Python one.

The Python objects (:mod:`deburr.ocp.residuals`, :mod:`deburr.ocp.constraints`) stay the source of the parameters:
:func:`native_twin` builds the C++ model of a Python :class:`~deburr.contact.action.SoftContactActionModel` (same
terms, same order) and :func:`push_params` copies the Python terms' current weights, references and bounds into it.
"""

from __future__ import annotations

import numpy as np

from deburr.native import (CollisionSet, LinkedDynamics, NativeDynamics, SoftContactActionModel, _native,
                           native_dynamics, push_dynamics)
from deburr.ocp.constraints import (CollisionConstraint, FrictionConeConstraint, JointLimitConstraint,
                                    TorqueLimitConstraint)
from deburr.ocp.residuals import COST_TERMS

__all__ = ["LinkedDynamics", "native_twin", "push_bounds", "push_dynamics", "push_params", "push_slots"]

_COST_KINDS = {cls: getattr(_native, cls.native_kind) for cls in COST_TERMS}  # the registry's C++ kinds
_CONSTRAINT_KINDS = {
    TorqueLimitConstraint: _native.CON_TORQUE,
    JointLimitConstraint: _native.CON_JOINT,
    CollisionConstraint: _native.CON_COLLISION,
    FrictionConeConstraint: _native.CON_FRICTION_CONE,
}


def _collision_set(con: CollisionConstraint, cache: dict) -> CollisionSet:
    """The C++ collision set of ``con``: one per (geometry model, fixed pairs, number of slots), shared by the
    nodes of a problem, so that one :func:`push_slots` reassigns the slots of every node at once."""
    fixed = tuple((e[2], e[3], e[5]) for e in con.slots[: con.n_fixed])
    key = (id(con.gm), fixed, con.n_slots)
    if key not in cache:
        cs = CollisionSet(con.gm)
        for idx, ga, robot_first in fixed:
            cs.add_pair(int(idx), int(ga), bool(robot_first))
        cs.add_slots(int(con.n_slots))
        cache[key] = cs
    cs = cache[key]
    push_slots(con, cs)
    return cs


def push_slots(con: CollisionConstraint, cs: CollisionSet) -> None:
    """Copy the pair held by each assignable slot of Python ``con`` into the C++ set ``cs``."""
    for k in range(con.n_fixed, con.ng):
        e = con.slots[k]
        if e is None:
            cs.clear_slot(k)
        else:
            cs.set_slot(k, int(e[2]), int(e[3]), bool(e[5]))


def push_bounds(model, nmodel) -> None:
    """Copy the constraint bounds of Python ``model`` into C++ ``nmodel``."""
    if model.constraints:
        lb = np.concatenate([np.asarray(c.lb, dtype=float) for c in model.constraints])
        ub = np.concatenate([np.asarray(c.ub, dtype=float) for c in model.constraints])
        nmodel.set_bounds(lb, ub)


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
    if any(isinstance(c, FrictionConeConstraint) for c in model.constraints):
        # the cone's row count is its number of pyramid faces (0: the kind fixes it)
        dims = [c.ng if isinstance(c, FrictionConeConstraint) else 0 for c in model.constraints]
        nmodel = SoftContactActionModel(ndyn, float(model.dt), bool(model.terminal), cost_kinds, con_kinds, collision,
                                        dims)
    else:
        nmodel = SoftContactActionModel(ndyn, float(model.dt), bool(model.terminal), cost_kinds, con_kinds, collision)
    push_params(model, nmodel)
    return nmodel


def push_params(model, nmodel) -> None:
    """Copy the current weights, references and constraint bounds of Python ``model`` into C++ ``nmodel``."""
    for i, term in enumerate(model.costs):
        nmodel.set_cost_params(i, np.asarray(term.weight, dtype=float), term.native_ref())
    for i, con in enumerate(model.constraints):
        if isinstance(con, FrictionConeConstraint):
            nmodel.set_constraint_matrix(i, np.asarray(con.A, dtype=float))
    push_bounds(model, nmodel)

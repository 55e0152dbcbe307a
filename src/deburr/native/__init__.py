"""Python side of the native (C++) soft-contact dynamics.

The compiled module :mod:`deburr.native._native` (sources in ``csrc/``) implements the soft-contact dynamics and the
action model with every cost term and constraint of :mod:`deburr.ocp`, as a ``crocoddyl.ActionModelAbstract``. This
package sits below :mod:`deburr.ocp` and knows only the dynamics: :class:`LinkedDynamics` is the Python dynamics that
pushes its parameters (contact on/off, normal, anchor) to the C++ dynamics each time one is set. Building the C++
twin of an OCP node (which cost term maps to which C++ kind) is :mod:`deburr.ocp.native_twin`'s job.
"""

from __future__ import annotations

import crocoddyl  # noqa: F401  (registers the base classes the native ones derive from)
import mim_solvers  # noqa: F401  (after crocoddyl: registers SolverCSQP, which FastCSQP derives from)
import numpy as np
import pinocchio  # noqa: F401

from deburr.contact.soft import SoftContactDynamics
from deburr.native import _native
from deburr.native._native import CollisionSet, SoftContactActionData, SoftContactActionModel
from deburr.native._native import ControllerStep, SignedDistanceResidual
from deburr.native._native import SoftContactDynamics as NativeDynamics

__all__ = ["CollisionSet", "ControllerStep", "LinkedDynamics", "SignedDistanceResidual", "NativeDynamics", "SoftContactActionData", "SoftContactActionModel",
           "native_dynamics", "push_dynamics"]


def native_dynamics(dyn: SoftContactDynamics) -> NativeDynamics:
    """The C++ dynamics of a Python one (same robot model, frame and contact dimension), parameters pushed."""
    ndyn = NativeDynamics(dyn.model, int(dyn.frame_id), int(dyn.m))
    push_dynamics(dyn, ndyn)
    return ndyn


def push_dynamics(dyn: SoftContactDynamics, ndyn: NativeDynamics) -> None:
    """Copy K, B (in use), kappa, the unit normal, the anchor and tau_ext of ``dyn`` into ``ndyn``."""
    ndyn.set_params(np.asarray(dyn.K, dtype=float), np.asarray(dyn.B, dtype=float), float(dyn.kappa),
                    np.asarray(dyn.n, dtype=float), np.asarray(dyn.anchor, dtype=float))
    ndyn.tau_ext = np.asarray(dyn.tau_ext, dtype=float)


class LinkedDynamics(SoftContactDynamics):
    """Python soft-contact dynamics whose every set_* also updates its C++ twin ``self.native``."""

    def __init__(self, *args, **kwargs):
        self.native = None
        super().__init__(*args, **kwargs)
        self.native = native_dynamics(self)

    def _push(self) -> None:
        if getattr(self, "native", None) is not None:
            push_dynamics(self, self.native)

    def set_normal(self, n) -> None:
        super().set_normal(n)
        self._push()

    def set_contact_active(self, active: bool) -> None:
        super().set_contact_active(active)
        self._push()

    def set_anchor(self, p_c) -> None:
        super().set_anchor(p_c)
        self._push()

    def set_tau_ext(self, tau) -> None:
        super().set_tau_ext(tau)
        if getattr(self, "native", None) is not None:
            self.native.tau_ext = np.asarray(self.tau_ext, dtype=float)

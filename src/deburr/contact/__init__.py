"""Soft-contact force-feedback dynamics (1D/3D) and the integrated action model."""

from deburr.contact.action import SoftContactActionModel
from deburr.contact.soft import ContactParams, NodeContext, SoftContactDynamics

__all__ = ["ContactParams", "NodeContext", "SoftContactActionModel", "SoftContactDynamics"]

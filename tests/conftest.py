"""Fixtures shared by every test package."""

import pytest

from deburr.models.robot import build_robot


@pytest.fixture(scope="session")
def robot():
    """The Panda with the project's tool (Pinocchio model, collision capsules, limits)."""
    return build_robot()

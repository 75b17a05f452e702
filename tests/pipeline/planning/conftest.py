"""Fixtures shared by the planning tests."""

import pytest

from pipeline.robot.model import load_default_robot


@pytest.fixture(scope="module")
def robot():
    """The project's xArm 7 on the mecanum base, as the planner loads it."""
    return load_default_robot()

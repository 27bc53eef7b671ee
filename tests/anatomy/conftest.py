"""Shared simulated two-segment sessions (module-scoped: the chain simulator takes seconds)."""

from __future__ import annotations

import pytest

from omotion.simulation.chain import simulate_chain


@pytest.fixture(scope="session")
def leg():
    """A 110 s right leg (calibration, walking, sitting), typical sensors, default mountings (±30°)
    and soft tissue.
    """
    return simulate_chain(duration_s=110.0, seed=1)


@pytest.fixture(scope="session")
def leg_cal(leg):
    from omotion.anatomy import calibrate_joint

    return calibrate_joint(leg.recordings["thigh"], leg.recordings["shank"])

"""Shared fixtures: small campaigns whose kernels are compiled once in the test process.

Worker processes are forked (not spawned) so that they inherit the compiled numba kernels:
a spawned worker compiles them again, which takes tens of seconds.
"""

from __future__ import annotations

import pytest

from sim.campaign import CampaignConfig

#: Short runs: 4 simulated seconds (about 40 steps) each.
SMALL = CampaignConfig(runs=6, seed=5, duration=4.0)


@pytest.fixture(scope="session")
def small_config() -> CampaignConfig:
    return SMALL

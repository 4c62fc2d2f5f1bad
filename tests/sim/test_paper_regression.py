"""The paper's three scenarios give the results they gave before the redesign.

Reference values: ``ltv-mpc simulate NAME --no-plots --json -`` on commit 767827a (the last
commit before the library redesign of issues 13-18), osqp. What must not move on
``solver="osqp"``, the reproduction's solver: θ updates, messages, rendezvous and touchdown
times (exact: they are sample times), the landing offset (within 1 mm; the plant's RK4 now
shares the controller's arithmetic, which moves the offset by less than 1e-9 m).

The scenarios' own solver is the default, ``osqp_ipm``.

On the interior-point backends (``ipm``, and ``osqp_ipm``: OSQP, and the interior point for
the QPs OSQP does not solve within its iteration budget, held while OSQP keeps leaving them to
it) the scenarios must land on the
platform after rendezvous with θ updates within 2 of OSQP's (issue 16's criterion for its tail
candidates). They solve the hard QPs to 1e-6 where OSQP stops at 1e-3, and follow the near-exact
QP's closed loop more closely: ``wind-no-terminal`` then sends 23 updates, as OSQP at 1e-6 and
Clarabel do (docs/tuning.md).
"""

from __future__ import annotations

import pytest

from sim.runner import run_scenario
from sim.scenario import builtin

#: name: (theta updates, messages sent, rendezvous time s, touchdown time s, landing offset m)
REFERENCE = {
    "nominal": (0, 0, 3.3, 3.5, 0.045196757676160916),
    "wind": (22, 22, 6.6, 6.7, 0.005266577894659455),
    "wind-no-terminal": (24, 24, 6.7, 6.8, 0.003906559360703626),
}


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(REFERENCE))
def test_paper_scenario_unchanged(name: str) -> None:
    s = run_scenario(builtin(name), solver="osqp").summary
    updates, messages, rendezvous, touchdown, offset = REFERENCE[name]
    assert (s["theta_updates"], s["messages_sent"]) == (updates, messages)
    assert s["rendezvous"] and s["rendezvous_time"] == pytest.approx(rendezvous, abs=1e-9)
    assert s["landed"] and s["touchdown_time"] == pytest.approx(touchdown, abs=1e-9)
    assert s["landing_offset_xy"] == pytest.approx(offset, abs=1e-3)


@pytest.mark.slow
@pytest.mark.parametrize("solver", ["ipm", "osqp_ipm"])
@pytest.mark.parametrize("name", sorted(REFERENCE))
def test_paper_scenario_on_the_interior_point_keeps_its_events(name: str, solver: str) -> None:
    s = run_scenario(builtin(name), solver=solver).summary
    updates = REFERENCE[name][0]
    assert abs(s["theta_updates"] - updates) <= 2
    assert s["rendezvous"] and s["landed"] and s["rendezvous_time"] <= s["touchdown_time"]
    assert s["outcome"] == "landed" and s["fallback_steps"] == 0

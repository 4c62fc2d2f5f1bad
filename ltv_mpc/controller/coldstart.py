"""The conic cold start: a Clarabel MPC that converges the first plan of a cutting-plane backend.

Far from the terminal set, cutting planes converge too slowly for the cold-start SQP; an
interior-point backend with the exact cone converges it in a few iterations. The converged plan
then seeds the real-time loop of the chosen backend. With
``MPCOptions.delegate_out_of_reach`` the same delegate also takes the real-time steps while the
previous plan's terminal slack is positive (the set out of reach).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import replace
from typing import TYPE_CHECKING

from ltv_mpc.controller.plan import Plan
from ltv_mpc.models.base import FloatArray

if TYPE_CHECKING:  # typing only: the delegate is an MPC built by the caller's factory
    from ltv_mpc.controller.mpc import MPC


class ConicColdStart:
    """Wraps the delegate MPC, built on first use by ``factory``.

    Parameters
    ----------
    factory
        Builds the delegate (same model, weights and terminal set, the conic backend).
    """

    def __init__(self, factory: Callable[[], MPC]) -> None:
        self._factory = factory
        self._delegate: MPC | None = None

    @property
    def delegate(self) -> MPC:
        """The delegate MPC (built now if it was not yet)."""
        if self._delegate is None:
            self._delegate = self._factory()
        return self._delegate

    def seed(self, x0: FloatArray, theta: FloatArray, alpha: float) -> Plan:
        """The converged cold-start plan (its ``timing["total"]`` is the cold start's cost).

        Only the delegate's memory is reset: its workspace is the one ``MPC.reset()`` (or its
        build) left.
        """
        delegate = self.delegate
        delegate.forget()
        return delegate.solve(x0, theta, alpha=alpha)

    def step(self, owner: MPC, x0: FloatArray, theta: FloatArray, alpha: float,
             t_start: float) -> Plan:
        """One real-time step of ``owner`` taken by the delegate (the set out of reach).

        With the exact-penalty slack active the terminal multiplier equals ``slack_weight``;
        for a large weight ADMM then needs hundreds to thousands of iterations, where the
        interior-point delegate solves the same step (exact cone, same reference) in about
        ten. Back on the owner's backend as soon as the plan reaches the set (slack zero).
        """
        delegate = self.delegate
        delegate.forget(inputs=owner.memory.inputs,
                        nominal_terminal=owner.memory.nominal_terminal)
        plan = delegate.solve(x0, theta, alpha=alpha)
        owner.memory.inputs = plan.inputs
        owner.memory.nominal_terminal = plan.nominal_states[-1]
        owner.memory.slack = plan.terminal.slack
        timing = dict(plan.timing)
        timing["total"] = 1e3 * (time.perf_counter() - t_start)
        return replace(plan, timing=timing, solver=delegate.solver)

    def reset(self) -> None:
        """Reset the delegate, if it was built."""
        if self._delegate is not None:
            self._delegate.reset()

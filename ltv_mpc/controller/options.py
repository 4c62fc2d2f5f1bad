"""The numerical options of :class:`ltv_mpc.controller.MPC`."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from numbers import Real
from typing import Any

from ltv_mpc.errors import bad_value, check_fields

#: The terminal modes of ``MPC(terminal=...)``.
TERMINAL_MODES = ("ellipsoid", "polytope", "none")

#: The values of ``MPCOptions.cold_start_solver`` besides a backend name.
_AUTO = "auto"

#: The values of ``MPCOptions.state_bounds``.
STATE_BOUND_MODES = ("recover", "hard", "soft")


@dataclass(frozen=True, kw_only=True)
class MPCOptions:
    """Numerical options of :class:`MPC` (all keyword-only, all with documented defaults).

    Parameters
    ----------
    trust_region
        Half-width of the input trust region as a fraction of each input's range.
    proximal
        Weight of ``||u - u_ref||^2`` at real-time steps (0: none).
    sqp_iterations
        Linearizations per real-time step.
    cold_start_iterations
        Maximum SQP iterations of the cold start.
    cold_start_proximal
        Proximal weight of the cold-start SQP.
    cold_start_tolerance
        Cold start converged when ``max |u_new - u_ref|`` over the horizon, relative to each
        input's range, is below this and the prediction gap is below ``gap_tolerance``.
    gap_tolerance
        Prediction-gap tolerance of the cold start, in metres.
    polytope_facets
        Facets of the inner polygon of each norm constraint (pure QP backends).
    terminal_facets
        Facets per coordinate pair of the terminal inner polytope (``terminal="polytope"``).
    n_cuts
        Preallocated cutting-plane rows (``terminal="ellipsoid"`` on QP backends).
    cut_tolerance
        Accepted relative violation of the ellipsoid by a cut-plane solution
        (``distance <= (alpha + s)(1 + cut_tolerance)``, ``s`` the exact-penalty slack).
    max_cut_resolves
        Extra warm-started solves per QP for cuts at a real-time step.
    cold_start_cut_resolves
        The same during the cold start (which must converge, so it may spend more).
    cold_start_solver
        Backend of the cold-start SQP. ``"auto"``: Clarabel (exact cones) when the terminal set
        is the ellipsoid and the real-time backend is a pure QP solver, whose cutting planes
        converge too slowly for a cold start far from the set; otherwise the backend itself.
        The converged cold-start plan then seeds the real-time loop of the chosen backend. The
        same delegate also takes the real-time steps while the previous plan's terminal slack
        is positive (the set out of reach) if ``delegate_out_of_reach``; ``Plan.solver`` says
        which backend produced each plan.
    delegate_out_of_reach
        Hand the real-time steps with the terminal set out of reach to the conic delegate.
        Off by default: with ``slack_weight = 50`` OSQP takes them itself in tens of iterations,
        faster than an interior-point step.
    soft_terminal
        Whether the terminal constraint has the exact-penalty slack (recommended).
    slack_weight
        Linear cost of the slack. It must exceed the terminal constraint's multiplier for the
        penalty to be exact (the slack zero whenever the set is reachable); the cut multipliers
        of the quadcopter's reachable steps peaked at 9.4 (``nominal``) and 10.1 (``wind``).
        Much larger weights make
        the out-of-reach QP nearly a linear programme in the slack, on which ADMM needs
        hundreds to thousands of iterations.
    max_fallbacks
        Consecutive fallbacks after which the warm start is forgotten.
    state_bounds
        ``"recover"`` (default): each step solves the hard QP (the state bounds as
        constraints, no extra variables); when it fails, or when the measured state already
        breaks a state bound (after a gust), the step solves the *soft* QP instead, whose state
        bounds carry exact-penalty slacks, in a second workspace set up with the controller.
        ``"hard"``: never the soft QP (a failed QP is a fallback). ``"soft"``: always the soft
        QP (the second workspace's own mode).
    state_slack_weight
        Linear cost of each state-bound slack of the soft QP, per unit of the bound. Above the
        multipliers of the state rows it makes the penalty exact (the slacks zero whenever the
        hard problem is feasible) and the plan return inside the bounds as fast as the inputs
        allow.
    bound_margin
        Whether the QP's state bounds are tightened by the backend's primal tolerance
        (``Backend.bound_margin``), so that the plans themselves keep inside the bounds. Off by
        default: the first input is corrected on the plant's flow in any case
        (:mod:`ltv_mpc.controller.bounds`), which holds the bounds on the plant, and the
        tightening moves the plans wherever a bound is active (the paper's ``wind``: its
        final theta by 5 cm, docs/tuning.md, "Hard bounds").
    deviations
        Whether the backends solve the QP in deviations from the step's reference
        (``QPProblem.origin``) rather than in absolute coordinates, the terminal slack
        measured from one that the reference meets (cuts and polytope; the cone's stays
        absolute). No row value then grows with the distance from the origin of the state
        space, so a solver's relative tolerance means the same 1 km away as near the target,
        and OSQP's plans far away keep the bounds to about its tolerance instead of a
        fraction of the distance. The tolerance is then tighter, too: OSQP needs more
        iterations everywhere, many more on some far problems (docs/tuning.md, "Hard
        bounds"). The bounds hold on the plant either way.
    time_budget_ms
        Hard budget of one real-time step, in milliseconds, from the call of
        :meth:`MPC.solve` to the end of its last QP solve (``None``: no budget). Every solve of
        the step, the cut re-solves included, shares it: a solve that would start past it does
        not start, OSQP and Clarabel get the time left as their own time limit, and a result
        that arrives past it (other backends have no time limit) is not used. The step then
        applies the fallback (shifted plan and terminal feedback) with status ``time_limit``.
        (OSQP stopped by its limit with an iterate within its inaccurate tolerance reports
        ``solved_inaccurate``, which is used, as at its iteration limit.) The budget bounds
        the solves, not the plan's read-out or the fallback's rollout after them (tens of
        microseconds). The cold start (first call, or the first after :meth:`MPC.reset`) has
        no budget.
    """

    trust_region: float = 0.25
    proximal: float = 0.0
    sqp_iterations: int = 1
    cold_start_iterations: int = 60
    cold_start_proximal: float = 0.5
    cold_start_tolerance: float = 1e-3
    gap_tolerance: float = 1e-3
    polytope_facets: int = 8
    terminal_facets: int = 8
    n_cuts: int = 12
    cut_tolerance: float = 0.01
    max_cut_resolves: int = 4
    cold_start_cut_resolves: int = 20
    cold_start_solver: str = "auto"
    soft_terminal: bool = True
    slack_weight: float = 50.0
    max_fallbacks: int = 5
    delegate_out_of_reach: bool = False
    state_bounds: str = "recover"
    state_slack_weight: float = 1000.0
    bound_margin: bool = False
    deviations: bool = False
    time_budget_ms: float | None = None

    def __post_init__(self) -> None:
        check_fields(self, ("trust_region", "slack_weight", "cold_start_tolerance",
                            "gap_tolerance", "cut_tolerance"), "positive")
        check_fields(self, ("proximal", "cold_start_proximal"), "nonnegative")
        check_fields(self, ("sqp_iterations", "cold_start_iterations", "n_cuts",
                            "max_fallbacks"), "count")
        check_fields(self, ("max_cut_resolves", "cold_start_cut_resolves"), "count0")
        budget = self.time_budget_ms
        if budget is not None and (isinstance(budget, bool) or not isinstance(budget, Real)
                                   or not 0 < float(budget) < math.inf):
            raise bad_value("time_budget_ms", budget,
                            "a positive finite number of milliseconds, or None (no budget)")
        for name in ("soft_terminal", "delegate_out_of_reach"):
            if not isinstance(getattr(self, name), bool):
                raise bad_value(name, getattr(self, name), "true or false")

        if not isinstance(self.cold_start_solver, str) or not self.cold_start_solver:
            raise bad_value("cold_start_solver", self.cold_start_solver,
                            f"{_AUTO!r} or a solver name")
        _check_bound_options(self)


def _check_bound_options(options: MPCOptions) -> None:
    """The fields of the state bounds (``state_bounds``, ``state_slack_weight``,
    ``bound_margin``, ``deviations``)."""
    if options.state_bounds not in STATE_BOUND_MODES:
        raise bad_value("state_bounds", options.state_bounds,
                        f"one of {', '.join(STATE_BOUND_MODES)}")
    check_fields(options, ("state_slack_weight",), "positive")
    for name in ("bound_margin", "deviations"):
        if not isinstance(getattr(options, name), bool):
            raise bad_value(name, getattr(options, name), "true or false")


def options_from(value: MPCOptions | Mapping[str, Any] | None) -> MPCOptions:
    """``MPCOptions`` from itself, a mapping of its fields, or ``None`` (the defaults).

    Raises
    ------
    ConfigError
        On an unknown field, a bad value, or a value that is neither.
    """
    if value is None:
        return MPCOptions()
    if isinstance(value, MPCOptions):
        return value
    if not isinstance(value, Mapping):
        raise bad_value("options", value, "an MPCOptions or a mapping of its fields")
    known = set(MPCOptions.__dataclass_fields__)
    unknown = sorted(str(key) for key in set(value) - known)
    if unknown:
        raise bad_value("options", unknown[0], f"one of {', '.join(sorted(known))}")
    return MPCOptions(**dict(value))

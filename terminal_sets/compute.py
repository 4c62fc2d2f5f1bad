"""The public entry point: validated, cached computation of an agent's terminal ingredients."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from ltv_mpc.errors import ConfigError, bad_value
from ltv_mpc.models.base import Model
from ltv_mpc.validation import weight_matrix
from terminal_sets import cache
from terminal_sets.alpha import (
    VARIANTS,
    alpha_bar_bisection,
    constraint_radii,
    decrease_problem,
    r1_radius,
)
from terminal_sets.ingredients import (
    TerminalIngredients,
    kappa_bound,
    lqr_gain,
    lyapunov_weight,
    stabilizability,
    steady_state_linearization,
)

DEFAULT_N_STARTS = 16


def resolve_kappa(kappa: float | None, kappa_fraction: float, bound: float) -> float:
    """The decay rate: ``kappa`` if given, else ``kappa_fraction * bound``, checked in range.

    Raises
    ------
    ConfigError
        If ``kappa`` is outside ``[0, bound)`` or ``kappa_fraction`` outside ``[0, 1)``.
    """
    if kappa is None:
        fraction = float(kappa_fraction)
        if not (np.isfinite(fraction) and 0.0 <= fraction < 1.0):
            raise bad_value("kappa_fraction", kappa_fraction, "a value in [0, 1)")
        return fraction * bound
    value = float(kappa)
    if not (np.isfinite(value) and 0.0 <= value < bound):
        raise bad_value("kappa", kappa, f"a value in [0, {bound:.6g}) (1/s)")
    return value


def compute_terminal_ingredients(model: Model, Q: ArrayLike, R: ArrayLike, *,
                                 kappa: float | None = None, kappa_fraction: float = 0.9,
                                 variant: str = "full", seed: int = 0,
                                 n_starts: int = DEFAULT_N_STARTS,
                                 use_cache: bool = True) -> TerminalIngredients:
    """Terminal ingredients ``(K, P, kappa, r1, alpha_bar)`` of ``model`` (Lemma 1).

    ``K`` is the LQR gain of the linearization at the steady state of ``theta = 0`` (both models
    are translation-invariant), ``P`` solves the shifted Lyapunov equation, ``r1`` is the radius
    of the constraints (:func:`terminal_sets.alpha.constraint_radii`) and ``alpha_bar`` the
    largest ``r <= r1`` on which the decrease condition of ``variant`` holds
    (:mod:`terminal_sets.alpha` states both conditions).

    Parameters
    ----------
    model
        The vehicle model.
    Q
        State weight, shape (nx, nx), symmetric positive definite.
    R
        Input weight, shape (nu, nu), symmetric positive definite.
    kappa
        Decay rate, 1/s, in ``[0, -max Re eig(A + B K))``; default ``kappa_fraction`` of that
        bound.
    kappa_fraction
        Fraction of the bound used when ``kappa`` is ``None``, in ``[0, 1)``.
    variant
        ``"full"`` (``dV_f/dt <= -||d||_{Q*}^2``) or ``"half"`` (the paper's
        ``dV_f/dt <= -1/2 ||d||_{Q*}^2``).
    seed
        Seed of the sample points of the decrease search.
    n_starts
        Number of local searches per radius, >= 1.
    use_cache
        Read and write the in-process and on-disk caches (:mod:`terminal_sets.cache`).

    Returns
    -------
    TerminalIngredients
        With read-only arrays; ``margins`` holds the decrease maximum at ``alpha_bar``
        (``"decrease_max"``, <= 0) and the radius of every constraint (``"radius:<name>"``).

    Raises
    ------
    ConfigError
        On a bad weight, ``kappa``, ``kappa_fraction``, ``variant``, ``seed`` or ``n_starts``
        (:class:`~ltv_mpc.errors.DimensionError` for a wrong shape).
    """
    Qm = weight_matrix("Q", Q, model.nx)
    Rm = weight_matrix("R", R, model.nu)
    if variant not in VARIANTS:
        raise bad_value("variant", variant, f"one of {', '.join(map(repr, VARIANTS))}")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise bad_value("seed", seed, "a non-negative integer")
    if isinstance(n_starts, bool) or not isinstance(n_starts, int | np.integer) or n_starts < 1:
        raise bad_value("n_starts", n_starts, "an integer >= 1")
    check = stabilizability(model)
    if not check.stabilizable:
        raise ConfigError(f"{model.kind}: {check.reason}, so it has no terminal ingredients; "
                          "expected a stabilizable model (or terminal=\"none\" in MPC)")
    key = cache.cache_key(model, Qm, Rm, kappa=kappa, kappa_fraction=kappa_fraction,
                          variant=variant, seed=int(seed), n_starts=int(n_starts))
    if use_cache and (hit := cache.load(key)) is not None:
        return hit
    A, B = steady_state_linearization(model)
    K = lqr_gain(model, Qm, Rm)
    bound = kappa_bound(A, B, K)
    kappa_value = resolve_kappa(kappa, kappa_fraction, bound)
    P = lyapunov_weight(A, B, K, Qm, Rm, kappa_value)
    radii = constraint_radii(model, K, P)
    binding = r1_radius(radii)
    if not np.isfinite(binding.radius):
        raise ConfigError(f"{model.kind}: no state or input constraint bounds the terminal set; "
                          "expected at least one finite bound")
    problem = decrease_problem(model, K, P, Qm, Rm, kappa_value, variant)
    alpha_bar, maximum = alpha_bar_bisection(problem, binding.radius, seed=int(seed),
                                             n_starts=int(n_starts))
    margins = {"decrease_max": maximum.value}
    margins.update({f"radius:{entry.name}": entry.radius for entry in radii})
    result = cache.frozen_ingredients(
        kind=model.kind, K=K, P=P, kappa=kappa_value, kappa_bound=bound, r1=binding.radius,
        alpha_bar=alpha_bar,
        binding_constraint=binding.name if alpha_bar >= binding.radius else "decrease",
        margins=margins)
    if use_cache:
        cache.store(key, result)
    return result

"""Ellipsoidal terminal sets ``{x : ||x - x_bar||_P <= alpha}``, their cuts and inner polytopes."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ltv_mpc.errors import ConfigError

FloatArray = NDArray[np.float64]


def p_norm(d: FloatArray, P: FloatArray) -> FloatArray:
    """``||d||_P = sqrt(d^T P d)`` over the last axis of ``d``."""
    return np.sqrt(np.maximum(np.einsum("...i,ij,...j->...", d, P, d), 0.0))


def whitening(P: FloatArray) -> FloatArray:
    """``W`` with ``||d||_P = ||W d||``, i.e. ``W^T W = P`` (``W = L^T`` for ``P = L L^T``)."""
    return np.linalg.cholesky(P).T


def tangent_cut(d: FloatArray, P: FloatArray) -> FloatArray | None:
    """Normal ``g = P e`` of the tangent plane at the boundary point in the direction of ``d``.

    With ``e = d / ||d||_P`` the half-space ``g^T d' <= alpha`` contains the ellipsoid
    ``||d'||_P <= alpha`` for every ``alpha`` (Cauchy-Schwarz: ``e^T P d' <= ||d'||_P``) and
    touches it at ``alpha e``. Returns ``None`` for ``d = 0`` (no direction).
    """
    norm = float(p_norm(d, P))
    if norm <= 1e-12:
        return None
    return P @ (d / norm)


@dataclass(frozen=True, kw_only=True)
class InnerPolytope:
    """A polytope ``{d : H d <= alpha h}`` contained in ``{d : ||d||_P <= alpha}``.

    Built in whitened coordinates ``w = W d / alpha`` as a product of regular polygons on pairs
    of coordinates (and an interval for an odd one out), with the radii that maximize the volume
    of the product of disks inside the unit ball. The polygons are inscribed in their disks, so
    the product lies in the ball whatever ``alpha``.

    Attributes
    ----------
    H
        Facet normals in state coordinates, shape (n_facets, nx).
    h
        Offsets for ``alpha = 1``, shape (n_facets,).
    volume_ratio
        Volume of the polytope divided by that of the ellipsoid (exact, closed form).
    """

    H: FloatArray
    h: FloatArray
    volume_ratio: float


def product_radii(n: int) -> tuple[int, int, float, float]:
    """Pairs, singles and the radii of the volume-maximizing product of disks in the unit n-ball.

    With ``g2`` disks of radius ``rho`` and ``g1`` intervals of half-width ``c``,
    ``g2 rho^2 + g1 c^2 = 1``; the Lagrange conditions give ``rho^2 = 1/lambda`` and
    ``c^2 = 1/(2 lambda)`` with ``lambda = g2 + g1 / 2``.
    """
    g2, g1 = n // 2, n % 2
    lam = g2 + g1 / 2.0
    return g2, g1, math.sqrt(1.0 / lam), math.sqrt(1.0 / (2.0 * lam))


def inner_polytope(P: FloatArray, facets_per_pair: int = 8) -> InnerPolytope:
    """Inner polytope of the ellipsoid ``||d||_P <= alpha`` (scaled by alpha in the rows).

    Parameters
    ----------
    P
        Symmetric positive-definite weight, shape (nx, nx).
    facets_per_pair
        Facets of the polygon on each pair of whitened coordinates (even, >= 4).

    Returns
    -------
    InnerPolytope
        Rows ``H d <= alpha h`` and the exact volume ratio.
    """
    if facets_per_pair < 4 or facets_per_pair % 2:
        raise ConfigError(
            f"terminal_facets: got {facets_per_pair!r}, expected an even integer >= 4")
    nx = P.shape[0]
    W = whitening(P)
    g2, g1, rho, c = product_radii(nx)
    m = facets_per_pair
    angles = (np.arange(m) + 0.5) * 2.0 * np.pi / m
    normals = np.column_stack([np.cos(angles), np.sin(angles)])
    rows: list[FloatArray] = []
    offsets: list[float] = []
    for i in range(g2):
        for nrm in normals:
            rows.append(nrm[0] * W[2 * i] + nrm[1] * W[2 * i + 1])
            offsets.append(rho * math.cos(math.pi / m))
    if g1:
        rows.extend([W[-1], -W[-1]])
        offsets.extend([c, c])
    polygon_area = 0.5 * m * rho**2 * math.sin(2.0 * math.pi / m)
    volume = polygon_area**g2 * (2.0 * c) ** g1
    ball = math.pi ** (nx / 2.0) / math.gamma(nx / 2.0 + 1.0)
    return InnerPolytope(H=np.array(rows), h=np.array(offsets), volume_ratio=volume / ball)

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
    d = np.asarray(d, dtype=float)
    if d.ndim == 1:
        return np.sqrt(np.maximum(d @ P @ d, 0.0))
    return np.sqrt(np.maximum(np.einsum("...i,ij,...j->...", d, P, d), 0.0))


def whitening(P: FloatArray) -> FloatArray:
    """``W`` with ``||d||_P = ||W d||``, i.e. ``W^T W = P`` (``W = L^T`` for ``P = L L^T``)."""
    return np.asarray(np.linalg.cholesky(P).T, dtype=np.float64)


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


def unit_ball_volume(n: int) -> float:
    """Volume of the unit ball of dimension ``n``: ``pi^(n/2) / Gamma(n/2 + 1)``."""
    return math.pi ** (n / 2.0) / math.gamma(n / 2.0 + 1.0)


def inscribed_box_volume_ratio(n: int) -> float:
    """Volume ratio of the largest box (parallelepiped) inside an ``n``-dimensional ellipsoid.

    In whitened coordinates the ellipsoid is the unit ball and every box of the state space is
    a parallelepiped; the largest parallelepiped inside the ball is the cube of half-width
    ``1/sqrt(n)``, so ``(2/sqrt(n))^n / V_n`` bounds the ratio of every inscribed box, the
    axis-aligned ones included.
    """
    return (2.0 / math.sqrt(n)) ** n / unit_ball_volume(n)


def inner_polytope_vertices(P: FloatArray, facets_per_pair: int = 8) -> FloatArray:
    """Vertices of :func:`inner_polytope` for ``alpha = 1``, in state coordinates.

    The polygon with normals at angles ``(k + 1/2) 2 pi / m`` and offset ``rho cos(pi/m)`` has
    its vertices at angles ``k 2 pi / m`` on the circle of radius ``rho``; the vertices of the
    product are all combinations (and ``+-c`` on an odd coordinate), mapped back by ``W^-1``.

    Returns
    -------
    ndarray
        Shape (m^(nx//2) * 2^(nx%2), nx).
    """
    nx = P.shape[0]
    g2, g1, rho, c = product_radii(nx)
    m = facets_per_pair
    angles = np.arange(m) * 2.0 * np.pi / m
    polygon = rho * np.column_stack([np.cos(angles), np.sin(angles)])
    factors = [polygon] * g2 + [np.array([[c], [-c]])] * g1
    grids = np.meshgrid(*[np.arange(len(f)) for f in factors], indexing="ij")
    picks = [g.ravel() for g in grids]
    w = np.concatenate([f[p] for f, p in zip(factors, picks, strict=True)], axis=1)
    W = whitening(P)
    return np.linalg.solve(W, w.T).T


def lemma2_alpha(alpha: float, H_x: FloatArray, P: FloatArray, delta_theta: FloatArray) -> float:
    """Radius of the shifted terminal set after a rendezvous update (Lemma 2).

    .. math::

        \\alpha(t_{k+1}) = \\alpha(t_k) + \\| H_x \\Delta\\theta \\|_P

    (the paper writes ``Delta theta = eta v_theta``).

    Parameters
    ----------
    alpha
        Radius before the update (P-norm).
    H_x
        Steady-state map, shape (nx, 3).
    P
        Terminal weight, shape (nx, nx).
    delta_theta
        Change of the rendezvous point, shape (3,), in metres.

    Returns
    -------
    float
        The grown radius.
    """
    return float(alpha) + float(p_norm(np.asarray(H_x) @ np.asarray(delta_theta), P))

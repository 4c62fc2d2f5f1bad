"""Compiled kernels of the interior-point backend (:mod:`ltv_mpc.solvers.ipm_`).

The QP is ``min 1/2 z^T P z + q^T z`` subject to ``E z = b`` (the rows declared equalities) and
``l <= a_r z <= u`` for every other row ``r`` (either side may be infinite). A Mehrotra
predictor-corrector primal-dual method solves it; each iteration factors the quasi-definite
reduced KKT matrix

.. math::

    K = \\begin{bmatrix} P + A_I^T W A_I + \\delta I & E^T \\\\ E & -\\delta I \\end{bmatrix},
    \\qquad W = \\operatorname{diag}(z_u / t_u + z_l / t_l),

once by an up-looking sparse LDL^T whose pattern and ordering are fixed at set-up, and solves
with it twice (predictor and corrector). Every kernel is a plain function of arrays, cached on
disk (``cache=True``), with numpy's error model: a division by zero gives an infinite or NaN
value, which the iteration reports as :data:`NUMERICAL`, never an exception.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit

#: Bounds at or beyond this magnitude are infinite.
BIG = 1e20

#: ``ipm_solve`` status codes.
SOLVED, MAX_ITER, NUMERICAL, BAD_DATA, INFEASIBLE, STALLED = 1, 0, 2, 3, 4, 5

#: The stall test: with the mean complementarity below ``STALL_MU * eps``, a primal residual
#: above the tolerance that has not fallen by ``STALL_DROP`` in ``STALL_ITERS`` iterations in a
#: row stops the solve (:data:`STALLED`). A QP whose linear rows are infeasible by about the
#: tolerance ends there; one made infeasible by the terminal cone (no slack) mostly ends as
#: :data:`NUMERICAL`, the cone's pair reaching its boundary first.
STALL_MU, STALL_DROP, STALL_ITERS = 1e-2, 0.1, 3

#: Dynamic regularization of the LDL^T: a pivot below ``PIVOT_EPS`` (or of the wrong sign) is
#: replaced by ``PIVOT_DELTA`` with its block's sign (Clarabel's defaults).
PIVOT_EPS, PIVOT_DELTA = 1e-13, 2e-7

#: dtype of the index arrays the numeric kernels read (positions, rows, columns, the
#: permutation): unsigned, so that numba indexes with them without testing for a negative
#: index (a test in every inner loop of the factorization and the solves otherwise).
INDEX = np.uint32


@njit(cache=True, error_model="numpy")
def etree(N: int, Kp: Any, Ki: Any, parent: Any, Lnz: Any, work: Any) -> None:
    """Elimination tree ``parent`` and column counts ``Lnz`` of the upper-triangular CSC
    pattern ``(Kp, Ki)`` of size ``N`` (QDLDL's ``etree``)."""
    for i in range(N):
        work[i] = 0
        Lnz[i] = 0
        parent[i] = -1
    for j in range(N):
        work[j] = j
        for p in range(Kp[j], Kp[j + 1]):
            i = Ki[p]
            while work[i] != j:
                if parent[i] == -1:
                    parent[i] = j
                Lnz[i] += 1
                work[i] = j
                i = parent[i]


@njit(cache=True, error_model="numpy")
def row_patterns(N: int, Kp: Any, Ki: Any, parent: Any, Lp: Any, Li: Any, rp_count: Any,
                 mark: Any, stack: Any) -> None:
    """Row indices ``Li`` of ``L`` (column by column, rows increasing), from the tree.

    Row ``k`` of ``L`` is the union of the tree paths from the entries of column ``k`` of the
    upper pattern towards ``k``; ``rp_count`` (N,) gets the number of entries of each row.
    """
    fill = Lp[:N].copy()
    for i in range(N):
        mark[i] = -1
        rp_count[i] = 0
    for k in range(N):
        mark[k] = k
        for p in range(Kp[k], Kp[k + 1]):
            i = Ki[p]
            top = 0
            while i != -1 and i < k and mark[i] != k:
                stack[top] = i
                top += 1
                mark[i] = k
                i = parent[i]
            for t in range(top):
                c = stack[t]
                Li[fill[c]] = k
                fill[c] += 1
                rp_count[k] += 1


@njit(cache=True, error_model="numpy")
def factor(N: int, Kp: Any, Ki: Any, Kx: Any, Li: Any, Lx: Any, D: Any, Dinv: Any,
           rp: Any, rc: Any, rstart: Any, rpos: Any, sign: Any, delta: float, y: Any) -> int:
    """Numeric LDL^T of the upper-triangular CSC ``(Kp, Ki, Kx)`` on the fixed pattern.

    Row ``k`` of ``L`` has the columns ``rc[rp[k]:rp[k+1]]`` (increasing) stored at
    ``rpos[...]`` of ``Lx``; the entries of column ``rc[t]`` above row ``k`` are
    ``Lx[rstart[t]:rpos[t]]`` (``rstart[t] = Lp[rc[t]]``, one indirection less in the inner
    loop). A pivot of the wrong sign for its block (``sign``: +1 for a variable, -1 for an
    equality's multiplier), or smaller than ``delta``, is replaced by ``sign * PIVOT_DELTA``
    (dynamic regularization, Clarabel's defaults). Returns the number of pivots replaced.
    The index arrays are unsigned (:data:`INDEX`), which spares every indexed load and store
    numba's test for a negative index.
    """
    replaced = 0
    for k in range(N):
        d = 0.0
        for p in range(Kp[k], Kp[k + 1]):
            i = Ki[p]
            if i == k:
                d = Kx[p]
            else:
                y[i] = Kx[p]
        for t in range(rp[k], rp[k + 1]):
            c = rc[t]
            yc = y[c]
            y[c] = 0.0
            pt = rpos[t]
            for j in range(rstart[t], pt):
                y[Li[j]] -= Lx[j] * yc
            lv = yc * Dinv[c]
            Lx[pt] = lv
            d -= yc * lv
        if d * sign[k] < delta:
            d = sign[k] * PIVOT_DELTA
            replaced += 1
        D[k] = d
        Dinv[k] = 1.0 / d
    return replaced


@njit(cache=True, error_model="numpy")
def ldl_solve(N: int, Lp: Any, Li: Any, Lx: Any, Dinv: Any, x: Any) -> None:
    """Overwrite ``x`` with ``(L D L^T)^{-1} x``."""
    for i in range(N):
        xi = x[i]
        for j in range(Lp[i], Lp[i + 1]):
            x[Li[j]] -= Lx[j] * xi
    for i in range(N):
        x[i] *= Dinv[i]
    for i in range(N - 1, -1, -1):
        s = x[i]
        for j in range(Lp[i], Lp[i + 1]):
            s -= Lx[j] * x[Li[j]]
        x[i] = s


@njit(cache=True, error_model="numpy")
def _mul_A(n: int, A_indptr: Any, A_indices: Any, A_data: Any, x: Any, out: Any) -> None:
    """``out = A x``."""
    for r in range(out.shape[0]):
        out[r] = 0.0
    for j in range(n):
        xj = x[j]
        if xj != 0.0:
            for p in range(A_indptr[j], A_indptr[j + 1]):
                out[A_indices[p]] += A_data[p] * xj


# -- the terminal ellipsoid as a second-order cone ------------------------------------------
#
# The cone's vector is ``u = (alpha + z[s_col], Lt (z[cols] - c))`` (``u_0 = alpha`` without a
# slack column), of dimension ``kc = len(cols) + 1``; ``u`` in the cone means
# ``||u_1|| <= u_0``. Its slack ``s_c`` and multiplier ``lam`` are kept in the cone's interior
# and scaled by Nesterov and Todd's point ``W`` (``W lam = W^{-1} s_c``), as in ECOS and
# Clarabel.


@njit(cache=True, error_model="numpy")
def _cone_map(x: Any, cols: Any, s_col: int, Lt: Any, c: Any, alpha: float, out: Any) -> None:
    """``out = (alpha + x[s_col], Lt (x[cols] - c))`` (``x[s_col]`` is 0 for ``s_col < 0``)."""
    k = cols.shape[0]
    out[0] = alpha + (x[s_col] if s_col >= 0 else 0.0)
    for a in range(k):
        acc = 0.0
        for b_ in range(k):
            acc += Lt[a, b_] * (x[cols[b_]] - c[b_])
        out[1 + a] = acc


@njit(cache=True, error_model="numpy")
def _cone_lin(dx: Any, cols: Any, s_col: int, Lt: Any, out: Any) -> None:
    """``out = M dx``: the cone map's linear part, ``(dx[s_col], Lt dx[cols])``."""
    k = cols.shape[0]
    out[0] = dx[s_col] if s_col >= 0 else 0.0
    for a in range(k):
        acc = 0.0
        for b_ in range(k):
            acc += Lt[a, b_] * dx[cols[b_]]
        out[1 + a] = acc


@njit(cache=True, error_model="numpy")
def _cone_MT(v: Any, Lt: Any, out: Any) -> None:
    """``out = Lt^T v_1``: the part of ``M^T v`` on the columns ``cols`` (the part on
    ``s_col`` is ``v_0``)."""
    k = out.shape[0]
    for b_ in range(k):
        acc = 0.0
        for a in range(k):
            acc += Lt[a, b_] * v[1 + a]
        out[b_] = acc


@njit(cache=True, error_model="numpy")
def _cone_det(u: Any) -> float:
    """``u_0^2 - ||u_1||^2`` (positive in the cone's interior)."""
    d = u[0] * u[0]
    for i in range(1, u.shape[0]):
        d -= u[i] * u[i]
    return d


@njit(cache=True, error_model="numpy")
def _cone_dot(u: Any, v: Any) -> float:
    acc = 0.0
    for i in range(u.shape[0]):
        acc += u[i] * v[i]
    return acc


@njit(cache=True, error_model="numpy")
def _cone_step(u: Any, du: Any, alpha: float) -> float:
    """``alpha`` shortened so that ``u + alpha du`` stays in the cone (``u`` inside): the first
    positive root of ``det(u + a du) = 0``, where the path leaves it."""
    qa = _cone_det(du)
    qb = u[0] * du[0]
    for i in range(1, u.shape[0]):
        qb -= u[i] * du[i]
    qb *= 2.0
    qc = _cone_det(u)
    if qa == 0.0:
        if qb < 0.0:
            alpha = min(alpha, -qc / qb)
        return alpha
    disc = qb * qb - 4.0 * qa * qc
    if disc < 0.0:
        return alpha  # no real root: det stays positive (qa > 0)
    root = np.sqrt(disc)
    r1 = (-qb - root) / (2.0 * qa) if qb >= 0.0 else (-qb + root) / (2.0 * qa)
    r2 = qc / (qa * r1) if r1 != 0.0 else -1.0
    if r1 > 0.0:
        alpha = min(alpha, r1)
    if r2 > 0.0:
        alpha = min(alpha, r2)
    return alpha


@njit(cache=True, error_model="numpy")
def _cone_interior(u: Any, floor: float) -> None:
    """Move ``u`` along the cone's axis until ``u_0 - ||u_1|| >= floor``."""
    nrm = 0.0
    for i in range(1, u.shape[0]):
        nrm += u[i] * u[i]
    nrm = np.sqrt(nrm)
    if not np.isfinite(u[0]) or u[0] - nrm < floor:
        u[0] = nrm + floor if np.isfinite(nrm) else floor
    if not np.isfinite(nrm):
        for i in range(1, u.shape[0]):
            u[i] = 0.0


@njit(cache=True, error_model="numpy")
def _nt_scaling(sc: Any, lam: Any, W: Any, Winv: Any, nu: Any) -> None:
    """Nesterov-Todd scaling of the pair: ``W`` and ``W^{-1}`` (kc, kc) with
    ``nu = W lam = W^{-1} sc`` (ECOS's formulas)."""
    kc = sc.shape[0]
    sn = np.sqrt(_cone_det(sc))
    ln = np.sqrt(_cone_det(lam))
    gamma = np.sqrt(0.5 * (1.0 + _cone_dot(sc, lam) / (sn * ln)))
    eta = np.sqrt(sn / ln)
    w0 = (sc[0] / sn + lam[0] / ln) / (2.0 * gamma)
    for i in range(kc):
        for j in range(kc):
            W[i, j] = 0.0
    W[0, 0] = w0
    for i in range(1, kc):
        wi = (sc[i] / sn - lam[i] / ln) / (2.0 * gamma)
        W[0, i] = W[i, 0] = wi
    for i in range(1, kc):
        for j in range(1, kc):
            W[i, j] = W[0, i] * W[0, j] / (1.0 + w0)
        W[i, i] += 1.0
    for i in range(kc):
        for j in range(kc):
            sign = -1.0 if (i == 0) != (j == 0) else 1.0
            Winv[i, j] = sign * W[i, j] / eta
            W[i, j] *= eta
    for i in range(kc):
        acc = 0.0
        for j in range(kc):
            acc += W[i, j] * lam[j]
        nu[i] = acc


@njit(cache=True, error_model="numpy")
def _jordan(u: Any, v: Any, out: Any) -> None:
    """``out = u o v = (u^T v, u_0 v_1 + v_0 u_1)``."""
    out[0] = _cone_dot(u, v)
    for i in range(1, u.shape[0]):
        out[i] = u[0] * v[i] + v[0] * u[i]


@njit(cache=True, error_model="numpy")
def _arrow_solve(nu: Any, r: Any, out: Any) -> None:
    """``out`` with ``nu o out = r`` (``nu`` in the cone's interior)."""
    kc = nu.shape[0]
    d0 = nu[0] * r[0]
    for i in range(1, kc):
        d0 -= nu[i] * r[i]
    d0 /= _cone_det(nu)
    out[0] = d0
    for i in range(1, kc):
        out[i] = (r[i] - d0 * nu[i]) / nu[0]


@njit(cache=True, error_model="numpy")
def _matvec(Mt: Any, v: Any, out: Any) -> None:
    """``out = Mt v`` (a small dense matrix)."""
    for i in range(out.shape[0]):
        acc = 0.0
        for j in range(v.shape[0]):
            acc += Mt[i, j] * v[j]
        out[i] = acc


@njit(cache=True, error_model="numpy")
def _side_step(d_t: float, rc: float, t: float, z: float,
               alpha: float) -> tuple[float, float, float]:
    """One side of a row: the slack's step ``d_t``, the multiplier's ``(rc - z d_t) / t``, and
    ``alpha`` shortened so that ``t + alpha d_t`` and ``z + alpha d_z`` stay non-negative."""
    d_z = (rc - z * d_t) / t
    if d_t < 0.0:
        alpha = min(alpha, -t / d_t)
    if d_z < 0.0:
        alpha = min(alpha, -z / d_z)
    return d_t, d_z, alpha


@njit(cache=True, error_model="numpy")
def _warm_pair(t: float, z: float, t_floor: float, z_floor: float,
               mu_floor: float) -> tuple[float, float]:
    """A warm start's slack and multiplier: at least ``t_floor`` and ``z_floor``, and with
    ``t z >= mu_floor``, the smaller of the two raised (an active row keeps its multiplier and
    gets a small slack, an inactive one keeps its slack and gets a small multiplier). A
    non-finite value (a failed solve's) counts as zero."""
    if not np.isfinite(t):
        t = 0.0
    if not np.isfinite(z):
        z = 0.0
    t = max(t, t_floor)
    z = max(z, z_floor)
    if t * z < mu_floor:
        if t >= z:
            z = mu_floor / t
        else:
            t = mu_floor / z
    return t, z


@njit(cache=True, error_model="numpy")
def ipm_solve(P_data: Any, A_data: Any, q: Any, l: Any, u: Any, x: Any, y_out: Any,
              max_iter: int, eps: float, delta: float, t0: float, z0: float,
              soc_on: bool, soc_c: Any, soc_alpha: float, warm: bool, y_warm: Any,
              t_floor: float, z_floor: float, mu_floor: float, soc_lc: Any, eps_inf: float,
              n: int, ne: int, P_indptr: Any, P_indices: Any, A_indptr: Any, A_indices: Any,
              is_eq: Any, eq_index: Any, Kp: Any, Ki: Any, Kx: Any, Kx0: Any, pair_val: Any,
              Lp: Any, Li: Any, Lx: Any,
              D: Any, Dinv: Any, rp: Any, rc: Any, rstart: Any, rpos: Any, sign: Any,
              iperm: Any,
              P_pos: Any, E_pos: Any, pair_row: Any, pair_a: Any, pair_b: Any, pair_pos: Any,
              diag_pos: Any, Vm: Any, Vn: Any, Ve: Any, b: Any, hu: Any, hl: Any,
              soc_cols: Any, soc_s: int, soc_Lt: Any, soc_pos: Any, soc_work: Any,
              soc_H: Any) -> tuple[int, int]:
    """Solve the QP from the primal start ``x`` (overwritten with the solution).

    ``y_out`` (m,) gets the multipliers of the rows of ``A`` in OSQP's sign convention
    (positive on an active upper bound). The iteration stops when the dual residual is at most
    ``eps (1 + ||q||_inf)``, the primal residual at most ``eps (1 + max(||b_eq||_inf,
    ||A x||_inf))`` (as OSQP's, relative to the row values, not to a far bound) and the mean
    complementarity at most ``eps``. The slacks start at ``max(their value at x, t0)`` and the
    multipliers centred, ``z = z0 t0 / t``. With ``warm``, the multipliers start from ``y_warm``
    (m,) instead (a previous solution's, OSQP's sign convention, the equalities' included) and
    the terminal cone's from ``soc_lc`` (kc,); each inequality's pair of slack (at ``x``) and
    multiplier is then made strictly positive and not too far from the central path by
    :func:`_warm_pair` (``t_floor``, ``z_floor``, ``mu_floor``), and the cone's pair moved
    inside the cone by the same floors (along its axis), the smaller raised until
    ``s_c^T lam >= mu_floor``. ``soc_lc`` gets the cone's final multiplier. ``Vm`` (16, m),
    ``Vn`` (2, n), ``Ve`` (3, ne), ``b`` (n + ne), ``Kx0`` (like ``Kx``) and ``pair_val``
    (like ``pair_pos``) are scratch.
    Returns ``(status, iterations)``, ``status`` one of :data:`SOLVED`, :data:`MAX_ITER`,
    :data:`NUMERICAL`, :data:`BAD_DATA`, :data:`INFEASIBLE`, :data:`STALLED` (see
    :data:`STALL_MU`: a QP whose rows are infeasible by about its tolerance ends there). With
    ``eps_inf > 0`` the iteration stops as primal infeasible when the rows' multipliers ``y``
    have become a certificate of it (the linear rows alone: a certificate of theirs proves
    the whole QP infeasible): ``||A^T y||_inf <= eps_inf ||y||_inf`` and
    ``s(y) + ||A^T y||_inf ||x||_1 < -eps_inf ||y||_inf``, with the bounds' support
    ``s(y) = u^T max(y, 0) + l^T min(y, 0)``. Any feasible ``z`` has
    ``s(y) >= y^T A z >= -||A^T y||_inf ||z||_1``, so no feasible point as small as the iterate
    ``x`` exists. OSQP's test is the same on the step of ``y`` and without the second term. On
    an infeasible QP the multipliers grow along such a direction. The multiplier of the
    terminal cone (below) is in ``soc_lc`` after the solve.

    With ``soc_on`` one constraint more, the terminal ellipsoid taken exactly as a
    second-order cone: ``M x + g0 = (soc_alpha + x[soc_s], soc_Lt (x[soc_cols] - soc_c))``
    in the cone ``||u_1|| <= u_0`` (``u_0 = soc_alpha`` when ``soc_s < 0``), of dimension
    ``kc = len(soc_cols) + 1``, by its own slack ``s_c`` and multiplier ``lam`` (both in the
    cone, ``s_c o lam -> 0`` in the Jordan product). They are scaled by their Nesterov-Todd
    point ``W`` (:func:`_nt_scaling`), so that every constraint of the QP is linear in the
    Newton system and its residuals fall by ``1 - alpha`` at a step ``alpha``; ``K`` gets
    ``M^T W^{-2} M`` on the block of ``soc_cols`` and ``soc_s``, whose positions in ``Kx``
    are ``soc_pos`` (kc, kc). ``soc_work`` (14, kc) and ``soc_H`` (4, kc, kc) are scratch.
    """
    m = l.shape[0]
    N = n + ne
    ax, tu, zu, tl, zl, W = Vm[0], Vm[1], Vm[2], Vm[3], Vm[4], Vm[5]
    rpu, rpl, rcu, rcl, v = Vm[6], Vm[7], Vm[8], Vm[9], Vm[10]
    dtu, dzu, dtl, dzl, adx = Vm[11], Vm[12], Vm[13], Vm[14], Vm[15]
    rd, dx = Vn[0], Vn[1]
    y, re, dy = Ve[0], Ve[1], Ve[2]
    for r in range(m):
        if l[r] > u[r] or l[r] != l[r] or u[r] != u[r]:
            return BAD_DATA, 0
        hu[r] = (not is_eq[r]) and u[r] < BIG
        hl[r] = (not is_eq[r]) and l[r] > -BIG
    _mul_A(n, A_indptr, A_indices, A_data, x, ax)
    nc = 0
    for r in range(m):
        tu[r] = zu[r] = tl[r] = zl[r] = 0.0
        dtu[r] = dzu[r] = dtl[r] = dzl[r] = 0.0
        # slacks at least t0, multipliers centred: t z = t0 z0 on every row (a far bound, a
        # large slack, starts with a small multiplier)
        if warm:
            if hu[r]:
                tu[r], zu[r] = _warm_pair(u[r] - ax[r], y_warm[r], t_floor, z_floor, mu_floor)
                nc += 1
            if hl[r]:
                tl[r], zl[r] = _warm_pair(ax[r] - l[r], -y_warm[r], t_floor, z_floor,
                                          mu_floor)
                nc += 1
            continue
        if hu[r]:
            tu[r] = max(u[r] - ax[r], t0)
            zu[r] = z0 * t0 / tu[r]
            nc += 1
        if hl[r]:
            tl[r] = max(ax[r] - l[r], t0)
            zl[r] = z0 * t0 / tl[r]
            nc += 1
    for e in range(ne):
        y[e] = 0.0
    if warm:
        for r in range(m):
            if is_eq[r] and np.isfinite(y_warm[r]):
                y[eq_index[r]] = y_warm[r]
    k_soc = soc_cols.shape[0]
    kc = soc_work.shape[1]
    sc, lam, dsc, dlam, rpv = (soc_work[0], soc_work[1], soc_work[2], soc_work[3],
                               soc_work[4])
    nu, rcv, dvec, vcone = soc_work[5], soc_work[6], soc_work[7], soc_work[8]
    ws_a, wl_a, ctmp, mt = soc_work[9], soc_work[10], soc_work[11], soc_work[12, :k_soc]
    h_rpv = soc_work[13]  # W^{-2} rpv: the same in the predictor and the corrector
    Wc, Wci, Hc, LtH = soc_H[0], soc_H[1], soc_H[2], soc_H[3]
    if soc_on:
        # the cone's slack at x and its multiplier, both strictly inside the cone
        _cone_map(x, soc_cols, soc_s, soc_Lt, soc_c, soc_alpha, sc)
        if warm:
            _cone_interior(sc, t_floor)
            for i in range(kc):
                lam[i] = soc_lc[i]
            _cone_interior(lam, z_floor)
            dot = _cone_dot(sc, lam)
            if dot < mu_floor:  # the smaller of the two raised along the cone's axis
                if _cone_det(sc) <= _cone_det(lam):
                    sc[0] += (mu_floor - dot) / lam[0]
                else:
                    lam[0] += (mu_floor - dot) / sc[0]
        else:
            _cone_interior(sc, t0)
            det = _cone_det(sc)
            for i in range(kc):  # centred: sc o lam = z0 t0 e
                lam[i] = z0 * t0 * (sc[i] if i == 0 else -sc[i]) / det
        for i in range(kc):
            dsc[i] = dlam[i] = 0.0
        nc += 1
    q_norm = 0.0
    for j in range(n):
        q_norm = max(q_norm, abs(q[j]))
    b_norm = 0.0  # the equalities' right-hand side (a far inequality bound does not count)
    for r in range(m):
        if is_eq[r]:
            b_norm = max(b_norm, abs(l[r]))
    # the part of K that does not change with the iterates: P, E, the regularization; and the
    # products of the inequality rows' entries that W weighs
    for k in range(Kx0.shape[0]):
        Kx0[k] = 0.0
    for p in range(P_pos.shape[0]):
        Kx0[P_pos[p]] += P_data[p]
    for p in range(E_pos.shape[0]):
        if E_pos[p] >= 0:
            Kx0[E_pos[p]] += A_data[p]
    for k in range(N):
        Kx0[diag_pos[k]] += sign[k] * delta
    for k in range(pair_pos.shape[0]):
        pair_val[k] = A_data[pair_a[k]] * A_data[pair_b[k]]
    status = MAX_ITER
    it = 0
    stall, res_p_last = 0, np.inf
    while True:
        # residuals: rd = P x + q + A^T y, the primal ones, the mean complementarity
        for j in range(n):
            rd[j] = q[j]
        for j in range(n):
            xj = x[j]
            for p in range(P_indptr[j], P_indptr[j + 1]):
                i = P_indices[p]
                rd[i] += P_data[p] * xj
                if i != j:
                    rd[j] += P_data[p] * x[i]
        for r in range(m):
            v[r] = y[eq_index[r]] if is_eq[r] else zu[r] - zl[r]
        aty_norm = 0.0  # ||A^T y||_inf, for the infeasibility test
        for j in range(n):
            s = 0.0
            for p in range(A_indptr[j], A_indptr[j + 1]):
                s += A_data[p] * v[A_indices[p]]
            rd[j] += s
            aty_norm = max(aty_norm, abs(s))
        if soc_on:
            # rd -= M^T lam; the cone's primal residual M x + g0 - sc
            _cone_MT(lam, soc_Lt, mt)
            for a in range(k_soc):
                rd[soc_cols[a]] -= mt[a]
            if soc_s >= 0:
                rd[soc_s] -= lam[0]
            _cone_map(x, soc_cols, soc_s, soc_Lt, soc_c, soc_alpha, rpv)
            for i in range(kc):
                rpv[i] -= sc[i]
        res_d = 0.0
        for j in range(n):
            res_d = max(res_d, abs(rd[j]))
        res_p = 0.0
        mu = 0.0
        ax_norm = 0.0
        for r in range(m):
            ax_norm = max(ax_norm, abs(ax[r]))
            if is_eq[r]:
                re[eq_index[r]] = ax[r] - l[r]
                res_p = max(res_p, abs(ax[r] - l[r]))
                continue
            if hu[r]:
                rpu[r] = u[r] - ax[r] - tu[r]
                res_p = max(res_p, abs(rpu[r]))
                mu += tu[r] * zu[r]
            if hl[r]:
                rpl[r] = ax[r] - l[r] - tl[r]
                res_p = max(res_p, abs(rpl[r]))
                mu += tl[r] * zl[r]
        if soc_on:
            for i in range(kc):
                res_p = max(res_p, abs(rpv[i]))
            mu += _cone_dot(sc, lam)
        mu /= max(nc, 1)
        if not (res_d == res_d and res_p == res_p and mu == mu):
            status = NUMERICAL
            break
        if soc_on and not (_cone_det(sc) > 0.0 and _cone_det(lam) > 0.0):
            status = NUMERICAL  # the cone's pair on its boundary (rounding): no scaling
            break
        p_tol = eps * (1.0 + max(b_norm, ax_norm))
        if res_d <= eps * (1.0 + q_norm) and res_p <= p_tol and mu <= eps:
            status = SOLVED
            break
        # complementarity converged and the primal residual stuck: the iterate approaches a
        # point of least infeasibility, where the next steps end in a non-finite iterate
        if mu <= STALL_MU * eps and res_p > p_tol:
            stall = stall + 1 if res_p > (1.0 - STALL_DROP) * res_p_last else 0
            if stall >= STALL_ITERS:
                status = STALLED
                break
        else:
            stall = 0
        res_p_last = res_p
        if eps_inf > 0.0 and it > 0:
            y_norm = 0.0
            support = 0.0  # u^T max(y, 0) + l^T min(y, 0), over the rows with that bound
            for r in range(m):
                vr = v[r]
                y_norm = max(y_norm, abs(vr))
                if vr > 0.0 and (is_eq[r] or hu[r]):
                    support += u[r] * vr
                elif vr < 0.0 and (is_eq[r] or hl[r]):
                    support += l[r] * vr
            x_one = 0.0
            for j in range(n):
                x_one += abs(x[j])
            # any feasible z has support >= y^T A z >= -||A^T y||_inf ||z||_1: below that at
            # the iterate's scale, no feasible point of that size exists
            if y_norm > 0.0 and aty_norm <= eps_inf * y_norm \
                    and support + aty_norm * x_one < -eps_inf * y_norm:
                status = INFEASIBLE
                break
        if it >= max_iter:
            break
        it += 1
        # the reduced KKT matrix at the current weights, factored once
        for r in range(m):
            w = 0.0
            if hu[r]:
                w += zu[r] / tu[r]
            if hl[r]:
                w += zl[r] / tl[r]
            W[r] = w
        for k in range(Kx.shape[0]):
            Kx[k] = Kx0[k]
        for k in range(pair_pos.shape[0]):
            Kx[pair_pos[k]] += W[pair_row[k]] * pair_val[k]
        if soc_on:
            # M^T W^{-2} M on the block of (cols, s_col), W the NT scaling of (sc, lam)
            _nt_scaling(sc, lam, Wc, Wci, nu)
            for i in range(kc):
                for j in range(kc):
                    acc = 0.0
                    for p in range(kc):
                        acc += Wci[i, p] * Wci[p, j]
                    Hc[i, j] = acc
            for a in range(k_soc):  # LtH[a, j] = (Lt^T H[1:, j])_a
                for j in range(kc):
                    acc = 0.0
                    for r in range(k_soc):
                        acc += soc_Lt[r, a] * Hc[1 + r, j]
                    LtH[a, j] = acc
            for a in range(k_soc):
                for c in range(a, k_soc):
                    acc = 0.0
                    for r in range(k_soc):
                        acc += LtH[a, 1 + r] * soc_Lt[r, c]
                    Kx[soc_pos[a, c]] += acc
                if soc_s >= 0:
                    Kx[soc_pos[a, k_soc]] += LtH[a, 0]
            if soc_s >= 0:
                Kx[soc_pos[k_soc, k_soc]] += Hc[0, 0]
            _matvec(Hc, rpv, h_rpv)
        for k in range(N):
            b[k] = 0.0
        factor(N, Kp, Ki, Kx, Li, Lx, D, Dinv, rp, rc, rstart, rpos, sign, PIVOT_EPS, b)
        # predictor (sigma = 0), then the corrector with Mehrotra's centring and second order
        sigma_mu = 0.0
        alpha = 1.0
        for phase in range(2):
            for r in range(m):
                if is_eq[r]:
                    v[r] = 0.0
                    continue
                if phase == 0:
                    rcu[r] = -tu[r] * zu[r]
                    rcl[r] = -tl[r] * zl[r]
                else:
                    rcu[r] = sigma_mu - tu[r] * zu[r] - dtu[r] * dzu[r]
                    rcl[r] = sigma_mu - tl[r] * zl[r] - dtl[r] * dzl[r]
                vv = 0.0
                if hu[r]:
                    vv += (rcu[r] - zu[r] * rpu[r]) / tu[r]
                if hl[r]:
                    vv -= (rcl[r] - zl[r] * rpl[r]) / tl[r]
                v[r] = vv
            for j in range(n):
                s = rd[j]
                for p in range(A_indptr[j], A_indptr[j + 1]):
                    s += A_data[p] * v[A_indices[p]]
                b[iperm[j]] = -s
            if soc_on:
                # the scaled complementarity's target: -nu o nu (predictor), then
                # sigma mu e - nu o nu - (W^{-1} dsc_a) o (W dlam_a) (corrector)
                _jordan(nu, nu, rcv)
                for i in range(kc):
                    rcv[i] = -rcv[i]
                if phase == 1:
                    _jordan(ws_a, wl_a, ctmp)
                    rcv[0] += sigma_mu
                    for i in range(kc):
                        rcv[i] -= ctmp[i]
                _arrow_solve(nu, rcv, dvec)
                # b += M^T (W^{-1} d - W^{-2} rpv)
                _matvec(Wci, dvec, vcone)
                for i in range(kc):
                    vcone[i] -= h_rpv[i]
                _cone_MT(vcone, soc_Lt, mt)
                for a in range(k_soc):
                    b[iperm[soc_cols[a]]] += mt[a]
                if soc_s >= 0:
                    b[iperm[soc_s]] += vcone[0]
            for e in range(ne):
                b[iperm[n + e]] = -re[e]
            ldl_solve(N, Lp, Li, Lx, Dinv, b)
            for j in range(n):
                dx[j] = b[iperm[j]]
            for e in range(ne):
                dy[e] = b[iperm[n + e]]
            _mul_A(n, A_indptr, A_indices, A_data, dx, adx)
            # the slacks' and multipliers' steps, and the largest step keeping them >= 0
            alpha = 1.0
            for r in range(m):
                if hu[r]:
                    dtu[r], dzu[r], alpha = _side_step(rpu[r] - adx[r], rcu[r], tu[r], zu[r],
                                                       alpha)
                if hl[r]:
                    dtl[r], dzl[r], alpha = _side_step(rpl[r] + adx[r], rcl[r], tl[r], zl[r],
                                                       alpha)
            if soc_on:
                # dsc = M dx + rpv, dlam = W^{-1} d - W^{-2} dsc; both kept in the cone
                _cone_lin(dx, soc_cols, soc_s, soc_Lt, dsc)
                for i in range(kc):
                    dsc[i] += rpv[i]
                _matvec(Wci, dvec, dlam)
                _matvec(Hc, dsc, ctmp)
                for i in range(kc):
                    dlam[i] -= ctmp[i]
                alpha = _cone_step(sc, dsc, alpha)
                alpha = _cone_step(lam, dlam, alpha)
                if phase == 0:
                    _matvec(Wci, dsc, ws_a)
                    _matvec(Wc, dlam, wl_a)
            if phase == 0:
                mu_aff = 0.0
                for r in range(m):
                    if hu[r]:
                        mu_aff += (tu[r] + alpha * dtu[r]) * (zu[r] + alpha * dzu[r])
                    if hl[r]:
                        mu_aff += (tl[r] + alpha * dtl[r]) * (zl[r] + alpha * dzl[r])
                if soc_on:
                    for i in range(kc):
                        ctmp[i] = sc[i] + alpha * dsc[i]
                    mu_aff += _cone_dot(ctmp, lam) + alpha * _cone_dot(ctmp, dlam)
                mu_aff /= max(nc, 1)
                sigma_mu = (mu_aff / mu) ** 3 * mu if mu > 0.0 else 0.0
        alpha = min(0.99 * alpha, 1.0)
        for j in range(n):
            x[j] += alpha * dx[j]
        for e in range(ne):
            y[e] += alpha * dy[e]
        if soc_on:
            for i in range(kc):
                sc[i] += alpha * dsc[i]
                lam[i] += alpha * dlam[i]
        for r in range(m):
            ax[r] += alpha * adx[r]
            if hu[r]:
                tu[r] += alpha * dtu[r]
                zu[r] += alpha * dzu[r]
            if hl[r]:
                tl[r] += alpha * dtl[r]
                zl[r] += alpha * dzl[r]
    for r in range(m):
        y_out[r] = y[eq_index[r]] if is_eq[r] else zu[r] - zl[r]
    if soc_on:
        for i in range(kc):
            soc_lc[i] = lam[i]
    return status, it


# -- set-up (symbolic) kernels -----------------------------------------------------------------

@njit(cache=True, error_model="numpy")
def _fill(i: int, N: int, adj: Any, alive: Any, nb: Any) -> int:
    """The edges eliminating node ``i`` would add (its remaining neighbours made a clique)."""
    k = 0
    for w in range(N):
        if adj[i, w] and alive[w]:
            nb[k] = w
            k += 1
    fill = 0
    for a in range(k):
        for c in range(a + 1, k):
            if not adj[nb[a], nb[c]]:
                fill += 1
    return fill


@njit(cache=True, error_model="numpy")
def minimum_degree_order(N: int, I: Any, J: Any, order: Any) -> None:
    """Elimination order of the graph with edges ``(I[e], J[e])`` by minimum degree, the ties
    (and the nodes of one degree more) broken by the least fill.

    Exact degrees on a dense adjacency matrix (``N`` x ``N`` booleans): eliminating a node
    joins its remaining neighbours into a clique. Among the nodes whose degree is at most one
    above the minimum, the one whose elimination adds the fewest edges goes first (then the
    lowest index). A node's fill is recomputed only after its neighbourhood changed.
    """
    adj = np.zeros((N, N), dtype=np.bool_)
    deg = np.zeros(N, dtype=np.int64)
    for e in range(I.shape[0]):
        i, j = I[e], J[e]
        if i != j and not adj[i, j]:
            adj[i, j] = adj[j, i] = True
            deg[i] += 1
            deg[j] += 1
    alive = np.ones(N, dtype=np.bool_)
    fill = np.zeros(N, dtype=np.int64)
    stale = np.ones(N, dtype=np.bool_)
    nb = np.empty(N, dtype=np.int64)
    hood = np.empty(N, dtype=np.int64)
    for step in range(N):
        d_min = N + 1
        for i in range(N):
            if alive[i] and deg[i] < d_min:
                d_min = deg[i]
        v = -1
        for i in range(N):
            if not alive[i] or deg[i] > d_min + 1:
                continue
            if stale[i]:
                fill[i] = _fill(i, N, adj, alive, nb)
                stale[i] = False
            if v < 0 or fill[i] < fill[v]:
                v = i
        order[step] = v
        alive[v] = False
        k = 0
        for w in range(N):
            if adj[v, w] and alive[w]:
                hood[k] = w
                k += 1
        for a in range(k):
            w = hood[a]
            adj[w, v] = False
            deg[w] -= 1
            for c in range(a + 1, k):
                u = hood[c]
                if not adj[w, u]:
                    adj[w, u] = adj[u, w] = True
                    deg[w] += 1
                    deg[u] += 1
        # the fill of v's neighbours and of theirs may have changed
        for a in range(k):
            w = hood[a]
            stale[w] = True
            for u in range(N):
                if adj[w, u]:
                    stale[u] = True


@njit(cache=True, error_model="numpy")
def row_pair_count(row_ptr: Any, is_eq: Any) -> int:
    """How many entries ``(x, y)``, ``y <= x``, the products ``a_r a_r^T`` of the inequality
    rows have in all."""
    total = 0
    for r in range(is_eq.shape[0]):
        if not is_eq[r]:
            k = row_ptr[r + 1] - row_ptr[r]
            total += k * (k + 1) // 2
    return total


@njit(cache=True, error_model="numpy")
def row_pairs(row_ptr: Any, by_row: Any, is_eq: Any, pair_row: Any, pair_a: Any,
              pair_b: Any) -> None:
    """The entries of :func:`row_pair_count`: row, and the two entries' positions in the CSC
    data of ``A`` (``by_row`` lists them row by row)."""
    e = 0
    for r in range(is_eq.shape[0]):
        if is_eq[r]:
            continue
        for x in range(row_ptr[r], row_ptr[r + 1]):
            for y in range(row_ptr[r], x + 1):
                pair_row[e] = r
                pair_a[e] = by_row[x]
                pair_b[e] = by_row[y]
                e += 1

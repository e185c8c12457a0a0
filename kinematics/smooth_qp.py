r"""The smoothing problem without the TCP-height constraint, as a sparse convex QP.

Everything in the problem of :mod:`kinematics.smooth` but the TCP height is linear or
quadratic in the control points, so a round that constrains no TCP height (the first one,
and the common case) is a QP. With the control points stacked joint by joint,
:math:`x = (c_{\cdot,0}; \dots; c_{\cdot,7})`, :math:`x_{j(K+3) + i} = c_{i-1, j}`:

.. math::
    \min_x\; \tfrac12 x^T H x + g^T x \quad \text{s.t.}\quad
    l_x \le x \le u_x,\; l_a \le A x \le u_a

with a block-diagonal :math:`H = \mathrm{diag}_j(H_j)`, :math:`s_j` the joint's scale
:math:`1/(q^+_j - q^-_j)` and the objective divided by the span :math:`T` as in the NLP:

.. math::
    H_j = \frac{2 s_j^2}{T}\big(\lambda\,\Delta t\, B^T W B + E_m\big),\quad
    g_j = -\frac{2 s_j^2}{T} \lambda\,\Delta t\, B^T W r_{\cdot,j},

    E_2 = \frac{1}{3h^3} D_2^T M D_2,\qquad E_3 = \frac{1}{h^5} D_3^T D_3,

:math:`D_n` the :math:`n`-th difference of the control points and :math:`M` the tridiagonal
(1, 2, ..., 2, 1; off-diagonal 1/2) matrix of :math:`\int a^2` for a piecewise-linear
:math:`a` (exact). :math:`A` stacks the velocity (:math:`D_1/h`) and acceleration
(:math:`D_2/h^2`) rows of every joint, the equalities (start state, keyframes, arm pins) and
the linear collision cuts, the only rows that couple joints. The tracking term makes each
:math:`H_j` positive definite (four basis functions are non-zero at every sample and every
knot interval holds samples), so the minimiser is unique: an exact QP solver returns the
point IPOPT converges to, and it does so without IPOPT's per-call construction of
derivative functions and its interior-point iterations.

Solvers (casadi ``conic`` plugins): without cut rows, OSQP (ADMM, then *polishing*: the
equality-constrained QP of the guessed active set solved exactly, so a polished solution is
the exact minimiser). Cut rows couple the seven arm joints at one sample with weights unlike
the band rows', and ADMM then needs thousands of iterations; PROXQP (a proximal augmented
Lagrangian method with exact inner Newton solves) converges on the same problems (timings:
docs/measurements.md, docs/kinematics_speed.md). Either way a solution is accepted only if it
meets every constraint to ``feasibility_tol``.
"""

from __future__ import annotations

import functools

from typing import NamedTuple

import casadi as ca
import numpy as np
import scipy.sparse as sp

from kinematics.spline import LinearCut, SplineProblem


class QPResult(NamedTuple):
    """``C``: (8, K + 3) control points or None; ``status``: the solver's; ``infeasible``:
    the solver proved that no point meets the constraints."""

    C: np.ndarray | None
    status: str
    infeasible: bool = False


@functools.lru_cache(maxsize=32)
def _differences(n: int, order: int) -> sp.csr_matrix:
    """(n - order, n) ``order``-th forward difference (cached: the same few sizes recur; callers
    build new matrices from it and never write into it)."""
    D = sp.identity(n, format="csr")
    for _ in range(order):
        D = (D[1:] - D[:-1]).tocsr()
    return D


def _effort(P: SplineProblem) -> sp.csr_matrix:
    """(K + 3, K + 3) quadratic form of the effort integral of one joint, unscaled."""
    return _effort_form(P.K + 3, float(P.h), int(P.m))


@functools.lru_cache(maxsize=32)
def _effort_form(n: int, h: float, m: int) -> sp.csr_matrix:
    if m == 2:
        D2 = _differences(n, 2)
        k = n - 2
        diag = np.full(k, 2.0)
        diag[[0, -1]] = 1.0
        M = sp.diags([diag, np.full(k - 1, 0.5), np.full(k - 1, 0.5)], [0, 1, -1])
        return (D2.T @ M @ D2) / (3 * h**3)
    D3 = _differences(n, 3)
    return (D3.T @ D3) / h**5


def _to_dm(M: sp.spmatrix) -> ca.DM:
    M = sp.csc_matrix(M)
    M.sort_indices()
    sparsity = ca.Sparsity(M.shape[0], M.shape[1], M.indptr.astype(np.int64).tolist(),
                           M.indices.astype(np.int64).tolist())
    return ca.DM(sparsity, M.data)


def assemble(P: SplineProblem, cuts: list[LinearCut]) -> dict:
    """The QP's data (sparse ``h``, ``a``; dense ``g``, ``lbx``, ``ubx``, ``lba``, ``uba``)
    in the variable order of the module docstring."""
    n = P.K + 3
    B = sp.csr_matrix(P.B)
    s2 = (1.0 / (P.hi - P.lo)) ** 2
    track = P.lam * P.dt * (B.T @ sp.diags(P.w) @ B)
    H0 = (2.0 / P.T) * (track + _effort(P))
    H = sp.kron(sp.diags(s2), H0, format="csc")
    Bw = (B.T @ (P.w[:, None] * P.ref.q)).T  # (8, n): B^T W r per joint
    g = (-(2.0 / P.T) * P.lam * P.dt * s2[:, None] * Bw).ravel()
    V, Acc = _differences(n, 1) / P.h, _differences(n, 2) / P.h**2
    rows = [sp.kron(sp.identity(8), sp.vstack([V, Acc]))]
    lb = [np.concatenate([np.r_[-np.full(n - 1, P.vmax[j]), -np.full(n - 2, P.amax[j])]
                          for j in range(8)])]
    ub = [-lb[0]]
    for eq in P.equalities:
        nj = eq.values.shape[1]
        rows.append(sp.kron(sp.eye(nj, 8, format="csr"), sp.csr_matrix(eq.rows)))
        v = eq.values.T.ravel()  # joint-major, like the rows
        lb.append(v)
        ub.append(v)
    if cuts:
        idx = [c.index for c in cuts]
        G = np.stack([c.gradient for c in cuts])  # (M, 7)
        Bc = P.B[idx]  # (M, n)
        # row m: sum_j G[m, j] * (Bc[m] @ c_j) over the 7 arm joints
        rows.append(sp.hstack([sp.csr_matrix(G[:, j:j + 1] * Bc) for j in range(7)]
                              + [sp.csr_matrix((len(cuts), n))]))
        lb.append(np.array([c.bound for c in cuts]))
        ub.append(np.full(len(cuts), np.inf))
    return dict(h=H, g=g, a=sp.vstack(rows, format="csc"), lba=np.concatenate(lb),
                uba=np.concatenate(ub), lbx=np.repeat(P.lo, n), ubx=np.repeat(P.hi, n))


def _violation(d: dict, x: np.ndarray) -> float:
    """Largest constraint violation of ``x``, each row's divided by the row's largest
    coefficient (>= 1): in the unit of the variables (rad, m), whatever the row's unit."""
    A = sp.csr_matrix(d["a"])
    ax = A @ x
    scale = np.maximum(abs(A).max(axis=1).toarray().ravel(), 1.0)
    rows = np.maximum(d["lba"] - ax, ax - d["uba"]) / scale
    return float(max(np.max(rows, initial=0.0), np.max(d["lbx"] - x), np.max(x - d["ubx"]),
                     0.0))


def solve_qp(P: SplineProblem, cuts: list[LinearCut] | None = None, *, max_iter: int = 100,
             tol: float = 1e-7,
             feasibility_tol: float = 1e-6) -> QPResult:
    """Solve the QP of ``P`` (and ``cuts``) with OSQP or PROXQP (see the module docstring).

    Args:
        max_iter: the solver's iteration limit (OSQP: ADMM iterations, each one solve with a
            factorisation made once; PROXQP: its inner iterations), which also bounds the time.
        tol: the solver's absolute tolerance (and OSQP's relative one; its polished solution
            is exact whatever it is, a tighter one makes polishing fail more often).
        feasibility_tol: a solution that violates a constraint by more than this (in the
            variables' unit, see ``_violation``) is not accepted (``C`` None, status
            "inaccurate ...").

    Returns:
        :class:`QPResult`; ``C`` is None when OSQP did not solve it or the solution is not
        feasible to ``feasibility_tol``; ``status`` then says why ("primal infeasible": no
        spline meets the constraints; ``infeasible`` is then True).
    """
    cuts = list(cuts or [])
    d = assemble(P, cuts)
    Hd, Ad = _to_dm(d["h"]), _to_dm(d["a"])
    opts: dict = {"error_on_fail": False, "print_time": False}
    if cuts:
        name = "proxqp"
        opts["proxqp"] = {"eps_abs": tol, "max_iter": int(max_iter)}
    else:
        name = "osqp"
        opts["verbose"] = False
        opts["osqp"] = {"eps_abs": tol, "eps_rel": tol, "polish": True,
                        "max_iter": int(max_iter), "verbose": False}
    solver = ca.conic("smooth_qp", name, {"h": Hd.sparsity(), "a": Ad.sparsity()}, opts)
    r = solver(h=Hd, g=d["g"], a=Ad, lba=d["lba"], uba=d["uba"], lbx=d["lbx"], ubx=d["ubx"])
    st = solver.stats()
    status = f"QP {st.get('return_status', 'unknown')} ({name})"
    x = np.asarray(r["x"]).ravel()
    if not (st.get("success", False) and np.all(np.isfinite(x))):
        return QPResult(None, status, "infeasible" in status.lower())
    viol = _violation(d, x)
    if viol > feasibility_tol:
        return QPResult(None, f"QP inaccurate ({name}): constraints violated by {viol:.1e}")
    return QPResult(x.reshape(8, P.K + 3), status)


__all__ = ["QPResult", "assemble", "solve_qp"]

r"""Trajectory smoothing: a B-spline fit solved as a sparse QP (:mod:`kinematics.smooth_qp`),
with casadi ``Opti`` + IPOPT for the exact TCP-height constraint as the fallback.

The smoothed trajectory is a uniform cubic B-spline :math:`q(t) = \sum_j c_j B_j(t)` with
knots every :math:`h \approx` ``knot_dt`` over the trajectory's span, sampled back on the
trajectory's own time grid (the control rate). Its control points :math:`c_j \in
\mathbb{R}^8` solve

.. math::
    \min_c\; \lambda \sum_k w_k \,\|S (q(t_k) - r_k)\|^2 \Delta t
          + \int \|S\, q^{(m)}(t)\|^2 dt

    \text{s.t.}\; q^- \le c_j \le q^+,\quad |c_{j+1} - c_j| / h \le \dot q^{max},\quad
    |c_{j-1} - 2 c_j + c_{j+1}| / h^2 \le \ddot q^{max},

    q(t_0) = r_0,\; \dot q(t_0) = \dot q_0\ (\text{fixed start state}),\quad
    q(t_k) = r_k \text{ at grasp/release keyframes},

    z_{tcp}(q(t_k)) \ge \max(\min(z_{table} + h_{min},\, \underline z_k),\;
                             \underline z_k - \delta),
    \quad \underline z_k = \min_{|t_l - t_k| \le \tau} z_{tcp}(r_l),

with :math:`r_k` the (refined) input waypoints, :math:`S` = diag(1 / joint range), :math:`m`
= 2 (acceleration) or 3 (jerk) and :math:`\lambda = \omega_c^{2m}`: for the unconstrained
problem this is a low-pass filter :math:`1 / (1 + (\omega/\omega_c)^{2m})` with cut-off
:math:`\omega_c = 2\pi f_c` (``cutoff_hz``). :math:`w_k` is ``keyframe_weight`` within
``keyframe_window`` seconds of a keyframe (the arm should be still while the gripper moves),
else 1. The limit constraints hold for the continuous spline, not just at the samples
(convex-hull property of B-splines: the velocity is a quadratic B-spline with control points
:math:`(c_{j+1} - c_j)/h`; the acceleration is piecewise linear between its knot values), so
finite differences of the samples satisfy them too. The TCP height :math:`z_{tcp}` uses the
symbolic forward kinematics of :mod:`kinematics.symbolic_fk`: the TCP never gets lower than
the input's lowest point within :math:`\pm\tau` (``tcp_window``; the smoothed motion may lag
or lead the input that much) by more than :math:`\delta` (``tcp_drop``), nor closer than
:math:`h_{min}` to the table where the input was higher.

Everything but the TCP height is linear in the control points and the objective is a
positive-definite quadratic, so a round is a convex QP with a unique minimiser once the
height is linearised; IPOPT on the same problem converges to the same point, but casadi
builds its derivative functions anew for every call (most of its time here).

A solve that does not converge within ``max_iter`` iterations / ``max_wall_time`` seconds
returns the input (resampled to ``dt``) unchanged and says so in :class:`SmoothInfo`.
"""

from __future__ import annotations

import functools
import time
from typing import Literal, NamedTuple

import casadi as ca
import numpy as np

from kinematics.errors import OptionError
from kinematics.smooth_qp import solve_qp
from kinematics.spline import LinearCut, SplineProblem
from kinematics.symbolic_fk import SymbolicFK
from kinematics.trajectory import GRASP_HYSTERESIS, GRASP_THRESHOLD, JointTrajectory
from robots import panda
from robots.scene import CONTROL_DT, TABLE_TOP, SceneModel

_PRINT_LEVEL = 0  # IPOPT verbosity (5 to debug)
_EXPAND = False  # expanding the MX graph to SX costs more in construction than it saves
# m: extra height the QP's linearised TCP constraint asks for, so that the linearisation error
# (second order in the step from the previous round's spline) does not leave the true height
# below the bound and cost another round
_TCP_LIN_MARGIN = 5e-4
# QP solver iterations per unit of max_iter: an ADMM / proximal iteration is a solve with a
# factorisation made once, an IPOPT iteration a new factorisation
_QP_ITERATIONS = 20
# PROXQP's (the rounds with collision cuts): its iterations cost ~0.1 s each with 500-900 cut
# rows. Measured on 9 test episodes' raw and grounded plans (docs/kinematics_speed.md): every cut QP it solved
# took <= 0.07 s; those it did not ran to the limit, 2,000 iterations (20 x 100) taking up to
# 245 s, before IPOPT decided anyway (docs/kinematics_speed.md). 2 x 100 bounds such a round at
# ~25 s, deterministically, whatever the machine's load.
_PROXQP_ITERATIONS = 2


class SmoothInfo(NamedTuple):
    """What the smoother did.

    Attributes:
        success: the solver converged; False means the returned trajectory is the input.
        status: IPOPT's return status (e.g. "Solve_Succeeded", "Maximum_Iterations_Exceeded").
        iterations: IPOPT iterations (the QP rounds count none).
        solve_time: wall time of the whole call (s), build included.
        sum_sq_acc_before, sum_sq_acc_after: :math:`\\sum_k \\|a_k\\|^2` of the finite-difference
            accelerations (arm joints, rad^2/s^4) of the input (on the ``dt`` grid) and output.
        n_knots: number of spline intervals.
    """

    success: bool
    status: str
    iterations: int
    solve_time: float
    sum_sq_acc_before: float
    sum_sq_acc_after: float
    n_knots: int

    def __str__(self) -> str:
        ratio = self.sum_sq_acc_before / max(self.sum_sq_acc_after, 1e-300)
        return (f"smoothing {'ok' if self.success else 'FAILED (input returned)'}: "
                f"{self.status}, {self.iterations} IPOPT iterations, {self.solve_time:.3f} s, "
                f"{self.n_knots} knots; sum |a|^2 {self.sum_sq_acc_before:.3g} -> "
                f"{self.sum_sq_acc_after:.3g} (x{ratio:.1f} lower)")


def sum_sq_acc(traj: JointTrajectory) -> float:
    """:math:`\\sum_k \\|a_k\\|^2` over the arm joints' finite-difference accelerations."""
    if len(traj) < 3:
        return 0.0
    return float(np.sum(traj.accelerations()[:, :7] ** 2))


@functools.cache
def _tcp_z_function() -> ca.Function:
    """q_arm (7,) -> TCP height (m); built once per process."""
    fk = SymbolicFK.from_pinocchio(panda.pinocchio_panda().model, panda.TCP_FRAME)
    q = ca.SX.sym("q", fk.nq)
    return ca.Function("tcp_z", [q], [fk.position(q)[2]])


@functools.cache
def _tcp_z_gradient_function() -> ca.Function:
    """q_arm (7,) -> (TCP height (m), its gradient (7,)); built once per process."""
    q = ca.SX.sym("q", 7)
    z = _tcp_z_function()(q)
    return ca.Function("tcp_z_grad", [q], [z, ca.gradient(z, q)])


def _tcp_cuts(P: SplineProblem, C: np.ndarray, samples: np.ndarray, z_lb: np.ndarray,
              margin: float) -> list[LinearCut]:
    r"""The TCP-height constraints at ``samples`` linearised around the spline ``C``:
    :math:`z(\bar q) + \nabla z^T (q - \bar q) \ge \underline z + \text{margin}`."""
    q = P.samples(C)[samples, :7]
    z, g = _tcp_z_gradient_function().map(len(samples))(q.T)
    z, g = np.asarray(z).ravel(), np.asarray(g).T  # (M,), (M, 7)
    bound = z_lb[samples] + margin - z + np.einsum("mj,mj->m", g, q)
    return [LinearCut(int(i), g[m], float(bound[m])) for m, i in enumerate(samples)]


def _tcp_lower_bounds(ref: JointTrajectory, top: float, clearance: float, drop: float,
                      window: float) -> np.ndarray:
    """(N,) lower bounds of the TCP height (m) per sample of ``ref`` (see module docstring)."""
    z_ref = panda.tcp_positions(ref.q)[:, 2]
    dt = float(np.median(np.diff(ref.times)))
    wn = max(0, int(round(window / dt)))
    pad = np.pad(z_ref, wn, mode="edge")
    z_min = np.lib.stride_tricks.sliding_window_view(pad, 2 * wn + 1).min(axis=1)
    return np.maximum(np.minimum(top + clearance, z_min), z_min - drop) - 1e-4


def _sparse_dm(A: np.ndarray) -> ca.DM:
    r, c = np.nonzero(A)
    return ca.DM.triplet(r.tolist(), c.tolist(), ca.DM(A[r, c]), A.shape[0], A.shape[1])


def _solve_nlp(P: SplineProblem, fk_samples: np.ndarray, z_lb: np.ndarray, c_init: np.ndarray,
               ipopt: dict, cuts: list[LinearCut]) -> tuple[np.ndarray | None, dict]:
    """Build the Opti problem of ``P`` with the TCP constraint at ``fk_samples`` and solve
    it with IPOPT."""
    K, h, N = P.K, P.h, len(P.ref)
    lo, hi = P.lo, P.hi
    Sd = ca.DM(1.0 / (hi - lo))
    opti = ca.Opti()
    C = opti.variable(8, K + 3)
    Q = C @ _sparse_dm(P.B).T  # (8, N) samples
    E = (Q - ca.DM(P.ref.q.T)) * ca.repmat(Sd, 1, N)
    track = P.lam * P.dt * ca.sum2(ca.sum1(E**2) * ca.DM(P.w).T)
    A = (C[:, :-2] - 2 * C[:, 1:-1] + C[:, 2:]) / h**2  # (8, K+1) acceleration at knots
    As = A * ca.repmat(Sd, 1, K + 1)
    if P.m == 2:  # exact integral of the piecewise-linear acceleration squared
        effort = h / 3 * ca.sum1(ca.sum2(As[:, :-1] ** 2 + As[:, :-1] * As[:, 1:]
                                         + As[:, 1:] ** 2))
    else:  # piecewise-constant jerk
        effort = ca.sumsqr((As[:, 1:] - As[:, :-1]) / h) * h
    opti.minimize((track + effort) / P.T)
    # limits (continuous time, convex hull of the control points)
    opti.subject_to(opti.bounded(ca.repmat(ca.DM(lo), 1, K + 3), C,
                                 ca.repmat(ca.DM(hi), 1, K + 3)))
    V = (C[:, 1:] - C[:, :-1]) / h
    opti.subject_to(opti.bounded(-ca.repmat(ca.DM(P.vmax), 1, K + 2), V,
                                 ca.repmat(ca.DM(P.vmax), 1, K + 2)))
    opti.subject_to(opti.bounded(-ca.repmat(ca.DM(P.amax), 1, K + 1), A,
                                 ca.repmat(ca.DM(P.amax), 1, K + 1)))
    # start state, pinned keyframes, arm pins
    for eq in P.equalities:
        nj = eq.values.shape[1]
        opti.subject_to(C[:nj, :] @ _sparse_dm(eq.rows).T == ca.DM(eq.values.T))
    # TCP height (symbolic FK) at the chosen samples
    if len(fk_samples):
        j = np.asarray(fk_samples)
        Qj = C @ _sparse_dm(P.B[j]).T
        opti.subject_to(_tcp_z_function().map(len(j))(Qj[:7, :]) >= ca.DM(z_lb[j]).T)
    # linear cuts on samples (linearised collision distances from the caller)
    if cuts:
        idx = [c.index for c in cuts]
        Gm = np.stack([c.gradient for c in cuts])  # (M, 7)
        Qc = C[:7, :] @ _sparse_dm(P.B[idx]).T  # (7, M)
        lhs = ca.sum1(ca.DM(Gm.T) * Qc)
        opti.subject_to(lhs >= ca.DM([c.bound for c in cuts]).T)
    opti.set_initial(C, c_init)
    opti.solver("ipopt", {"expand": _EXPAND, "print_time": False, "error_on_fail": False},
                dict({"print_level": _PRINT_LEVEL, "sb": "yes", "tol": 1e-6,
                      "constr_viol_tol": 1e-7, "mu_strategy": "adaptive"}, **ipopt))
    try:
        Cv = np.asarray(opti.solve().value(C))
    except RuntimeError:  # casadi raises when IPOPT does not succeed
        Cv = None
    return Cv, opti.stats()


def smooth(traj: JointTrajectory, scene: SceneModel | None = None, dt: float = CONTROL_DT, *,
           knot_dt: float = 0.1, cutoff_hz: float = 1.0, minimize: str = "acceleration",
           start_velocity: np.ndarray | None = None, pin_keyframes: bool = True,
           keyframe_window: float = 0.2, keyframe_weight: float = 10.0,
           weights: np.ndarray | None = None, tcp_constraint: bool = True,
           table_clearance: float = 0.015, tcp_drop: float = 0.005, tcp_window: float = 0.3,
           cuts: list[LinearCut] | None = None,
           arm_pins: list[tuple[float, np.ndarray]] | None = None,
           max_iter: int = 100, max_wall_time: float = 2.0, max_rounds: int = 3,
           solver: Literal["qp", "ipopt"] = "qp",
           threshold: float = GRASP_THRESHOLD, hysteresis: float = GRASP_HYSTERESIS,
           ) -> tuple[JointTrajectory, SmoothInfo]:
    """Smooth ``traj`` on the ``dt`` grid (see the module docstring for the problem).

    The TCP-height constraint is generated lazily (:func:`_solve_rounds`).

    Args:
        traj: (refined) trajectory; resampled to ``dt`` first when it is not on that grid.
        scene: a scene model (:class:`robots.scene.SceneModel`); only its table height is read
            (default ``robots.scene.TABLE_TOP``).
        dt: output sample period (s), the control rate.
        knot_dt: spline knot spacing (s); shorter follows the input more closely but costs
            more solver time.
        cutoff_hz: cut-off frequency f_c of the equivalent low-pass filter (Hz).
        minimize: "acceleration" or "jerk".
        start_velocity: (8,) joint velocity at t_0 (default: at rest).
        pin_keyframes: pin q at the grasp/release keyframes to the input's.
        keyframe_window, keyframe_weight: extra tracking weight near keyframes (s, factor).
        weights: optional (N,) per-sample tracking weights, multiplied in (the pipeline raises
            them where a smoothed trajectory collided).
        tcp_constraint: enforce the TCP-height constraint (symbolic FK).
        arm_pins: (time in s, 7 arm joint angles) pairs the spline must pass through; the
            pipeline pins the input's own waypoints around its keyframes.
        cuts: extra linear constraints on samples (:class:`LinearCut`); the pipeline passes
            collision distances linearised around the previous smoothing round (sequential
            convexification, as in TrajOpt).
        table_clearance: h_min (m); tcp_drop: delta (m); tcp_window: tau (s).
        max_iter: iteration limit of each solve: IPOPT's iterations; the QP solver gets
            ``_QP_ITERATIONS`` times as many (OSQP), ``_PROXQP_ITERATIONS`` times with cut
            rows (PROXQP; see :func:`kinematics.smooth_qp.solve_qp`).
        max_wall_time: wall-time limit (s) of the whole call: IPOPT gets what is left of it.
        max_rounds: rounds of lazy TCP-constraint generation.
        solver: "qp" solves every round as the QP of :mod:`kinematics.smooth_qp`, the TCP
            height linearised around the previous round's spline (sequential convexification:
            a fixed point is a KKT point of the exact problem) and asked for
            ``_TCP_LIN_MARGIN`` more; a round the QP solver does not solve goes to IPOPT with
            the exact TCP height, unless it proved the exact problem infeasible (a round
            without TCP rows). "ipopt" solves every round with IPOPT (the exact problem;
            slower: it builds derivative functions per call).

    Returns:
        (trajectory on the ``dt`` grid, :class:`SmoothInfo`). On failure the trajectory is the
        resampled input and ``info.success`` is False.
    """
    t_start = time.perf_counter()
    _check_options(minimize, dt, knot_dt, solver)
    ref = traj if traj.is_uniform(dt) else traj.resample(dt)
    before = sum_sq_acc(ref)
    P, zlb = _problem(ref, scene, knot_dt=knot_dt, cutoff_hz=cutoff_hz, minimize=minimize,
                      start_velocity=start_velocity, pin_keyframes=pin_keyframes,
                      keyframe_window=keyframe_window, keyframe_weight=keyframe_weight,
                      weights=weights, tcp_constraint=tcp_constraint,
                      table_clearance=table_clearance, tcp_drop=tcp_drop, tcp_window=tcp_window,
                      arm_pins=arm_pins, threshold=threshold, hysteresis=hysteresis)
    Cv, status, iters = _solve_rounds(P, zlb, list(cuts or []), solver=solver, max_iter=max_iter,
                                      max_rounds=max_rounds, tcp_constraint=tcp_constraint,
                                      deadline=t_start + float(max_wall_time))
    elapsed = time.perf_counter() - t_start
    if Cv is None:
        return ref, SmoothInfo(False, status, iters, elapsed, before, before, P.K)
    out = ref.with_q(np.clip(P.samples(Cv), P.lo, P.hi))
    return out, SmoothInfo(True, status, iters, elapsed, before, sum_sq_acc(out), P.K)


def _check_options(minimize: str, dt: float, knot_dt: float, solver: str) -> None:
    """Refuse :func:`smooth`'s option values it has no meaning for (:class:`OptionError`)."""
    if minimize not in ("acceleration", "jerk"):
        raise OptionError(f"minimize must be 'acceleration' or 'jerk', got {minimize!r}")
    if not (np.isfinite(dt) and dt > 0 and np.isfinite(knot_dt) and knot_dt > 0):
        raise OptionError(f"dt and knot_dt must be positive seconds, got {dt!r}, {knot_dt!r}")
    if solver not in ("qp", "ipopt"):
        raise OptionError(f"solver must be 'qp' or 'ipopt', got {solver!r}")


def _problem(ref: JointTrajectory, scene: SceneModel | None, *, knot_dt: float, cutoff_hz: float,
             minimize: str, start_velocity: np.ndarray | None, pin_keyframes: bool,
             keyframe_window: float, keyframe_weight: float, weights: np.ndarray | None,
             tcp_constraint: bool, table_clearance: float, tcp_drop: float, tcp_window: float,
             arm_pins: list[tuple[float, np.ndarray]] | None, threshold: float,
             hysteresis: float) -> tuple[SplineProblem, np.ndarray]:
    """:func:`smooth`'s problem on the uniform grid of ``ref``: the spline problem (tracking
    weights raised near the keyframes, the keyframes and ``arm_pins`` pinned) and the TCP
    height's lower bound per sample (``-inf`` without the constraint)."""
    N = len(ref)
    t = ref.times
    v0 = np.zeros(8) if start_velocity is None else np.asarray(start_velocity, float).reshape(8)
    w = np.ones(N) if weights is None else np.asarray(weights, float).reshape(N).copy()
    keyframes = ref.keyframes(threshold, hysteresis) if pin_keyframes else []
    for kf in keyframes:
        w[np.abs(t - kf.time) <= keyframe_window] *= keyframe_weight
    P = SplineProblem(ref, knot_dt, cutoff_hz, 2 if minimize == "acceleration" else 3, v0,
                      [kf.index for kf in keyframes], w, list(arm_pins or []))
    if tcp_constraint:
        top = TABLE_TOP if scene is None else float(scene.table_top)
        zlb = _tcp_lower_bounds(ref, top, table_clearance, tcp_drop, tcp_window)
    else:
        zlb = np.full(N, -np.inf)
    return P, zlb


def _solve_rounds(P: SplineProblem, zlb: np.ndarray, cuts: list[LinearCut], *, solver: str,
                  max_iter: int, max_rounds: int, tcp_constraint: bool,
                  deadline: float) -> tuple[np.ndarray | None, str, int]:
    """Solve ``P`` -> (spline coefficients or None, solver status, IPOPT iterations).

    The TCP-height constraint is generated lazily: a round solves with the constraint at the
    samples where an earlier round violated it (+-2 samples; none at first), evaluates the
    bound at every sample numerically, and stops when nothing is violated (``max_rounds``
    rounds at most). The result satisfies the constraint at every sample, at the cost of one
    solve when it is inactive, which is the common case. Each round is the QP (``solver="qp"``,
    the TCP height linearised) or, where that did not solve it, IPOPT until ``deadline``
    (:func:`time.perf_counter` s).
    """
    N = len(zlb)
    c_init = P.initial_guess()
    fk_samples = np.zeros(0, dtype=int)
    ipopt = {"max_iter": int(max_iter)}
    status, iters, Cv = "not run", 0, None
    for _ in range(max(1, max_rounds)):
        Cv = None
        if solver == "qp":
            lin = _tcp_cuts(P, c_init, fk_samples, zlb, _TCP_LIN_MARGIN) if len(fk_samples) \
                else []
            rows = cuts + lin
            Cv, status, infeasible = solve_qp(
                P, rows, max_iter=(_PROXQP_ITERATIONS if rows else _QP_ITERATIONS) * max_iter)
            if infeasible and not lin:
                break  # the exact problem has no solution: IPOPT would only confirm it
        if Cv is None:  # IPOPT (exact TCP height): solver="ipopt", or the QP did not solve it
            left = deadline - time.perf_counter()
            if left <= 0:
                status = "Maximum_WallTime_Exceeded"
                break
            Cv, stats = _solve_nlp(P, fk_samples, zlb, c_init, dict(ipopt, max_wall_time=left),
                                   cuts)
            status = str(stats.get("return_status", "unknown"))
            iters += int(stats.get("iter_count", 0))
            ok = Cv is not None and np.all(np.isfinite(Cv)) and (
                bool(stats.get("success", False)) or status == "Solved_To_Acceptable_Level")
            if not ok:
                Cv = None
                break
        if not tcp_constraint:
            break
        z = np.asarray(_tcp_z_function().map(N)(P.samples(Cv)[:, :7].T)).ravel()
        bad = np.flatnonzero(z < zlb - 1e-6)
        if len(bad) == 0:
            break
        grown = np.unique(np.clip(np.concatenate([bad + d for d in range(-2, 3)]), 0, N - 1))
        fk_samples = np.union1d(fk_samples, grown)
        c_init = Cv
    else:
        status = f"TCP height still violated after {max_rounds} rounds"
        Cv = None
    return Cv, status, iters

"""Finite-horizon tracking LQR on a compiled Riccati function, and the plan it returns.

Problem (time steps t = 0..T−1, states x_0..x_T, x_0 given):

    minimise  Σ_{t=1..T} (x_t − r_t)ᵀ Q_t (x_t − r_t) + Σ_{t=0..T−1} u_tᵀ R_t u_t + (x_T − r_T)ᵀ Q_f (x_T − r_T)
    subject to x_{t+1} = A x_t + B u_t.

The optimal control is affine in the state, u_t = k_t − K_t x_t (backward Riccati recursion, see
:mod:`control._riccati`), and a robot following the plan from a perturbed state uses the equivalent form
u_t = u*_t − K_t (x_t − x*_t) around the optimal rollout (x*, u*).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from . import _riccati
from ._checks import flag, float_array, frozen, frozen_copy, integer, real, same_numbers
from .systems import LinearSystem

__all__ = ["DEFAULT_CONTROL_WEIGHT", "RiccatiFunctionInfo", "TrackingLQR", "TrackingPlan", "riccati_functions_built",
           "riccati_numpy"]

DEFAULT_CONTROL_WEIGHT = 1e-2
"""Default R = r I, in s⁴/m² for an acceleration-controlled double integrator with positions in m.

For a precision q (1/m²) per axis the tracking gains approach those of the continuous-time LQR with the same
ratio q / r: stiffness ≈ sqrt(q / r) (1/s²) and damping ≈ sqrt(2 sqrt(q / r)) (1/s). With r = 1e-2 and
variances of 1e-2..1 m² (q = 1..100) the stiffness is 10..100 1/s² (natural frequency 3..10 rad/s).

Metre-scale demonstrations (a reaching motion recorded in m, as on a real arm) have far smaller variances: a few
cm² where they vary (1e-4..1e-3 m²) and, at via-points of 1 mm or less, the precision cap
``DEFAULT_MAX_PRECISION`` = 1e6 1/m² (``min_variance`` = 1e-6 m²). With r = 1e-2 the via-points' stiffness is
then sqrt(1e6 / 1e-2) = 1e4 1/s² (100 rad/s; up to 9e4 N/m through the Panda's task inertia, up to 9 kg in its
heaviest direction), far above the 10..3000 N/m that frankx documents for the Franka's translational stiffness. **For
metre-scale data take R = 0.1** (the peg-in-hole task's): the stiffest point gets
sqrt(1e6 / 0.1) ≈ 3200 1/s² at most (56 rad/s, a few 1e3 N/m) and a free motion with variances of
1e-4..1e-3 m² 100..300 1/s² (10..17 rad/s). The rule behind it: choose r = q_max / k_max², with k_max the largest
stiffness (1/s²) the robot should render and q_max the largest precision of the plan; the stiffness goes as
1/sqrt(r), so check the exported stiffness in N/m (``robots.export.plan_file`` with the task inertia) and raise r,
or ``min_variance``, when it exceeds what the robot's controller accepts.
"""

_SYMMETRY_RTOL = 1e-9

AFFINE_HALF_MIN = 64
"""From this horizon on, ``TrackingLQR.prepare(T, reuse=True)`` also compiles the affine pass of half the horizon."""


@dataclass(frozen=True, repr=False)
class TrackingPlan:
    """An optimal tracking plan: rollout, time-varying gains and the reference it tracks.

    For a :class:`~control.DoubleIntegrator` the control is the Cartesian acceleration (jerk for order 3),
    so the gains are in acceleration units: :attr:`stiffness` in 1/s², :attr:`damping` in 1/s (multiply by
    a mass or an inertia matrix for a force-level impedance).

    Attributes
    ----------
    times : ndarray, shape (T+1,)
        Time of each state: ``states[0]`` = x0 at ``times[0]``, the reference r_t at ``times[t]``, t = 1..T.
    dt : float
        Time step in seconds.
    states : ndarray, shape (T+1, n_states)
        Optimal rollout x*_0..x*_T from x0.
    controls : ndarray, shape (T, n_controls)
        Optimal controls u*_0..u*_{T−1}, applied over [times[t], times[t+1]).
    gains : ndarray, shape (T, n_controls, n_states)
        Feedback gains K_t.
    feedforward : ndarray, shape (T, n_controls)
        Feedforward k_t, with u*_t = k_t − K_t x*_t.
    reference : ndarray, shape (T, n_states)
        Tracked states r_1..r_T (stored without a copy).
    Q : ndarray, shape (T, n_states, n_states)
        Tracking precision Q_1..Q_T (stored without a copy).
    cost : float
        Optimal cost from x0, terminal weight included.
    position_dim : int
        Number of position states (the leading block of the state).
    """

    times: np.ndarray
    dt: float
    states: np.ndarray
    controls: np.ndarray
    gains: np.ndarray
    feedforward: np.ndarray
    reference: np.ndarray
    Q: np.ndarray
    cost: float
    position_dim: int

    def __post_init__(self):
        for field in ("times", "states", "controls", "gains", "feedforward", "reference", "Q"):
            array = getattr(self, field)
            if array.flags.writeable:  # a read-only view: the plan cannot be changed through its arrays
                view = array.view()
                view.setflags(write=False)
                object.__setattr__(self, field, view)

    def __repr__(self) -> str:
        d = self.position_dim
        k = np.trace(self.gains[:, :, :d], axis1=1, axis2=2) / d
        return (f"TrackingPlan({self.horizon} steps of {self.dt:g} s, t = {self.times[0]:g}..{self.times[-1]:g}, "
                f"{self.states.shape[1]} states ({d} positions), {self.controls.shape[1]} controls, stiffness "
                f"{k.min():.3g}..{k.max():.3g} (mean of the diagonal), cost {self.cost:.4g})")

    @property
    def horizon(self) -> int:
        """Number of control steps T."""
        return self.gains.shape[0]

    @property
    def stiffness(self) -> np.ndarray:
        """Position block of the gains K_t, shape (T, n_controls, position_dim), 1/s² for a double integrator.

        The Cartesian stiffness of the closed loop u = … − K_p (p − p*) at each step; not symmetric in general
        (full Q couples the axes).
        """
        return self.gains[:, :, : self.position_dim]

    @property
    def damping(self) -> np.ndarray:
        """Velocity block of the gains K_t, shape (T, n_controls, position_dim), 1/s for a double integrator."""
        d = self.position_dim
        if self.gains.shape[2] < 2 * d:
            raise ValueError(f"the state has {self.gains.shape[2]} entries: no velocity block after {d} positions")
        return self.gains[:, :, d : 2 * d]

    def control_at(self, t: int, x: ArrayLike) -> np.ndarray:
        """Feedback control u_t = u*_t − K_t (x − x*_t) at step t (0..T−1) from state x, shape (n_states,)."""
        t = integer(t, "t")
        if not 0 <= t < self.horizon:
            raise ValueError(f"t is {t}, expected a step index in [0, {self.horizon - 1}]")
        x = float_array(x, "x")
        if x.shape != (self.states.shape[1],):
            raise ValueError(f"x has shape {x.shape}, expected ({self.states.shape[1]},)")
        return self.controls[t] - self.gains[t] @ (x - self.states[t])


@dataclass(frozen=True)
class RiccatiFunctionInfo:
    """How a horizon's Riccati function was built: JIT status and the seconds spent building and compiling it."""

    horizon: int
    jit: bool
    build_time: float
    compile_time: float


def riccati_functions_built() -> int:
    """How many Riccati functions this process has built (and compiled) so far, over every :class:`TrackingLQR`.

    A function is built once per shape and cached; the count does not change inside a control loop whose
    horizons were prepared (:meth:`TrackingLQR.prepare`, :meth:`~control.RecedingPlanner.prepare`).
    """
    return _riccati.get_riccati_function.cache_info().misses


def _contiguous(value: ArrayLike, name: str) -> np.ndarray:
    array = float_array(value, name)
    return array if array.flags.c_contiguous else np.ascontiguousarray(array)


def _check_symmetric_psd(M: np.ndarray, name: str, definite: bool = False) -> None:
    """Full numpy check of a few small matrices (..., k, k); used where the compiled function does not check."""
    if not np.isfinite(M).all():
        raise ValueError(f"{name} contains non-finite values")
    scale = max(float(np.abs(M).max(initial=0.0)), np.finfo(float).tiny)
    asymmetry = float(np.abs(M - np.swapaxes(M, -1, -2)).max(initial=0.0))
    if asymmetry > _SYMMETRY_RTOL * scale:
        raise ValueError(f"{name} is not symmetric (max |M − Mᵀ| = {asymmetry:.3g})")
    smallest = float(np.linalg.eigvalsh((M + np.swapaxes(M, -1, -2)) / 2).min(initial=np.inf))
    if definite and not smallest > 0:
        raise ValueError(f"{name} is not positive definite (smallest eigenvalue {smallest:.3g})")
    if smallest < -_riccati.PSD_RTOL * scale * M.shape[-1]:
        raise ValueError(f"{name} is not positive semi-definite (smallest eigenvalue {smallest:.3g})")


def _control_weight(R: ArrayLike, m: int) -> np.ndarray:
    """R as (m, m) or (T, m, m), symmetric positive definite (validated once, at construction)."""
    R = _contiguous(R, "R")
    if R.ndim == 0:
        if not (np.isfinite(R) and R > 0):
            raise ValueError(f"R is {float(R)}, expected a positive scalar (R = r I) or a matrix")
        R = float(R) * np.eye(m)
    if R.ndim not in (2, 3) or R.shape[-2:] != (m, m):
        raise ValueError(f"R has shape {R.shape}, expected a scalar, ({m}, {m}) or (T, {m}, {m})")
    if R.ndim == 3 and R.shape[0] == 0:
        raise ValueError("R has T = 0 matrices")
    _check_symmetric_psd(R, "R", definite=True)
    R = np.ascontiguousarray((R + np.swapaxes(R, -1, -2)) / 2)
    R.setflags(write=False)
    return R


def _raise_on_fault(out: dict, reference: np.ndarray, Q: np.ndarray) -> None:
    """Raise for an invalid Q flagged by the compiled function or a non-finite solution (naming the culprit)."""
    if out["invalid_Q"] is not None:  # also catches non-finite Q
        t = out["invalid_Q"]
        _check_symmetric_psd(Q[t], f"Q[{t}] (the precision of x_{t + 1})")
        raise ValueError(f"Q[{t}] (the precision of x_{t + 1}) is not symmetric positive semi-definite")
    if not math.isfinite(out["cost"]):  # any non-finite input propagates into the cost-to-go constant
        if not np.isfinite(reference).all():
            raise ValueError("reference contains non-finite values")
        finite = np.isfinite(Q).all(axis=(1, 2))  # e.g. an infinite diagonal passes the compiled check
        if not finite.all():
            t = int(np.argmin(finite))
            raise ValueError(f"Q[{t}] (the precision of x_{t + 1}) contains non-finite values")
        raise FloatingPointError("the LQR solution overflowed; reduce the precision Q (e.g. max_precision) "
                                 "or increase the control weight R")


class TrackingLQR:
    """Finite-horizon LQR tracking a time-varying reference with full, time-varying precision matrices.

    Parameters
    ----------
    system : LinearSystem
        Dynamics x_{t+1} = A x_t + B u_t (e.g. :class:`~control.DoubleIntegrator`).
    R : float or array-like, shape (n_controls, n_controls) or (T, n_controls, n_controls)
        Control weight, symmetric positive definite; a scalar r means r I. See :data:`DEFAULT_CONTROL_WEIGHT`
        for units and the resulting gains (for metre-scale demonstrations R = 0.1, and why).
    jit : bool, optional
        Compile the CasADi function to C (needs a C compiler: ``$CC`` or ``gcc``). Default: on unless the
        environment variable ``GMRGP_CONTROL_JIT`` is 0/false/off. Without a compiler, or if compilation
        fails (then with a ``RuntimeWarning``), it runs in CasADi's virtual machine, which is much slower
        (``examples/bench_control.py`` measures both).

    Notes
    -----
    The compiled function (backward Riccati recursion as one CasADi step lifted with ``mapaccum``, forward rollout,
    symmetry / PSD check of Q) is built once per (n_states, n_controls, T, sparsity of A and B, time-varying
    R, jit) and cached for the process; later solves of that shape only bind the numpy buffers and run.
    """

    def __init__(self, system: LinearSystem, R: ArrayLike = DEFAULT_CONTROL_WEIGHT, *, jit: bool | None = None):
        if not isinstance(system, LinearSystem):
            raise TypeError(f"system is a {type(system).__name__}, expected a control.LinearSystem")
        self.system = system
        self.R = _control_weight(R, system.n_controls)
        self.jit = _riccati.jit_default() if jit is None else flag(jit, "jit")
        self._A_key = _riccati.sparsity_key(system.A)
        self._B_key = _riccati.sparsity_key(system.B)
        self._A_nz = _riccati.nonzero_values(system.A, self._A_key)
        self._B_nz = _riccati.nonzero_values(system.B, self._B_key)
        self._horizons: dict[tuple[int, str], tuple[_riccati.RiccatiFunction, np.ndarray]] = {}  # (function, times)
        self._checked_terminal: np.ndarray | None = None  # the last terminal weight that passed the check

    def _riccati_function(self, T: int, kind: str = "full") -> tuple[_riccati.RiccatiFunction, np.ndarray]:
        if (T, kind) not in self._horizons:
            key = _riccati.RiccatiKey(self.system.n_states, self.system.n_controls, T, self._A_key, self._B_key,
                                    self.R.ndim == 3, self.jit, kind)
            time_axis = self.system.dt * np.arange(T + 1)
            time_axis.setflags(write=False)
            self._horizons[T, kind] = (_riccati.get_riccati_function(key), time_axis)
        return self._horizons[T, kind]

    def prepare(self, T: int, *, reuse: bool = False) -> RiccatiFunctionInfo:
        """Build (and compile) the Riccati function for horizon T now instead of at the first :meth:`solve`.

        ``reuse``: the functions that :meth:`solve` with a ``factor_cache`` uses instead (the recursion that
        keeps its factors, and the affine pass from them, also for half the horizon from ``AFFINE_HALF_MIN`` steps:
        a receding horizon's later problems run half the padded steps); the times reported are their sums.
        """
        T = integer(T, "T", minimum=1)
        plan = [(T, "full")]
        if flag(reuse, "reuse") and self.R.ndim == 2:
            plan = [(T, "factors"), (T, "affine")] + ([(-(-T // 2), "affine")] if T >= AFFINE_HALF_MIN else [])
        functions = [self._riccati_function(h, kind)[0] for h, kind in plan]
        return RiccatiFunctionInfo(T, all(f.jit for f in functions), sum(f.build_time for f in functions),
                                   sum(f.compile_time for f in functions))

    def solve(self, x0: ArrayLike, reference: ArrayLike, Q: ArrayLike, *, terminal_weight: ArrayLike | None = None,
              t0: float = 0.0, horizon: int | None = None, factor_cache: dict | None = None) -> TrackingPlan:
        """Optimal plan from x0 tracking ``reference`` with precision ``Q``.

        Parameters
        ----------
        x0 : array-like, shape (n_states,)
            Initial state (at time ``t0``).
        reference : array-like, shape (T, n_states)
            Reference states r_1..r_T for x_1..x_T.
        Q : array-like, shape (T, n_states, n_states) or (n_states, n_states)
            Tracking precision Q_1..Q_T, symmetric positive semi-definite (cross terms kept); a single matrix
            is used at every step. Symmetry and semi-definiteness (up to a relative tolerance of 1e-9 of the
            trace) are checked inside the compiled function.
        terminal_weight : float or array-like, shape (n_states, n_states), optional
            Extra weight Q_f on x_T − r_T, symmetric PSD; a scalar w means w I.
        t0 : float, default 0.0
            Time of x0; the plan's times are t0 + dt · (0..T).
        horizon : int, optional
            Solve with the compiled function of this horizon (>= T) instead of T's, so that problems of several
            lengths share one compiled function (a receding horizon). The steps after T get Q = 0, the terminal
            weight is added to Q_T: zero-cost steps leave a zero cost-to-go at zero, so the plan (T steps) is
            the same as without padding.
        factor_cache : dict, optional
            Kept between calls (a receding horizon): the per-step factors of the recursion (gains, L⁻¹ G, the
            Cholesky factor of R + BᵀPB and P̃), which depend on Q, R and the terminal weight alone. When Q is
            the end of the Q of the call that filled it and the terminal weight is the same, only the affine part
            (the reference's) and the rollout run, with the same operations: the plan is that of a full solve (to
            rounding). Not for a time-varying R.

        Returns
        -------
        TrackingPlan

        Raises
        ------
        ValueError
            If an argument has the wrong shape, is non-finite, T = 0, or Q (or the terminal weight) is not
            symmetric positive semi-definite; the message names the argument (and the offending Q[t]).
        FloatingPointError
            If the solution overflows (remedy in the message).
        """
        x0, reference, Q, T = self._checked_problem(x0, reference, Q)
        Q_f = self._terminal_weight(terminal_weight)
        t0 = real(t0, "t0")
        T_fn = T if horizon is None else integer(horizon, "horizon", minimum=1)
        if T_fn < T:
            raise ValueError(f"horizon is {T_fn}, expected at least T = {T} (the steps of reference)")
        if factor_cache is None or self.R.ndim == 3:
            Q_in, r_in, R_in, Q_f_in = self._padded(Q, reference, Q_f, T_fn)
            function, time_axis = self._riccati_function(T_fn)
            out = function(Q_in, r_in, R_in, np.concatenate((x0, self._A_nz, self._B_nz, Q_f_in.ravel())))
        else:
            out, time_axis = self._solve_with_factors(factor_cache, x0, reference, Q, Q_f, T_fn)
        _raise_on_fault(out, reference, Q)
        out["states"][0] = x0
        if T_fn > T:
            out = {field: out[field][: T + 1 if field == "states" else T]
                   for field in ("states", "controls", "gains", "feedforward")} | {"cost": out["cost"]}
            time_axis = time_axis[: T + 1]
        for field in ("states", "controls", "gains", "feedforward"):
            out[field].setflags(write=False)
        return TrackingPlan(
            times=time_axis if t0 == 0 else t0 + time_axis, dt=self.system.dt, states=out["states"],
            controls=out["controls"], gains=out["gains"], feedforward=out["feedforward"], reference=reference,
            Q=Q, cost=out["cost"], position_dim=self.system.position_dim,
        )

    def _solve_with_factors(self, cache: dict, x0: np.ndarray, reference: np.ndarray, Q: np.ndarray,
                            Q_f: np.ndarray, T_fn: int) -> tuple[dict, np.ndarray]:
        """The compiled solve through ``cache`` (:meth:`solve`'s ``factor_cache``): the affine pass from the kept
        factors when Q is the end of the kept Q with the same terminal weight, else the recursion that keeps them.

        The kept arrays run ``rows`` = T + (T_fn padded) rows, zero after the T steps of the solve that kept them (the
        terminal weight on its last Q); the factors and Q's lower triangles are kept last step first, as the affine
        function reads them (:func:`control._riccati._affine_graph`), the gains in forward order. A problem of T' <= T
        steps, the end of that one (shift = T − T'), takes its rows as they are (views: zero factors and Q after its
        end are zero-cost steps).
        """
        T, n, m = Q.shape[0], self.system.n_states, self.system.n_controls
        entry = cache.get("entry")
        if entry is not None and entry["lqr"] is self:
            shift, rows = entry["T"] - T, entry["rows"]
            # the shortest prepared affine function that holds the T steps (zero-cost steps after them: the same
            # numbers whatever the padding)
            T_affine = min((h for h, kind in self._horizons if kind == "affine" and T <= h <= T_fn), default=T_fn)
            steps, _ = _riccati.affine_layout(n, m, T_affine)
            if shift >= 0 and shift + steps <= rows and (entry["Q_f"] is Q_f or np.array_equal(entry["Q_f"], Q_f)) \
                    and same_numbers(entry["Q"][shift:], Q):
                r_in = np.zeros((steps, n))
                r_in[steps - T:] = reference[::-1]  # last step first, after the padding
                params = np.concatenate((x0, self._A_nz, self._B_nz, entry["cost_to_go"][shift]))
                function, time_axis = self._riccati_function(T_affine, "affine")
                lo = rows - shift - steps
                gains = entry["gains"][shift : shift + T_affine]  # read-only: the plans' views of it
                out = function.affine(entry["Q_rev"][lo : lo + steps], r_in, entry["F_rev"][lo : lo + steps], gains,
                                      params)
                out["gains"] = gains
                return out, time_axis
        Q_in, r_in, R_in, Q_f_in = self._padded(Q, reference, Q_f, T_fn)
        function, time_axis = self._riccati_function(T_fn, "factors")
        out = function(Q_in, r_in, R_in, np.concatenate((x0, self._A_nz, self._B_nz, Q_f_in.ravel())))
        if out["invalid_Q"] is None and np.isfinite(out["cost"]):
            steps, lower = _riccati.affine_layout(n, m, T_fn)
            rows = T + steps
            factors, gains, Q_kept = np.zeros((rows, out["factors"].shape[1])), np.zeros((rows, m, n)), \
                np.zeros((rows, n, n))
            factors[:T], gains[:T], Q_kept[:T] = out["factors"][:T], out["gains"][:T], Q
            Q_kept[T - 1] += Q_f  # the terminal weight on Q_T, as _padded puts it
            Q_rev = np.ascontiguousarray(Q_kept.reshape(rows, n * n)[::-1, lower])
            F_rev = np.ascontiguousarray(factors[::-1])
            for array in (F_rev, gains, Q_rev):
                array.setflags(write=False)
            cache["entry"] = {"lqr": self, "Q": Q if frozen(Q) else frozen_copy(Q),
                              "Q_f": Q_f if frozen(Q_f) else frozen_copy(Q_f), "T": T,
                              "rows": rows, "F_rev": F_rev, "gains": gains, "Q_rev": Q_rev,
                              "cost_to_go": out["cost_to_go"]}
        return out, time_axis

    def _checked_problem(self, x0: ArrayLike, reference: ArrayLike,
                         Q: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
        """x0 (n,), reference (T, n) and Q (T, n, n) as contiguous float arrays, and T; ValueError naming the
        argument otherwise (the symmetry and PSD checks of Q are left to the compiled function)."""
        n = self.system.n_states
        reference = _contiguous(reference, "reference")
        if reference.ndim != 2 or reference.shape[1] != n:
            raise ValueError(f"reference has shape {reference.shape}, expected (T, {n}): one state per step")
        T = reference.shape[0]
        if T == 0:
            raise ValueError("reference has T = 0 steps, expected at least one")
        x0 = _contiguous(x0, "x0")
        if x0.shape != (n,):
            raise ValueError(f"x0 has shape {x0.shape}, expected ({n},)")
        if not np.isfinite(x0).all():
            raise ValueError("x0 contains non-finite values")
        Q = _contiguous(Q, "Q")
        if Q.shape == (n, n):
            Q = np.ascontiguousarray(np.broadcast_to(Q, (T, n, n)))
        if Q.shape != (T, n, n):
            raise ValueError(f"Q has shape {Q.shape}, expected ({T}, {n}, {n}) (T from reference) or ({n}, {n})")
        if self.R.ndim == 3 and self.R.shape[0] != T:
            raise ValueError(f"R has {self.R.shape[0]} matrices, expected T = {T} (from reference)")
        return x0, reference, Q, T

    def _padded(self, Q: np.ndarray, reference: np.ndarray, Q_f: np.ndarray,
                T_fn: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(Q, reference, R, Q_f) for the function of horizon T_fn >= T: the far end padded with zero-cost steps,
        the terminal weight moved onto Q_T (unchanged when T_fn = T)."""
        T, n = reference.shape
        if T_fn == T:
            return Q, reference, self.R, Q_f
        Q_in = np.zeros((T_fn, n, n))
        Q_in[:T] = Q
        Q_in[T - 1] += Q_f
        r_in = np.zeros((T_fn, n))
        r_in[:T] = reference
        R_in = self.R
        if self.R.ndim == 3:
            R_in = np.concatenate((self.R, np.broadcast_to(self.R[-1], (T_fn - T,) + self.R.shape[1:])))
        return Q_in, r_in, R_in, np.zeros((n, n))

    def _terminal_weight(self, terminal_weight: ArrayLike | None) -> np.ndarray:
        n = self.system.n_states
        if terminal_weight is None:
            return np.zeros((n, n))
        Q_f = _contiguous(terminal_weight, "terminal_weight")
        if Q_f.ndim == 0:
            return real(float(Q_f), "terminal_weight", non_negative=True) * np.eye(n)
        if Q_f.shape != (n, n):
            raise ValueError(f"terminal_weight has shape {Q_f.shape}, expected ({n}, {n})")
        checked = self._checked_terminal  # a receding planner passes the same weight at every cycle: checked once
        if checked is Q_f:  # (the frozen copy handed back: see below)
            return Q_f
        if checked is None or not np.array_equal(checked, Q_f):
            _check_symmetric_psd(Q_f, "terminal_weight")
            self._checked_terminal = checked = Q_f if frozen(Q_f) else frozen_copy(Q_f)
        return checked  # the same numbers, frozen: a later call with it needs no comparison

    def __repr__(self) -> str:
        return f"TrackingLQR({self.system!r}, R shape {self.R.shape}, jit={self.jit})"


def riccati_numpy(A: ArrayLike, B: ArrayLike, Q: ArrayLike, reference: ArrayLike, R: ArrayLike,
                  terminal_weight: ArrayLike | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Plain numpy backward Riccati recursion of the same problem: a reference for tests and benchmarks.

    Textbook form with general solves, independent of the CasADi function:
    P_T = Q_T + Q_f, p_T = P_T r_T; for t = T−1..0: H = R_t + BᵀP_{t+1}B, K_t = H⁻¹BᵀP_{t+1}A,
    k_t = H⁻¹Bᵀp_{t+1}; P_t = Q_t + AᵀP_{t+1}(A − BK_t), p_t = Q_t r_t + (A − BK_t)ᵀp_{t+1}.

    Parameters
    ----------
    A : array-like, shape (n_states, n_states)
    B : array-like, shape (n_states, n_controls)
    Q : array-like, shape (T, n_states, n_states)
        Precision of x_1..x_T.
    reference : array-like, shape (T, n_states)
    R : array-like, shape (n_controls, n_controls) or (T, n_controls, n_controls)
    terminal_weight : array-like, shape (n_states, n_states), optional

    Returns
    -------
    gains : ndarray, shape (T, n_controls, n_states)
    feedforward : ndarray, shape (T, n_controls)
    """
    A, B, Q, r, R = (np.asarray(a, dtype=float) for a in (A, B, Q, reference, R))
    T, n, m = Q.shape[0], A.shape[0], B.shape[1]
    R = np.broadcast_to(R, (T, m, m))
    Q_T = Q[T - 1] + (0.0 if terminal_weight is None else np.asarray(terminal_weight, dtype=float))
    P, p = Q_T, Q_T @ r[T - 1]
    gains, feedforward = np.empty((T, m, n)), np.empty((T, m))
    for t in range(T - 1, -1, -1):
        H = R[t] + B.T @ P @ B
        gains[t] = np.linalg.solve(H, B.T @ P @ A)
        feedforward[t] = np.linalg.solve(H, B.T @ p)
        if t > 0:
            A_closed = A - B @ gains[t]
            P = Q[t - 1] + A.T @ P @ A_closed
            P = (P + P.T) / 2
            p = Q[t - 1] @ r[t - 1] + A_closed.T @ p
    return gains, feedforward


"""The compiled Riccati function of the tracking LQR: backward recursion and rollout in CasADi, built once per shape.

The recursion works on the cost-to-go *before* the state cost of its own time step is added,

    Ṽ_t(x) = xᵀ P̃_t x − 2 p̃_tᵀ x + c̃_t,   Ṽ_T = 0,

so that one step consumes exactly one (Q_{t+1}, r_{t+1}) pair (the terminal weight is added to Q_T) and the
inputs are the user's arrays reversed:

    P = P̃_{t+1} + Q_{t+1},  p = p̃_{t+1} + Q_{t+1} r_{t+1},  c = c̃_{t+1} + r_{t+1}ᵀ Q_{t+1} r_{t+1}   (V_{t+1})
    H = R_t + Bᵀ P B = L Lᵀ,  G = Bᵀ P A,  g = Bᵀ p                                          (Cholesky)
    K_t = H⁻¹ G,  k_t = H⁻¹ g                                                             (u_t = k_t − K_t x_t)
    P̃_t = Aᵀ P A − Wᵀ W,  p̃_t = Aᵀ p − Wᵀ w,  c̃_t = c − wᵀ w,  W = L⁻¹ G,  w = L⁻¹ g       (Riccati update)

and the optimal cost is V_0(x0) = x0ᵀ P̃_0 x0 − 2 p̃_0ᵀ x0 + c̃_0.

One step is an SX function (:func:`riccati_step`); ``_UNROLL`` consecutive steps are composed into one SX
block (fewer calls and copies; the horizon is padded at its far end with Q = 0 steps, which leave a zero
cost-to-go unchanged), and ``mapaccum`` lifts the block over the horizon. A second ``mapaccum`` rolls the
policy out from x0, and a serial ``map`` checks every Q_t. A and B enter with their *structural* sparsity
(the double integrator has 9 of 36 and 6 of 18 non-zeros at n = 6), which is part of the cache key, so
systems of one structure share one compiled function whatever their time step. Q is read through its lower
triangle; its symmetry and positive semi-definiteness are checked in the compiled function, at a fraction of the
cost of a numpy eigen-decomposition of T matrices.

Memory layout (no transposes on the Python side): CasADi stores matrices column-major, so the n × nT block
row [Q_1, …, Q_T] has exactly the bytes of a C-ordered (T, n, n) array of symmetric matrices, an n × T matrix
those of a C-ordered (T, n) array, and the n × mT row [K_1ᵀ, …, K_Tᵀ] those of the C-ordered (T, m, n) gains.
Inputs and outputs are bound to the numpy buffers directly with ``Function.buffer`` (no copies).
"""

from __future__ import annotations

import atexit
import functools
import logging
import os
import shutil
import tempfile
import threading
import time
import warnings
from dataclasses import dataclass

import casadi as ca
import numpy as np

logger = logging.getLogger(__name__)

JIT_ENV = "GMRGP_CONTROL_JIT"
"""Environment variable: set to 0/false/off to disable JIT compilation by default."""

PSD_RTOL = 1e-9
"""Relative tolerance of the symmetry and positive semi-definiteness check of Q_t (relative to trace Q_t)."""

_MAPACCUM_BASE = 32  # unrolled calls per level of the mapaccum tower (chosen by measurement: bench_control.py)
_UNROLL = 4  # Riccati steps per SX block (chosen among 1, 2, 4, 5 by measurement: bench_control.py)
_TINY = 1e-150  # keeps the PSD check of an all-zero Q_t finite (and δ² > 0)
# -fno-semantic-interposition lets gcc inline within the shared library; -fno-math-errno keeps sqrt
# inline (errno is never read). The JIT code runs where it is built, so -march=native is safe. 2nd set: fallback.
_JIT_FLAGS = (("-O3", "-march=native", "-fno-semantic-interposition", "-fno-math-errno"), ("-O3",))

_jit_dir_lock = threading.Lock()
_jit_dir_path: str | None = None


def jit_default() -> bool:
    """Whether JIT compilation is on by default (environment variable ``GMRGP_CONTROL_JIT``, default on)."""
    return os.environ.get(JIT_ENV, "1").strip().lower() not in ("0", "false", "no", "off", "")


def _jit_dir() -> str:
    """A per-process temporary directory for generated C code and shared libraries, removed at exit."""
    global _jit_dir_path
    with _jit_dir_lock:
        if _jit_dir_path is None:
            _jit_dir_path = tempfile.mkdtemp(prefix="gmrgp-control-jit-")
            atexit.register(shutil.rmtree, _jit_dir_path, ignore_errors=True)
        return _jit_dir_path


# --------------------------------------------------------------------------------------------------------------
# symbolic building blocks
# --------------------------------------------------------------------------------------------------------------


def _cholesky(H: ca.SX) -> tuple[list[list[ca.SX]], list[ca.SX], list[ca.SX]]:
    """Cholesky H = L Lᵀ of a small symmetric matrix, unrolled.

    Returns the strictly lower entries of L (``L[i][j]``, i > j), the reciprocal diagonal 1 / L_jj and the
    pivots L_jj². The reciprocal is formed as sqrt(1 / d) so that CasADi keeps multiplications instead of
    folding ``x * (1 / y)`` back into one division per entry.
    """
    m = H.shape[0]
    L: list[list[ca.SX]] = [[ca.SX(0)] * m for _ in range(m)]
    inv_diag: list[ca.SX] = []
    pivots: list[ca.SX] = []
    for j in range(m):
        d = H[j, j] - sum((L[j][k] ** 2 for k in range(j)), ca.SX(0))
        pivots.append(d)
        inv_diag.append(ca.sqrt(1 / d))
        for i in range(j + 1, m):
            L[i][j] = (H[i, j] - sum((L[i][k] * L[j][k] for k in range(j)), ca.SX(0))) * inv_diag[j]
    return L, inv_diag, pivots


def _forward_substitution(L, inv_diag, rhs: ca.SX) -> ca.SX:
    """Solve L X = rhs row by row."""
    rows: list[ca.SX] = []
    for i in range(len(inv_diag)):
        row = rhs[i, :]
        for k in range(i):
            row = row - L[i][k] * rows[k]
        rows.append(row * inv_diag[i])
    return ca.vertcat(*rows)


def _backward_substitution(L, inv_diag, rhs: ca.SX) -> ca.SX:
    """Solve Lᵀ X = rhs row by row."""
    m = len(inv_diag)
    rows: list[ca.SX | None] = [None] * m
    for i in reversed(range(m)):
        row = rhs[i, :]
        for k in range(i + 1, m):
            row = row - L[k][i] * rows[k]
        rows[i] = row * inv_diag[i]
    return ca.vertcat(*rows)


def _symmetric(M: ca.SX) -> ca.SX:
    """The symmetric matrix defined by the lower triangle of M."""
    return ca.tril2symm(ca.tril(M))


def n_factors(n: int, m: int) -> int:
    """Numbers per step of the factors a Riccati function keeps (kind "factors"): vec(K_tᵀ) (n m), vec(W_tᵀ)
    (n m), the strictly lower entries of L_t and its reciprocal diagonal (m (m + 1) / 2); the function also
    returns P̃_t's lower triangle (n (n + 1) / 2) per step, apart."""
    return 2 * n * m + m * (m + 1) // 2


def _factor_column(K_T: ca.SX, W: ca.SX, L, inv_diag) -> ca.SX:
    """One step's factors as a column (:func:`n_factors`)."""
    m = len(inv_diag)
    strict = [L[i][j] for i in range(m) for j in range(i)]
    return ca.vertcat(ca.vec(K_T), ca.vec(W.T), *strict, *inv_diag)


def _unpack_factors(column: ca.SX, n: int, m: int):
    """(K_tᵀ (n, m), W_t (m, n), L (strictly lower entries as ``L[i][j]``), reciprocal diagonal) from a column of
    :func:`_factor_column`."""
    K_T = ca.reshape(column[: n * m], n, m)
    W = ca.reshape(column[n * m : 2 * n * m], n, m).T
    at = 2 * n * m
    L: list[list[ca.SX]] = [[ca.SX(0)] * m for _ in range(m)]
    for i in range(m):
        for j in range(i):
            L[i][j] = column[at]
            at += 1
    inv_diag = [column[at + j] for j in range(m)]
    return K_T, W, L, inv_diag


def riccati_step(n: int, m: int, sp_A: ca.Sparsity, sp_B: ca.Sparsity, factors: bool = False) -> ca.Function:
    """One backward step (P̃_{t+1}, p̃_{t+1}, c̃_{t+1}, Q_{t+1}, r_{t+1}, R_t, A, B) -> (P̃_t, p̃_t, c̃_t, K_tᵀ, k_t).

    P̃ and Q are stored as their lower triangles. c̃ is the constant of the
    cost-to-go, so that the optimal cost from x0 is x0ᵀ P̃_0 x0 − 2 p̃_0ᵀ x0 + c̃_0 without a second pass over Q.
    With ``factors``, a sixth output holds what the step's affine part needs (:func:`n_factors`) and a seventh
    P̃_t's lower triangle, so that a problem with the same Q and another reference can be solved by
    :func:`affine_step` alone.
    """
    sp_P = ca.Sparsity.lower(n)
    P_next, p_next, c_next = ca.SX.sym("P", sp_P), ca.SX.sym("p", n), ca.SX.sym("c")
    Q, r, R = ca.SX.sym("Q", sp_P), ca.SX.sym("r", n), ca.SX.sym("R", m, m)
    A, B = ca.SX.sym("A", sp_A), ca.SX.sym("B", sp_B)
    Qs = ca.tril2symm(Q)
    P = ca.tril2symm(P_next) + Qs  # value function at t+1
    q = ca.mtimes(Qs, r)
    p = p_next + q
    c = c_next + ca.dot(r, q)
    PA, PB = ca.mtimes(P, A), ca.mtimes(P, B)
    H = _symmetric(R + ca.mtimes(B.T, PB))  # H = R + Bᵀ P B
    G = ca.mtimes(PB.T, A)  # G = Bᵀ P A
    g = ca.mtimes(B.T, p)  # g = Bᵀ p
    L, inv_diag, _ = _cholesky(H)  # H = L Lᵀ
    W, w = _forward_substitution(L, inv_diag, G), _forward_substitution(L, inv_diag, g)
    K, k = _backward_substitution(L, inv_diag, W), _backward_substitution(L, inv_diag, w)  # K = H⁻¹G, k = H⁻¹g
    P_t = ca.project(ca.tril(ca.mtimes(A.T, PA) - ca.mtimes(W.T, W)), sp_P)  # P̃_t = AᵀPA − GᵀH⁻¹G
    p_t = ca.mtimes(A.T, p) - ca.mtimes(W.T, w)  # p̃_t = Aᵀp − GᵀH⁻¹g
    c_t = c - ca.dot(w, w)  # c̃_t = c − gᵀH⁻¹g
    outputs, names = [P_t, p_t, c_t, K.T, k], ["P", "p", "c", "K_T", "k"]
    if factors:
        outputs += [_factor_column(K.T, W, L, inv_diag), P_t.nz[:]]
        names += ["F", "P_lower"]
    return ca.Function("riccati_step", [P_next, p_next, c_next, Q, r, R, A, B], outputs,
                       ["P_next", "p_next", "c_next", "Q", "r", "R", "A", "B"], names)


def affine_step(n: int, m: int, sp_A: ca.Sparsity, sp_B: ca.Sparsity) -> ca.Function:
    """The affine part of :func:`riccati_step` from its kept factors: (p̃_{t+1}, c̃_{t+1}, Q_{t+1}, r_{t+1}, F_t, B)
    -> (p̃_t, c̃_t, k_t), with the same operations (W_t and L_t depend on the Q's alone, the reference enters only
    here)."""
    sp_P = ca.Sparsity.lower(n)
    p_next, c_next = ca.SX.sym("p", n), ca.SX.sym("c")
    Q, r, F = ca.SX.sym("Q", sp_P), ca.SX.sym("r", n), ca.SX.sym("F", n_factors(n, m))
    A, B = ca.SX.sym("A", sp_A), ca.SX.sym("B", sp_B)
    _, W, L, inv_diag = _unpack_factors(F, n, m)
    q = ca.mtimes(ca.tril2symm(Q), r)
    p = p_next + q
    c = c_next + ca.dot(r, q)
    g = ca.mtimes(B.T, p)  # g = Bᵀ p
    w = _forward_substitution(L, inv_diag, g)
    k = _backward_substitution(L, inv_diag, w)  # k = H⁻¹g
    p_t = ca.mtimes(A.T, p) - ca.mtimes(W.T, w)  # p̃_t = Aᵀp − GᵀH⁻¹g
    c_t = c - ca.dot(w, w)  # c̃_t = c − gᵀH⁻¹g
    return ca.Function("affine_step", [p_next, c_next, Q, r, F, A, B], [p_t, c_t, k],
                       ["p_next", "c_next", "Q", "r", "F", "A", "B"], ["p", "c", "k"])


def rollout_step(n: int, m: int, sp_A: ca.Sparsity, sp_B: ca.Sparsity) -> ca.Function:
    """One forward step (x_t, K_tᵀ, k_t, A, B) -> (x_{t+1}, u_t) of the optimal policy."""
    x, K_T, k = ca.SX.sym("x", n), ca.SX.sym("K_T", n, m), ca.SX.sym("k", m)
    A, B = ca.SX.sym("A", sp_A), ca.SX.sym("B", sp_B)
    u = k - ca.mtimes(K_T.T, x)  # u_t = k_t − K_t x_t
    x_next = ca.mtimes(A, x) + ca.mtimes(B, u)  # x_{t+1} = A x_t + B u_t
    return ca.Function("rollout_step", [x, K_T, k, A, B], [x_next, u], ["x", "K_T", "k", "A", "B"], ["x_next", "u"])


def _ldl_pivots(H: ca.SX) -> list[ca.SX]:
    """Pivots d_j of the LDLᵀ factorisation of a small symmetric matrix, unrolled (no square roots)."""
    n = H.shape[0]
    L: list[list[ca.SX]] = [[ca.SX(0)] * n for _ in range(n)]
    d: list[ca.SX] = []
    for j in range(n):
        d.append(H[j, j] - sum((L[j][k] ** 2 * d[k] for k in range(j)), ca.SX(0)))
        inv = 1 / d[j]
        for i in range(j + 1, n):
            L[i][j] = (H[i, j] - sum((L[i][k] * L[j][k] * d[k] for k in range(j)), ca.SX(0))) * inv
    return d


def psd_failures(n: int) -> ca.Function:
    """Q -> number of failed conditions: 0 iff Q is symmetric and positive semi-definite up to δ.

    With δ = PSD_RTOL · tr Q + tiny, the conditions are: the n LDLᵀ pivots of Q + δI are positive (iff the
    smallest eigenvalue of Q exceeds −δ), and Σ_{i>j} (Q_ij − Q_ji)² < δ². Written as not(x > 0), a NaN (from a
    failed factorisation or a non-finite Q) counts as a failure. No min/max/abs: in generated C those are
    libm calls and would cost more than the check itself.
    """
    Q = ca.SX.sym("Q", n, n)
    delta = PSD_RTOL * ca.trace(Q) + _TINY
    pivots = _ldl_pivots(_symmetric(Q) + delta * ca.SX.eye(n))
    asymmetry = sum(((Q[i, j] - Q[j, i]) ** 2 for i in range(n) for j in range(i)), ca.SX(0))
    failures = sum((ca.logic_not(x > 0) for x in [*pivots, delta**2 - asymmetry]), ca.SX(0))
    return ca.Function("psd_failures", [Q], [failures], ["Q"], ["failures"])


def riccati_block(n: int, m: int, sp_A: ca.Sparsity, sp_B: ca.Sparsity, steps: int, R_varying: bool,
                  factors: bool = False) -> ca.Function:
    """``steps`` consecutive :func:`riccati_step` calls as one SX function (same signature; the per-step
    inputs and outputs stacked horizontally in the order they are consumed, R too if ``R_varying``)."""
    step = riccati_step(n, m, sp_A, sp_B, factors)
    sp_P = ca.Sparsity.lower(n)
    P, p, c = ca.SX.sym("P", sp_P), ca.SX.sym("p", n), ca.SX.sym("c")
    Q, r = ca.SX.sym("Q", ca.repmat(sp_P, 1, steps)), ca.SX.sym("r", n, steps)
    R = ca.SX.sym("R", m, m * steps if R_varying else m)
    A, B = ca.SX.sym("A", sp_A), ca.SX.sym("B", sp_B)
    inputs = [P, p, c, Q, r, R, A, B]
    gains, feedforward, kept = [], [], []
    for j in range(steps):
        R_j = R[:, j * m : (j + 1) * m] if R_varying else R
        P, p, c, K_T, k, *F = step(P, p, c, Q[:, j * n : (j + 1) * n], r[:, j], R_j, A, B)
        gains.append(K_T)
        feedforward.append(k)
        kept.append(F)
    outputs = [P, p, c, ca.horzcat(*gains), ca.horzcat(*feedforward)]
    if factors:
        outputs += [ca.horzcat(*[F[0] for F in kept]), ca.horzcat(*[F[1] for F in kept])]
    return ca.Function("riccati_block", inputs, outputs, step.name_in(), step.name_out())


def affine_block(n: int, m: int, sp_A: ca.Sparsity, sp_B: ca.Sparsity, steps: int) -> ca.Function:
    """``steps`` consecutive :func:`affine_step` calls as one SX function (inputs and outputs stacked as in
    :func:`riccati_block`)."""
    step = affine_step(n, m, sp_A, sp_B)
    sp_P = ca.Sparsity.lower(n)
    p, c = ca.SX.sym("p", n), ca.SX.sym("c")
    Q, r = ca.SX.sym("Q", ca.repmat(sp_P, 1, steps)), ca.SX.sym("r", n, steps)
    F = ca.SX.sym("F", n_factors(n, m), steps)
    A, B = ca.SX.sym("A", sp_A), ca.SX.sym("B", sp_B)
    inputs = [p, c, Q, r, F, A, B]
    feedforward = []
    for j in range(steps):
        p, c, k = step(p, c, Q[:, j * n : (j + 1) * n], r[:, j], F[:, j], A, B)
        feedforward.append(k)
    return ca.Function("affine_block", inputs, [p, c, ca.horzcat(*feedforward)], step.name_in(), step.name_out())


# --------------------------------------------------------------------------------------------------------------
# the compiled Riccati function
# --------------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RiccatiKey:
    """What a compiled Riccati function depends on: shapes, structural non-zeros of A and B, time-varying R, JIT."""

    n: int
    m: int
    T: int
    A_nonzeros: tuple[tuple[int, int], ...]
    B_nonzeros: tuple[tuple[int, int], ...]
    R_varying: bool
    jit: bool
    kind: str = "full"  # "full"; "factors": also the per-step factors; "affine": the affine pass from them


def sparsity_key(M: np.ndarray) -> tuple[tuple[int, int], ...]:
    """The structural non-zeros (row, column) of a dense matrix, as a hashable key."""
    rows, cols = np.nonzero(M)
    return tuple(zip(rows.tolist(), cols.tolist()))


def _sparsity(shape: tuple[int, int], nonzeros: tuple[tuple[int, int], ...]) -> ca.Sparsity:
    rows = [i for i, _ in nonzeros]
    cols = [j for _, j in nonzeros]
    return ca.Sparsity.triplet(shape[0], shape[1], rows, cols)


def nonzero_values(M: np.ndarray, nonzeros: tuple[tuple[int, int], ...]) -> np.ndarray:
    """The values of M at ``nonzeros`` in CasADi's column-major non-zero order."""
    order = sorted(nonzeros, key=lambda ij: (ij[1], ij[0]))
    if not order:
        return np.zeros(0)
    rows, cols = zip(*order)
    return np.ascontiguousarray(M[list(rows), list(cols)], dtype=float)


class RiccatiFunction:
    """A built (and possibly JIT-compiled) tracking-LQR function for one :class:`RiccatiKey`.

    Attributes
    ----------
    key : RiccatiKey
    function : casadi.Function
        (Q, r, R, params) -> (K, k, X, U, cost, failures) with params = [x0, nz(A), nz(B), vec(Q_f)].
    jit : bool
        Whether ``function`` is compiled C code (False: CasADi's virtual machine).
    build_time, compile_time : float
        Seconds spent building the symbolic graph and compiling it (0 without JIT).
    """

    def __init__(self, key: RiccatiKey):
        self.key = key
        t_start = time.perf_counter()
        if key.kind == "affine":
            inputs, outputs = _affine_graph(key)
            names_in, names_out = ["Q", "r", "F", "K", "params"], ["plan"]
        else:
            inputs, outputs = _graph(key)
            names_in, names_out = ["Q", "r", "R", "params"], ["K", "k", "X", "U", "cost", "failures"]
            if key.kind == "factors":
                names_out += ["F", "P_lower"]
        self.build_time = time.perf_counter() - t_start
        t_start = time.perf_counter()
        self.function, self.jit = _make_function(f"tracking_lqr_{key.kind}", inputs, outputs, names_in, names_out,
                                                 key.jit)
        self.compile_time = time.perf_counter() - t_start if self.jit else 0.0
        self._sizes_in = [self.function.nnz_in(i) for i in range(self.function.n_in())]
        self._buffer, self._evaluate = self.function.buffer()
        self._lock = threading.Lock()
        # outputs read under the lock and not handed out: bound once
        self._cost = np.empty(1)
        self._failures = np.zeros(key.T)
        if key.kind != "affine":
            self._buffer.set_res(4, memoryview(self._cost))
            self._buffer.set_res(5, memoryview(self._failures))

    def __call__(self, Q: np.ndarray, r: np.ndarray, R: np.ndarray, params: np.ndarray) -> dict:
        """Evaluate on C-contiguous float64 arrays (see the module docstring for the layouts).

        Returns a dict with gains (T, m, n), feedforward (T, m), states x_1..x_T in rows 1..T of a (T+1, n)
        array (row 0 is for the caller), controls (T, m), cost (float) and ``invalid_Q``: the first index t
        whose Q[t] failed the symmetry / semi-definiteness check, or None; with ``kind`` "factors" also
        ``factors`` (T, :func:`n_factors`) and ``cost_to_go`` (T, n (n + 1) / 2). The affine function (``kind``
        "affine") is called through :meth:`affine`.
        """
        if self.key.kind == "affine":
            raise RuntimeError("the affine Riccati function is called through RiccatiFunction.affine")
        n, m, T = self.key.n, self.key.m, self.key.T
        out = {"gains": np.empty((T, m, n)), "feedforward": np.empty((T, m)), "states": np.empty((T + 1, n)),
               "controls": np.empty((T, m))}
        results = (out["gains"], out["feedforward"], out["states"][1:], out["controls"])
        if self.key.kind == "factors":
            out["factors"] = np.empty((T, n_factors(n, m)))
            out["cost_to_go"] = np.empty((T, n * (n + 1) // 2))  # P̃_t's lower triangle (column-major)
            results += (None, None, out["factors"], out["cost_to_go"])
        with self._lock:
            buffer = self._buffer
            for i, (a, size) in enumerate(zip((Q, r, R, params), self._sizes_in)):
                if a.size != size:  # a programming error of the caller, not a user input error
                    raise RuntimeError(f"Riccati function input {i} has {a.size} values, expected {size}")
                buffer.set_arg(i, memoryview(a.reshape(-1)))
            for i, res in enumerate(results):
                if res is not None:  # (cost and failures are bound once)
                    buffer.set_res(i, memoryview(res.reshape(-1)))
            self._evaluate()  # the buffer now points into this call's arrays: always rebind before evaluating
            status = buffer.ret()
            out["invalid_Q"] = int(np.flatnonzero(self._failures)[0]) if self._failures.any() else None
            out["cost"] = float(self._cost[0])
        if status != 0:
            raise FloatingPointError(f"the compiled LQR function failed (return code {status})")
        return out


    def affine(self, Q: np.ndarray, r: np.ndarray, F: np.ndarray, gains: np.ndarray, params: np.ndarray) -> dict:
        """Evaluate the affine function (kind "affine", :func:`_affine_graph`) on C-contiguous float64 arrays (the
        layouts of :func:`_affine_graph`; views of kept arrays, bound without copies).

        Returns feedforward (T, m), states (T + 1, n) with x0 in row 0, controls (T, m) (views of one new array),
        cost (float) and ``invalid_Q`` None (the function checks no Q: the kept ones were checked).
        """
        n, m, T = self.key.n, self.key.m, self.key.T
        plan = np.empty(T * (2 * m + n) + n + 1)
        with self._lock:
            buffer = self._buffer
            for i, (a, size) in enumerate(zip((Q, r, F, gains, params), self._sizes_in)):
                if a.size != size:  # a programming error of the caller, not a user input error
                    raise RuntimeError(f"Riccati function input {i} has {a.size} values, expected {size}")
                buffer.set_arg(i, memoryview(a.reshape(-1)))
            buffer.set_res(0, memoryview(plan))
            self._evaluate()  # the buffer now points into this call's arrays: always rebind before evaluating
            status = buffer.ret()
        if status != 0:
            raise FloatingPointError(f"the compiled LQR function failed (return code {status})")
        a, b = T * m, T * m + (T + 1) * n
        return {"feedforward": plan[:a].reshape(T, m), "states": plan[a:b].reshape(T + 1, n),
                "controls": plan[b : b + a].reshape(T, m), "cost": float(plan[-1]), "invalid_Q": None}


def _block_index(blocks: np.ndarray, within: np.ndarray, block_size: int) -> list[int]:
    """Non-zero indices of the listed blocks (each ``block_size`` non-zeros, ``within`` of them taken)."""
    return (blocks[:, None] * block_size + within[None, :]).ravel().tolist()


def _graph(key: RiccatiKey) -> tuple[list[ca.MX], list[ca.MX]]:
    n, m, T = key.n, key.m, key.T
    sp_A, sp_B = _sparsity((n, n), key.A_nonzeros), _sparsity((n, m), key.B_nonzeros)
    Q, r = ca.MX.sym("Q", n, n * T), ca.MX.sym("r", n, T)
    R = ca.MX.sym("R", m, m * T if key.R_varying else m)
    params = ca.MX.sym("params", n + sp_A.nnz() + sp_B.nnz() + n * n)
    x0, A_nz, B_nz, Q_f = ca.vertsplit(params, np.cumsum([0, n, sp_A.nnz(), sp_B.nnz(), n * n]).tolist())
    A, B = ca.sparsity_cast(A_nz, sp_A), ca.sparsity_cast(B_nz, sp_B)

    # backward pass over the reversed, padded horizon: [pad × 0, Q_T + Q_f, Q_{T-1}, …, Q_1]
    blocks, pad, Q_lower, r_rev = _reversed_problem(key, Q, r, Q_f)
    reversed_blocks = np.arange(T - 1, -1, -1)
    if key.R_varying:
        # the padding steps reuse R_T (any positive definite R gives zero gains there); a constant identity block
        # here made the -march=native JIT build return NaN (gcc, T not a multiple of _UNROLL)
        padded_blocks = np.concatenate((np.full(pad, T - 1), reversed_blocks))
        R_rev = R.nz[_block_index(padded_blocks, np.arange(m * m), m * m)]
        R_rev = ca.reshape(R_rev, m, m * (T + pad))
    else:
        R_rev = R
    factors = key.kind == "factors"
    block = riccati_block(n, m, sp_A, sp_B, _UNROLL, key.R_varying, factors)
    backward = block.mapaccum("riccati", blocks, 3, {"base": _MAPACCUM_BASE})
    P, p, c, K_T_rev, k_rev, *F_rev = backward(
        ca.MX(ca.Sparsity.lower(n), 0), ca.MX.zeros(n), 0,
        ca.sparsity_cast(Q_lower, ca.repmat(ca.Sparsity.lower(n), 1, T + pad)), ca.reshape(r_rev, n, T + pad),
        R_rev, A, B,
    )
    P_0 = ca.tril2symm(P[:, (blocks - 1) * n :])
    cost = ca.bilin(P_0, x0, x0) - 2 * ca.dot(p[:, blocks - 1], x0) + c[:, blocks - 1]  # V_0(x0)

    # forward order, padding dropped: block T + pad − 1 − t holds step t
    steps_back = T + pad - 1 - np.arange(T)
    K_T = ca.reshape(K_T_rev.nz[_block_index(steps_back, np.arange(n * m), n * m)], n, m * T)
    k = ca.reshape(k_rev.nz[_block_index(steps_back, np.arange(m), m)], m, T)
    forward = rollout_step(n, m, sp_A, sp_B).mapaccum("rollout", T, 1, {"base": _MAPACCUM_BASE})
    X, U = forward(x0, K_T, k, A, B)
    failures = psd_failures(n).map(T, "serial")(Q)
    outputs = [K_T, k, X, U, cost, failures]
    if factors:
        nf, n_lower = n_factors(n, m), n * (n + 1) // 2
        outputs.append(ca.reshape(F_rev[0].nz[_block_index(steps_back, np.arange(nf), nf)], nf, T))
        outputs.append(ca.reshape(F_rev[1].nz[_block_index(steps_back, np.arange(n_lower), n_lower)], n_lower, T))
    return [Q, r, R, params], outputs


def _reversed_problem(key: RiccatiKey, Q: ca.MX, r: ca.MX, Q_f: ca.MX) -> tuple[int, int, ca.MX, ca.MX]:
    """(blocks, pad, lower triangles of Q reversed and padded with the terminal weight on Q_T, r reversed and
    padded): the inputs of the backward mapaccum."""
    n, T = key.n, key.T
    blocks = -(-T // _UNROLL)
    pad = blocks * _UNROLL - T
    rows, cols = np.tril_indices(n)
    lower = np.sort(cols * n + rows)  # column-major positions of the lower triangle
    reversed_blocks = np.arange(T - 1, -1, -1)
    Q_lower = ca.vertcat(
        ca.MX.zeros(pad * lower.size),
        Q.nz[_block_index(reversed_blocks[:1], lower, n * n)] + Q_f[lower.tolist()],  # terminal weight
        Q.nz[_block_index(reversed_blocks[1:], lower, n * n)],
    )
    r_rev = ca.vertcat(ca.MX.zeros(pad * n), r.nz[_block_index(reversed_blocks, np.arange(n), n)])
    return blocks, pad, Q_lower, r_rev


@functools.lru_cache(maxsize=64)
def affine_layout(n: int, m: int, T: int) -> tuple[int, np.ndarray]:
    """(steps, lower) of the affine function of horizon T: the backward pass's padded length (a multiple of
    ``_UNROLL``) and the positions of Q's lower triangle in a row-major (n, n) matrix, the order in which the
    function reads each step's precision (that of CasADi's column-major lower sparsity)."""
    rows, cols = np.tril_indices(n)
    lower = np.sort(cols * n + rows)
    lower.setflags(write=False)
    return -(-T // _UNROLL) * _UNROLL, lower


def _affine_graph(key: RiccatiKey) -> tuple[list[ca.MX], list[ca.MX]]:
    """The affine pass (:func:`affine_step`) and the rollout from the factors of a "factors" function, on inputs
    laid out for them so that the graph copies nothing on the way in: Q's lower triangles (:func:`affine_layout`),
    the reference and the factors in the order the backward pass consumes them (the padded far end first, then
    step T − 1 down to step 0: columns j ↔ step ``steps`` − 1 − j), the gains K_t in forward order (T, m, n) and
    params = [x0, nz(A), nz(B), P̃_0's lower triangle]. One output, [vec(k) (T m), x0, vec(x_1..x_T) (T n),
    vec(u) (T m), cost]: one buffer to bind, whose pieces are the plan's arrays (the states with x0 in row 0)."""
    n, m, T = key.n, key.m, key.T
    nf, n_lower = n_factors(n, m), n * (n + 1) // 2
    steps, _ = affine_layout(n, m, T)
    blocks = steps // _UNROLL
    sp_A, sp_B = _sparsity((n, n), key.A_nonzeros), _sparsity((n, m), key.B_nonzeros)
    Q, r, F = ca.MX.sym("Q", n_lower, steps), ca.MX.sym("r", n, steps), ca.MX.sym("F", nf, steps)
    gains = ca.MX.sym("K", n * m, T)
    params = ca.MX.sym("params", n + sp_A.nnz() + sp_B.nnz() + n_lower)
    x0, A_nz, B_nz, P_0 = ca.vertsplit(params, np.cumsum([0, n, sp_A.nnz(), sp_B.nnz(), n_lower]).tolist())
    A, B = ca.sparsity_cast(A_nz, sp_A), ca.sparsity_cast(B_nz, sp_B)
    backward = affine_block(n, m, sp_A, sp_B, _UNROLL).mapaccum("affine", blocks, 2, {"base": _MAPACCUM_BASE})
    p, c, k_rev = backward(ca.MX.zeros(n), 0, ca.sparsity_cast(ca.vec(Q), ca.repmat(ca.Sparsity.lower(n), 1, steps)),
                           r, F, A, B)
    P_0 = ca.tril2symm(ca.sparsity_cast(P_0, ca.Sparsity.lower(n)))
    cost = ca.bilin(P_0, x0, x0) - 2 * ca.dot(p[:, blocks - 1], x0) + c[:, blocks - 1]  # V_0(x0)
    k = ca.reshape(k_rev.nz[_block_index(steps - 1 - np.arange(T), np.arange(m), m)], m, T)
    forward = rollout_step(n, m, sp_A, sp_B).mapaccum("rollout", T, 1, {"base": _MAPACCUM_BASE})
    X, U = forward(x0, ca.reshape(gains, n, m * T), k, A, B)
    return [Q, r, F, gains, params], [ca.vertcat(ca.vec(k), x0, ca.vec(X), ca.vec(U), cost)]


def _compiler() -> str | None:
    cc = os.environ.get("CC", "gcc").strip()
    return cc if cc and shutil.which(cc.split()[0]) else None


def _make_function(name, inputs, outputs, names_in, names_out, jit: bool) -> tuple[ca.Function, bool]:
    """The CasADi Function, JIT-compiled if asked and possible; falls back to the virtual machine."""
    if jit:
        cc = _compiler()
        if cc is None:
            logger.info("no C compiler found (CC or gcc); the LQR function runs in CasADi's virtual machine")
        else:
            error: Exception | None = None
            for flags in _JIT_FLAGS:
                opts = {  # files stay until the directory is removed at exit (CasADi's cleanup runs later)
                    "jit": True, "compiler": "shell", "jit_name": name, "jit_temp_suffix": True,
                    "jit_cleanup": False,
                    "jit_options": {"compiler": cc, "linker": cc, "flags": list(flags), "cleanup": False,
                                    "directory": _jit_dir() + os.sep, "verbose": False},
                }
                try:
                    return ca.Function(name, inputs, outputs, names_in, names_out, opts), True
                except RuntimeError as exc:
                    error = exc
            warnings.warn(
                f"JIT compilation of the LQR function failed, using CasADi's virtual machine (slower): {error}. "
                f"Set {JIT_ENV}=0 or pass jit=False to skip the attempt.",
                RuntimeWarning, stacklevel=6,  # the caller of TrackingLQR.solve / prepare
            )
    return ca.Function(name, inputs, outputs, names_in, names_out), False


@functools.lru_cache(maxsize=32)
def get_riccati_function(key: RiccatiKey) -> RiccatiFunction:
    """The compiled Riccati function for ``key``, built on first use and cached for the life of the process."""
    function = RiccatiFunction(key)
    logger.info("built LQR function n=%d m=%d T=%d jit=%s in %.2f s (+ %.2f s compile)",
                key.n, key.m, key.T, function.jit, function.build_time, function.compile_time)
    return function

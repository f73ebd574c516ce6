"""control.TrackingLQR: the compiled Riccati function against independent solutions, physics of the plan, bad input."""

import warnings

import numpy as np
import pytest
from scipy.linalg import block_diag, solve_discrete_are

import control
from control import _riccati

HAS_COMPILER = _riccati._compiler() is not None


def random_psd(rng, T, n, rank=None):
    """T random symmetric PSD matrices (n, n), of the given rank (full by default)."""
    M = rng.standard_normal((T, n, rank or n))
    return M @ M.transpose(0, 2, 1)


def random_problem(T=13, dim=3, order=2, seed=0, R_varying=False):
    rng = np.random.default_rng(seed)
    system = control.DoubleIntegrator(dim, 0.05, order=order)
    n, m = system.n_states, system.n_controls
    Q = random_psd(rng, T, n)
    reference = rng.standard_normal((T, n))
    x0 = rng.standard_normal(n)
    R = (0.05 + random_psd(rng, T, m) * 0.1) if R_varying else 0.05 * np.eye(m) + 0.01
    return system, x0, reference, Q, R


# the JIT variant compiles the LQR with the C compiler (a subprocess, ~2 s per shape): slow
@pytest.fixture(params=[False, pytest.param(True, marks=pytest.mark.slow)], ids=["vm", "jit"])
def jit(request):
    if request.param and not HAS_COMPILER:
        pytest.skip("no C compiler: JIT variant not available")
    return request.param


def rollout(system, x0, gains, feedforward):
    x = [np.asarray(x0, dtype=float)]
    u = []
    for K, k in zip(gains, feedforward):
        u.append(k - K @ x[-1])
        x.append(system.A @ x[-1] + system.B @ u[-1])
    return np.array(x), np.array(u)


def direct_cost(x, u, reference, Q, R, Q_f=None):
    e = x[1:] - reference
    R = np.broadcast_to(R, (len(u),) + R.shape[-2:])
    cost = np.einsum("ti,tij,tj->", e, Q, e) + np.einsum("ti,tij,tj->", u, R, u)
    return cost + (0.0 if Q_f is None else e[-1] @ Q_f @ e[-1])


def relative_error(a, b):
    return np.abs(a - b).max() / np.abs(b).max()


# ------------------------------------------------------------------ agreement with independent solutions


def test_gains_match_numpy_riccati(jit):
    system, x0, reference, Q, R = random_problem(T=20)
    plan = control.TrackingLQR(system, R, jit=jit).solve(x0, reference, Q)
    gains, feedforward = control.riccati_numpy(system.A, system.B, Q, reference, R)
    assert relative_error(plan.gains, gains) < 1e-9
    assert relative_error(plan.feedforward, feedforward) < 1e-9
    x, u = rollout(system, x0, gains, feedforward)
    np.testing.assert_allclose(plan.states, x, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(plan.controls, u, rtol=1e-9, atol=1e-12)
    assert plan.cost == pytest.approx(direct_cost(x, u, reference, Q, R), rel=1e-9)


@pytest.mark.parametrize("T", [1, 2, 3, 4, 5, 9])  # every remainder of the 4-step unrolled blocks
@pytest.mark.parametrize("order", [1, 2, 3])
@pytest.mark.parametrize("R_varying", [False, True])
def test_gains_match_numpy_riccati_all_shapes_with_terminal_weight(T, order, R_varying):
    system, x0, reference, Q, R = random_problem(T=T, dim=2, order=order, seed=T, R_varying=R_varying)
    Q_f = random_psd(np.random.default_rng(1), 1, system.n_states)[0]
    plan = control.TrackingLQR(system, R, jit=False).solve(x0, reference, Q, terminal_weight=Q_f)
    gains, feedforward = control.riccati_numpy(system.A, system.B, Q, reference, R, terminal_weight=Q_f)
    assert relative_error(plan.gains, gains) < 1e-9
    assert relative_error(plan.feedforward, feedforward) < 1e-9
    x, u = rollout(system, x0, gains, feedforward)
    assert plan.cost == pytest.approx(direct_cost(x, u, reference, Q, R, Q_f), rel=1e-9)


def test_general_linear_system_matches_numpy_riccati():
    rng = np.random.default_rng(3)
    A, B = np.eye(4) + 0.1 * rng.standard_normal((4, 4)), rng.standard_normal((4, 2))
    system = control.LinearSystem(A, B, dt=0.1, position_dim=2)
    Q, reference, x0 = random_psd(rng, 11, 4, rank=2), rng.standard_normal((11, 4)), rng.standard_normal(4)
    R = np.array([[0.3, 0.1], [0.1, 0.2]])
    plan = control.TrackingLQR(system, R, jit=False).solve(x0, reference, Q)
    gains, feedforward = control.riccati_numpy(A, B, Q, reference, R)
    assert relative_error(plan.gains, gains) < 1e-9
    assert relative_error(plan.feedforward, feedforward) < 1e-9


def test_controls_equal_batch_least_squares(jit):
    """The stacked problem x = S_x x0 + S_u u, minimised in closed form, gives the same controls."""
    system, x0, reference, Q, R = random_problem(T=8, seed=4)
    Q_f = 2.0 * np.eye(system.n_states)
    A, B, T, n = system.A, system.B, len(Q), system.n_states
    powers = [np.linalg.matrix_power(A, k) for k in range(T + 1)]
    S_x = np.vstack(powers[1:])
    S_u = np.zeros((T * n, T * system.n_controls))
    for t in range(1, T + 1):
        for s in range(t):
            S_u[(t - 1) * n : t * n, s * B.shape[1] : (s + 1) * B.shape[1]] = powers[t - 1 - s] @ B
    Q_bar = block_diag(*Q[:-1], Q[-1] + Q_f)
    R_bar = block_diag(*[R] * T)
    residual = S_x @ x0 - reference.ravel()
    u = -np.linalg.solve(S_u.T @ Q_bar @ S_u + R_bar, S_u.T @ Q_bar @ residual)
    x = (S_x @ x0 + S_u @ u).reshape(T, n)
    cost = (x.ravel() - reference.ravel()) @ Q_bar @ (x.ravel() - reference.ravel()) + u @ R_bar @ u

    plan = control.TrackingLQR(system, R, jit=jit).solve(x0, reference, Q, terminal_weight=Q_f)
    np.testing.assert_allclose(plan.controls.ravel(), u, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(plan.states[1:], x, rtol=1e-8, atol=1e-10)
    assert plan.cost == pytest.approx(cost, rel=1e-9)


def test_first_gain_approaches_infinite_horizon_gain():
    system = control.DoubleIntegrator(3, 0.05)
    rng = np.random.default_rng(5)
    Q = random_psd(rng, 1, 6)[0] + np.eye(6)
    R = np.diag([0.1, 0.2, 0.05])
    T = 400
    plan = control.TrackingLQR(system, R, jit=False).solve(np.zeros(6), np.zeros((T, 6)), Q)
    P = solve_discrete_are(system.A, system.B, Q, R)
    K = np.linalg.solve(R + system.B.T @ P @ system.B, system.B.T @ P @ system.A)
    assert relative_error(plan.gains[0], K) < 1e-9
    assert relative_error(plan.gains[T // 2], K) < 1e-6  # still converging half-way


@pytest.mark.slow  # compiles the LQR with the C compiler (a subprocess, ~2 s per shape)
def test_jit_and_virtual_machine_agree():
    if not HAS_COMPILER:
        pytest.skip("no C compiler")
    system, x0, reference, Q, R = random_problem(T=20)
    lqr = control.TrackingLQR(system, R, jit=True)
    if not lqr.prepare(20).jit:
        pytest.skip("JIT compilation failed on this machine")
    a = lqr.solve(x0, reference, Q)
    b = control.TrackingLQR(system, R, jit=False).solve(x0, reference, Q)
    for field in ("gains", "feedforward", "states", "controls"):
        assert relative_error(getattr(a, field), getattr(b, field)) < 1e-12
    assert a.cost == pytest.approx(b.cost, rel=1e-12)


# ------------------------------------------------------------------ physics of the plan


def test_higher_precision_gives_smaller_tracking_error():
    system = control.DoubleIntegrator(3, 0.02)
    t = 0.02 * np.arange(1, 101)
    reference = np.zeros((100, 6))
    reference[:, :3] = np.stack([np.sin(2 * t), np.cos(3 * t), t], axis=1)
    base = control.precision_from_covariance(np.tile(0.1 * np.eye(3), (100, 1, 1)))
    errors = []
    for scale in (1.0, 10.0, 100.0):
        plan = control.TrackingLQR(system, jit=False).solve(np.zeros(6), reference, scale * base)
        errors.append(np.linalg.norm(plan.states[1:, :3] - reference[:, :3], axis=1).mean())
    assert errors[0] > errors[1] > errors[2]
    assert errors[2] < 0.5 * errors[0]


def test_precision_pulls_the_plan_through_a_via_point():
    """High precision at one step only: the plan passes much closer to the reference there."""
    system = control.DoubleIntegrator(1, 0.05)
    T = 40
    reference = np.zeros((T, 2))
    reference[:, 0] = 1.0
    Q = np.zeros((T, 2, 2))
    Q[:, 0, 0] = 1.0
    loose = control.TrackingLQR(system, jit=False).solve(np.zeros(2), reference, Q)
    Q[19, 0, 0] = 1e4
    via = control.TrackingLQR(system, jit=False).solve(np.zeros(2), reference, Q)
    assert abs(via.states[20, 0] - 1.0) < 0.05 * abs(loose.states[20, 0] - 1.0)
    assert np.abs(via.stiffness[:19]).max() > np.abs(loose.stiffness[:19]).max()  # stiffer on the approach


def test_stiffness_and_damping_match_continuous_double_integrator():
    """With constant q, r and a small step the gains approach sqrt(q/r) and sqrt(2 sqrt(q/r)) (documented)."""
    q, r = 4.0, control.DEFAULT_CONTROL_WEIGHT
    system = control.DoubleIntegrator(2, 0.002)
    Q = np.diag([q, q, 0.0, 0.0])
    plan = control.TrackingLQR(system, r, jit=False).solve(np.zeros(4), np.zeros((2000, 4)), Q)
    stiffness, damping = np.sqrt(q / r), np.sqrt(2 * np.sqrt(q / r))
    np.testing.assert_allclose(plan.stiffness[0], stiffness * np.eye(2), rtol=0.02, atol=1e-9)
    np.testing.assert_allclose(plan.damping[0], damping * np.eye(2), rtol=0.02, atol=1e-9)
    assert plan.stiffness.shape == plan.damping.shape == (2000, 2, 2)
    np.testing.assert_array_equal(np.concatenate([plan.stiffness, plan.damping], axis=2), plan.gains)


def test_clipping_bounds_the_gains():
    """A 1e-12 variance (a via-point the posterior is sure of) gives the gains of max_precision, no more."""
    system = control.DoubleIntegrator(3, 0.01)
    T = 30
    cov = np.tile(np.diag([0.1, 0.1, 0.1]), (T, 1, 1))
    cov[15] = np.diag([1e-12, 0.1, 0.1])
    cap = 1e4
    Q = control.precision_from_covariance(cov, max_precision=cap)
    clipped = cov.copy()
    clipped[15] = np.diag([1.0 / cap, 0.1, 0.1])
    Q_cap = control.precision_from_covariance(clipped, max_precision=np.inf)
    np.testing.assert_allclose(Q, Q_cap, rtol=1e-12)
    lqr = control.TrackingLQR(system, jit=False)
    plan = lqr.solve(np.zeros(6), np.zeros((T, 6)), Q)
    bound = lqr.solve(np.zeros(6), np.zeros((T, 6)), Q_cap)
    np.testing.assert_allclose(plan.gains, bound.gains, rtol=1e-9, atol=1e-9)
    unclipped = lqr.solve(np.zeros(6), np.zeros((T, 6)), control.precision_from_covariance(cov, min_variance=1e-14,
                                                                                         max_precision=np.inf))
    assert np.abs(unclipped.gains).max() > 10 * np.abs(plan.gains).max()


def test_plan_is_consistent_and_frozen():
    system, x0, reference, Q, R = random_problem(T=10)
    plan = control.TrackingLQR(system, R, jit=False).solve(x0, reference, Q, t0=2.0)
    T, n, m = 10, system.n_states, system.n_controls
    assert plan.times.shape == (T + 1,) and plan.states.shape == (T + 1, n)
    assert plan.controls.shape == (T, m) and plan.gains.shape == (T, m, n) and plan.feedforward.shape == (T, m)
    np.testing.assert_allclose(plan.times, 2.0 + system.dt * np.arange(T + 1))
    assert plan.dt == system.dt and plan.position_dim == 3 and plan.horizon == T
    np.testing.assert_array_equal(plan.states[0], x0)
    # u*_t = k_t − K_t x*_t, and the feedback form around the rollout
    np.testing.assert_allclose(plan.controls, plan.feedforward - np.einsum("tij,tj->ti", plan.gains, plan.states[:-1]),
                               rtol=1e-10, atol=1e-10)
    dx = np.full(n, 0.01)
    np.testing.assert_allclose(plan.control_at(3, plan.states[3] + dx), plan.controls[3] - plan.gains[3] @ dx)
    with pytest.raises(AttributeError):
        plan.cost = 0.0
    for field in ("times", "states", "controls", "gains", "feedforward", "reference", "Q"):
        with pytest.raises(ValueError):
            getattr(plan, field)[0] = 0.0
    with pytest.raises(ValueError, match="^t "):
        plan.control_at(T, x0)


def test_constant_q_and_scalar_terminal_weight():
    system, x0, reference, Q, R = random_problem(T=6)
    lqr = control.TrackingLQR(system, R, jit=False)
    a = lqr.solve(x0, reference, Q[0], terminal_weight=3.0)
    b = lqr.solve(x0, reference, np.tile(Q[0], (6, 1, 1)), terminal_weight=3.0 * np.eye(6))
    np.testing.assert_allclose(a.gains, b.gains, rtol=1e-12, atol=1e-12 * np.abs(b.gains).max())
    assert a.cost == pytest.approx(b.cost, rel=1e-12)


def test_riccati_function_is_built_once_per_structure():
    """Systems of one sparsity structure share the compiled function whatever their time step."""
    T = 7
    a = control.TrackingLQR(control.DoubleIntegrator(3, 0.01), jit=False)
    b = control.TrackingLQR(control.DoubleIntegrator(3, 0.02), 0.5, jit=False)
    assert a._riccati_function(T)[0] is b._riccati_function(T)[0]
    info = a.prepare(T)
    assert info.horizon == T and not info.jit and info.build_time > 0 and info.compile_time == 0


def test_riccati_functions_built_counts_each_shape_once():
    """The public counter rises by one for a new shape (here one no other test uses), not for a shape built before."""
    before = control.riccati_functions_built()
    lqr = control.TrackingLQR(control.DoubleIntegrator(5, 0.01, order=1), jit=False)
    lqr.prepare(19)
    assert control.riccati_functions_built() == before + 1
    lqr.prepare(19)
    control.TrackingLQR(control.DoubleIntegrator(5, 0.03, order=1), 2.0, jit=False).prepare(19)  # same structure
    assert control.riccati_functions_built() == before + 1


# ------------------------------------------------------------------ JIT configuration and fallback


def test_environment_variable_disables_jit(monkeypatch):
    monkeypatch.setenv(_riccati.JIT_ENV, "0")
    assert control.TrackingLQR(control.DoubleIntegrator(1, 0.1)).jit is False
    monkeypatch.setenv(_riccati.JIT_ENV, "1")
    assert control.TrackingLQR(control.DoubleIntegrator(1, 0.1)).jit is True


def test_no_compiler_falls_back_to_virtual_machine(monkeypatch):
    monkeypatch.setenv("CC", "no-such-compiler-gmrgp")
    system, x0, reference, Q, R = random_problem(T=3, dim=1, order=3)  # a shape no other test compiles
    lqr = control.TrackingLQR(system, R, jit=True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # missing compiler: logged, not warned
        assert lqr.prepare(3).jit is False
        plan = lqr.solve(x0, reference, Q)
    gains, _ = control.riccati_numpy(system.A, system.B, Q, reference, R)
    assert relative_error(plan.gains, gains) < 1e-9


def test_failed_compilation_warns_and_falls_back(monkeypatch):
    if not HAS_COMPILER:
        pytest.skip("no C compiler")
    monkeypatch.setattr(_riccati, "_JIT_FLAGS", (("--no-such-flag-gmrgp",),))
    system, x0, reference, Q, R = random_problem(T=2, dim=1, order=3)
    lqr = control.TrackingLQR(system, R, jit=True)
    with pytest.warns(RuntimeWarning, match="JIT compilation"):
        assert lqr.prepare(2).jit is False
    assert relative_error(lqr.solve(x0, reference, Q).gains,
                          control.riccati_numpy(system.A, system.B, Q, reference, R)[0]) < 1e-9


# ------------------------------------------------------------------ bad input


@pytest.fixture(scope="module")
def small():
    system, x0, reference, Q, R = random_problem(T=5)
    return control.TrackingLQR(system, R, jit=False), x0, reference, Q


def with_entry(array, index, value):
    array = np.array(array, dtype=float)
    array[index] = value
    return array


@pytest.mark.parametrize(
    "change, pattern",
    [
        (lambda x0, r, Q: (x0, r, with_entry(Q, (2, 0, 1), Q[2, 0, 1] + 1.0)), r"^Q\[2\] .* not symmetric"),
        (lambda x0, r, Q: (x0, r, with_entry(Q, (3, 4, 4), -5.0)), r"^Q\[3\] .* not positive semi-definite"),
        (lambda x0, r, Q: (x0, r, -np.tile(np.eye(6), (5, 1, 1))), r"^Q\[0\] .* not positive semi-definite"),
        (lambda x0, r, Q: (x0, r, with_entry(Q, (1, 0, 0), np.nan)), r"^Q\[1\] .* non-finite"),
        (lambda x0, r, Q: (x0, r, with_entry(Q, (4, 2, 3), np.inf)), r"^Q\[4\] .* non-finite"),
        (lambda x0, r, Q: (x0, r, with_entry(Q, (2, 5, 5), np.inf)), r"^Q\[2\] .* non-finite"),
        (lambda x0, r, Q: (x0, r, Q[:, :5, :5]), r"^Q has shape"),
        (lambda x0, r, Q: (x0, r, Q[:4]), r"^Q has shape"),
        (lambda x0, r, Q: (x0, r[:, :5], Q), r"^reference has shape"),
        (lambda x0, r, Q: (x0, r[:0], Q[:0]), r"^reference has T = 0"),
        (lambda x0, r, Q: (x0, with_entry(r, (2, 1), np.nan), Q), r"^reference contains non-finite"),
        (lambda x0, r, Q: (x0, with_entry(r, (4, 0), np.inf), Q), r"^reference contains non-finite"),
        (lambda x0, r, Q: (x0[:3], r, Q), r"^x0 has shape"),
        (lambda x0, r, Q: (with_entry(x0, 0, np.nan), r, Q), r"^x0 contains non-finite"),
    ],
)
def test_bad_solve_input_names_the_argument(small, change, pattern):
    lqr, x0, reference, Q = small
    with pytest.raises(ValueError, match=pattern):
        lqr.solve(*change(x0, reference, Q))


@pytest.mark.parametrize(
    "terminal_weight, pattern",
    [(-1.0, "^terminal_weight is"), (np.ones((3, 3)), "^terminal_weight has shape"),
     (-np.eye(6), "^terminal_weight is not positive semi-definite"),
     (np.triu(np.ones((6, 6))), "^terminal_weight is not symmetric")],
)
def test_bad_terminal_weight_names_the_argument(small, terminal_weight, pattern):
    lqr, x0, reference, Q = small
    with pytest.raises(ValueError, match=pattern):
        lqr.solve(x0, reference, Q, terminal_weight=terminal_weight)


@pytest.mark.parametrize(
    "R, pattern",
    [(0.0, "^R is"), (np.eye(2), "^R has shape"), (-np.eye(3), "^R is not positive definite"),
     (np.diag([1.0, 0.0, 1.0]), "^R is not positive definite"), (np.triu(np.ones((3, 3))), "^R is not symmetric"),
     (np.full((3, 3), np.nan), "^R contains non-finite"), (np.zeros((0, 3, 3)), "^R has T = 0")],
)
def test_bad_control_weight_names_the_argument(R, pattern):
    with pytest.raises(ValueError, match=pattern):
        control.TrackingLQR(control.DoubleIntegrator(3, 0.1), R)


def test_time_varying_r_must_match_the_horizon(small):
    _, x0, reference, Q = small
    lqr = control.TrackingLQR(control.DoubleIntegrator(3, 0.05), np.tile(np.eye(3), (4, 1, 1)), jit=False)
    with pytest.raises(ValueError, match="^R has 4 matrices, expected T = 5"):
        lqr.solve(x0, reference, Q)


def test_bad_system_and_horizon_name_the_argument():
    with pytest.raises(TypeError, match="^system "):
        control.TrackingLQR(np.eye(2))
    with pytest.raises(ValueError, match="^T "):
        control.TrackingLQR(control.DoubleIntegrator(1, 0.1), jit=False).prepare(0)


@pytest.mark.parametrize(
    "call, pattern",
    [
        (lambda lqr, x0, r, Q: lqr.solve(x0, "abc", Q), "^reference "),
        (lambda lqr, x0, r, Q: lqr.solve(x0, r, Q.astype(complex)), "^Q "),
        (lambda lqr, x0, r, Q: lqr.solve([True] * 6, r, Q), "^x0 "),
        (lambda lqr, x0, r, Q: lqr.solve(x0, r, Q, t0="0"), "^t0 "),
        (lambda lqr, x0, r, Q: lqr.solve(x0, r, Q, terminal_weight=object()), "^terminal_weight "),
        (lambda lqr, x0, r, Q: lqr.prepare(2.5), "^T "),
        (lambda lqr, x0, r, Q: lqr.prepare("3"), "^T "),
        (lambda lqr, x0, r, Q: lqr.solve(x0, r, Q).control_at(1.5, x0), "^t "),
        (lambda lqr, x0, r, Q: control.TrackingLQR(lqr.system, jit="yes"), "^jit "),
        (lambda lqr, x0, r, Q: control.TrackingLQR(lqr.system, R="a"), "^R "),
        (lambda lqr, x0, r, Q: control.DoubleIntegrator(2.5, 0.1), "^dim "),
        (lambda lqr, x0, r, Q: control.DoubleIntegrator(2, "0.1"), "^dt "),
        (lambda lqr, x0, r, Q: control.DoubleIntegrator(2, 0.1, order=None), "^order "),
        (lambda lqr, x0, r, Q: control.LinearSystem([["a"]], [[1.0]]), "^A "),
        (lambda lqr, x0, r, Q: control.LinearSystem(np.eye(2), np.ones((2, 1)), position_dim=1.5), "^position_dim "),
    ],
)
def test_wrong_types_raise_type_error_naming_the_argument(small, call, pattern):
    lqr, x0, reference, Q = small
    with pytest.raises(TypeError, match=pattern):
        call(lqr, x0, reference, Q)


def test_ragged_input_is_a_value_error():
    lqr = control.TrackingLQR(control.DoubleIntegrator(1, 0.1), jit=False)
    with pytest.raises(ValueError, match="^reference is ragged"):
        lqr.solve(np.zeros(2), [[0.0, 0.0], [1.0]], np.eye(2))


def test_overflow_raises_with_a_remedy():
    lqr = control.TrackingLQR(control.DoubleIntegrator(1, 0.1), jit=False)
    with pytest.raises(FloatingPointError, match="reduce the precision"):
        lqr.solve(np.zeros(2), np.full((5, 2), 10.0), 1e307 * np.eye(2))


@pytest.mark.parametrize("R_varying", [False, True])
def test_padded_horizon_gives_the_same_plan(jit, R_varying):
    """Zero-cost padding at the far end (one compiled function for several lengths) changes nothing."""
    system, x0, reference, Q, R = random_problem(T=9, seed=3, R_varying=R_varying)
    Q_f = random_psd(np.random.default_rng(2), 1, system.n_states)[0]
    lqr = control.TrackingLQR(system, R, jit=jit)
    plain = lqr.solve(x0, reference, Q, terminal_weight=Q_f, t0=0.3)
    padded = lqr.solve(x0, reference, Q, terminal_weight=Q_f, t0=0.3, horizon=14)
    for field in ("states", "controls", "gains", "feedforward", "times"):
        np.testing.assert_allclose(getattr(padded, field), getattr(plain, field), rtol=1e-10, atol=1e-12)
    assert padded.cost == pytest.approx(plain.cost, rel=1e-10)
    assert padded.horizon == 9 and padded.states.shape == (10, system.n_states)
    with pytest.raises(ValueError, match="^horizon is 8"):
        lqr.solve(x0, reference, Q, horizon=8)


def test_time_varying_R_with_a_partial_last_block_jit(jit):
    """T = 9 is not a multiple of the 4 unrolled steps: the padded steps of a time-varying R stay exact."""
    system, x0, reference, Q, R = random_problem(T=9, seed=3, R_varying=True)
    plan = control.TrackingLQR(system, R, jit=jit).solve(x0, reference, Q)
    gains, feedforward = control.riccati_numpy(system.A, system.B, Q, reference, R)
    assert relative_error(plan.gains, gains) < 1e-9
    assert relative_error(plan.feedforward, feedforward) < 1e-9

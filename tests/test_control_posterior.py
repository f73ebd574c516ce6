"""control.precision_from_covariance and the posterior -> plan bridge."""

import numpy as np
import pytest

import control


class ViaPointPosterior:
    """A stand-in posterior: smooth 3-D mean, covariance that shrinks to ~0 at a via-point (t = 0.5 s)."""

    def __init__(self, via_variance=1e-12):
        self.via_variance = via_variance
        self.calls = []

    def mean(self, t):
        return np.stack([np.sin(2 * t), np.cos(2 * t), 0.5 * t], axis=1)

    def predict(self, x):
        self.calls.append(np.array(x))
        t = x[:, 0]
        rotation = np.array([[1.0, 0.3, 0.0], [0.3, 1.0, 0.2], [0.0, 0.2, 1.0]])  # correlated axes
        variance = self.via_variance + 0.05 * (t - 0.5) ** 2
        return self.mean(t), variance[:, None, None] * rotation


def test_precision_is_scaled_inverse_covariance_within_bounds():
    rng = np.random.default_rng(0)
    M = rng.standard_normal((20, 3, 3))
    cov = M @ M.transpose(0, 2, 1) + 0.1 * np.eye(3)
    Q = control.precision_from_covariance(cov, scale=2.5, velocity_precision=0.7)
    assert Q.shape == (20, 6, 6)
    np.testing.assert_allclose(Q[:, :3, :3], 2.5 * np.linalg.inv(cov), rtol=1e-9)  # cross-axis terms kept
    np.testing.assert_allclose(Q[:, 3:, 3:], np.tile(0.7 * np.eye(3), (20, 1, 1)))
    np.testing.assert_array_equal(Q[:, :3, 3:], 0.0)
    np.testing.assert_array_equal(Q, Q.transpose(0, 2, 1))
    assert control.precision_from_covariance(cov, order=3).shape == (20, 9, 9)
    np.testing.assert_array_equal(control.precision_from_covariance(cov)[:, 3:, 3:], 0.0)  # default: free velocity


def test_precision_eigenvalues_are_clipped():
    cov = np.array([np.diag([1e-12, 1e-3, 10.0]), np.diag([0.0, 1.0, 1e-7])])
    Q = control.precision_from_covariance(cov, scale=1.0, min_variance=1e-6, max_precision=1e5)
    eig = np.linalg.eigvalsh(Q[:, :3, :3])
    assert eig.max() <= 1e5 * (1 + 1e-12)
    np.testing.assert_allclose(np.sort(eig[0]), [0.1, 1e3, 1e5])
    np.testing.assert_allclose(np.sort(eig[1]), [1.0, 1e5, 1e5])
    loose = control.precision_from_covariance(cov, min_variance=1e-9, max_precision=np.inf)
    assert np.linalg.eigvalsh(loose[:, :3, :3]).max() == pytest.approx(1e9)  # min_variance bounds it alone


@pytest.mark.parametrize(
    "kwargs, pattern",
    [
        (dict(cov=np.ones((4, 3))), "^cov has shape"),
        (dict(cov=np.full((2, 2, 2), np.nan)), "^cov contains non-finite"),
        (dict(cov=np.array([np.diag([1.0, -1.0])])), r"^cov\[0\] is not positive semi-definite"),
        (dict(cov=np.ones((2, 2, 2)), scale=0.0), "^scale "),
        (dict(cov=np.ones((2, 2, 2)), min_variance=-1.0), "^min_variance "),
        (dict(cov=np.ones((2, 2, 2)), max_precision=0.0), "^max_precision "),
        (dict(cov=np.ones((2, 2, 2)), velocity_precision=-1.0), "^velocity_precision "),
        (dict(cov=np.ones((2, 2, 2)), order=0), "^order "),
    ],
)
def test_bad_precision_input_names_the_argument(kwargs, pattern):
    with pytest.raises(ValueError, match=pattern):
        control.precision_from_covariance(**kwargs)


def test_plan_from_posterior_tracks_mean_and_is_stiff_at_the_via_point():
    posterior = ViaPointPosterior()
    times = np.linspace(0.0, 1.0, 101)
    plan = control.plan_from_posterior(posterior, times, jit=False)
    (x,) = posterior.calls
    assert x.shape == (101, 1)
    np.testing.assert_array_equal(x[:, 0], times)
    np.testing.assert_allclose(plan.times, times, atol=1e-12)
    assert plan.dt == pytest.approx(0.01) and plan.position_dim == 3
    mean = posterior.mean(times)
    np.testing.assert_allclose(plan.reference[:, :3], mean[1:])
    np.testing.assert_allclose(plan.reference[1:-1, 3:], np.gradient(mean, 0.01, axis=0)[2:-1], rtol=1e-12)
    np.testing.assert_allclose(plan.states[0], np.concatenate([mean[0], np.zeros(3)]))  # default x0
    # stiff where the posterior is certain (the clipped via-point), compliant elsewhere
    stiffness = np.linalg.norm(plan.stiffness, axis=(1, 2))
    assert stiffness[49] > 5 * stiffness[5]
    error = np.linalg.norm(plan.states[1:, :3] - mean[1:], axis=1)
    assert error[49] < 0.2 * error[10:40].mean()
    assert np.abs(plan.gains).max() < 1e4  # bounded despite the 1e-12 variance


def test_plan_from_posterior_equals_plan_from_mean_covariance():
    posterior = ViaPointPosterior(via_variance=1e-3)
    times = np.linspace(0.2, 1.2, 41).reshape(-1, 1)  # (N, 1) accepted too
    x0 = np.array([0.1, 0.9, 0.0, 0.5, 0.0, 0.0])
    kwargs = dict(R=0.05, scale=3.0, velocity_precision=0.1, terminal_weight=10.0, jit=False)
    a = control.plan_from_posterior(posterior, times, x0, **kwargs)
    mean, cov = posterior.predict(times)
    b = control.plan_from_mean_covariance(times[:, 0], mean, cov, x0, **kwargs)
    np.testing.assert_array_equal(a.gains, b.gains)
    np.testing.assert_array_equal(a.states, b.states)
    assert a.times[0] == pytest.approx(0.2) and a.states[0] == pytest.approx(x0)


def test_larger_scale_tracks_the_mean_more_closely():
    posterior = ViaPointPosterior(via_variance=1e-2)
    times = np.linspace(0.0, 1.0, 51)
    x0 = np.zeros(6)  # off the mean: the plan has to converge to it
    errors = [
        np.linalg.norm(plan.states[1:, :3] - plan.reference[:, :3], axis=1).mean()
        for plan in (control.plan_from_posterior(posterior, times, x0, scale=s, jit=False) for s in (0.1, 1.0, 10.0))
    ]
    assert errors[0] > errors[1] > errors[2]


def test_order_three_plan():
    posterior = ViaPointPosterior(via_variance=1e-3)
    times = np.linspace(0.0, 1.0, 21)
    plan = control.plan_from_posterior(posterior, times, order=3, jit=False)
    assert plan.states.shape == (21, 9) and plan.gains.shape == (20, 3, 9)
    mean = posterior.mean(times)
    np.testing.assert_allclose(plan.reference[:, 6:], np.gradient(np.gradient(mean, 0.05, axis=0), 0.05, axis=0)[1:])


class Broken:
    def __init__(self, output):
        self.output = output

    def predict(self, x):
        return self.output


@pytest.mark.parametrize(
    "posterior, pattern",
    [
        (Broken((np.zeros((11, 2)), np.zeros((11, 3, 3)))), "^cov has shape"),
        (Broken((np.zeros((10, 2)), np.zeros((10, 2, 2)))), "^mean has shape"),
        (Broken((np.full((11, 1), np.nan), np.ones((11, 1, 1)))), "^mean contains non-finite"),
    ],
)
def test_bad_posterior_names_the_argument(posterior, pattern):
    with pytest.raises(ValueError, match=pattern):
        control.plan_from_posterior(posterior, np.linspace(0, 1, 11), jit=False)


@pytest.mark.parametrize(
    "posterior, pattern",
    [(object(), "^posterior is a object without a predict"), (Broken(None), "^posterior.predict returned"),
     (Broken((np.zeros((11, 1)), "cov")), "^cov ")],
)
def test_posterior_of_the_wrong_type_raises_type_error(posterior, pattern):
    with pytest.raises(TypeError, match=pattern):
        control.plan_from_posterior(posterior, np.linspace(0, 1, 11), jit=False)


@pytest.mark.parametrize(
    "kwargs, pattern",
    [(dict(scale="1"), "^scale "), (dict(order=2.5), "^order "), (dict(min_variance=None), "^min_variance "),
     (dict(velocity_precision=True), "^velocity_precision ")],
)
def test_precision_settings_of_the_wrong_type_raise_type_error(kwargs, pattern):
    with pytest.raises(TypeError, match=pattern):
        control.precision_from_covariance(np.ones((2, 1, 1)), **kwargs)


def test_noise_free_via_point_rounding_is_not_indefinite():
    """A covariance that is zero up to rounding (a via-point with noise 0) is clipped, not rejected."""
    cov = np.tile(np.diag([4e-3, 1e-3, 2e-3]), (5, 1, 1))
    cov[2] = np.array([[-6e-17, 1e-17, 0.0], [1e-17, 2e-17, 0.0], [0.0, 0.0, -3e-18]])  # rounding of zero
    Q = control.precision_from_covariance(cov, min_variance=1e-6, max_precision=1e6)
    np.testing.assert_allclose(np.linalg.eigvalsh(Q[2, :3, :3]), 1e6, rtol=1e-12)  # the exact point: stiffest
    np.testing.assert_allclose(Q[0, :3, :3], np.linalg.inv(cov[0]), rtol=1e-12)
    # an eigenvalue of -1e-3 in a trajectory whose largest variance is 4e-3 is not rounding
    cov[2] = np.diag([-1e-3, 1e-3, 1e-3])
    with pytest.raises(ValueError, match=r"^cov\[2\] is not positive semi-definite"):
        control.precision_from_covariance(cov)


def test_noise_free_posterior_plans(b_model):
    """A GMRGP conditioned with noise 0 (an exact via-point) plans: its posterior covariance is 0 up to rounding."""
    import gmrgp

    x, y, gmm, gmr = b_model
    model = gmrgp.GMRGP(gmr)
    x_via = np.array([[0.37], [0.9]])
    posterior = model.condition(x_via, gmr.predict_mean(x_via) + 0.1, via_variance=0.0)
    times = np.linspace(0.0, 1.0, 101)
    mean, cov = posterior.predict(times[:, None])
    variances = np.linalg.eigvalsh(cov)
    assert variances[[37, 90]].max() < 1e-12 * variances.max()  # exact points: zero up to rounding
    plan = control.plan_from_posterior(posterior, times, jit=False)
    assert np.isfinite(plan.gains).all()
    stiffness = np.trace(plan.stiffness, axis1=1, axis2=2)
    assert stiffness[36] > 3 * np.median(stiffness)  # the exact via-point gets the stiffest (clipped) precision


def test_huge_covariance_raises_instead_of_nan():
    with pytest.raises(ValueError, match=r"^cov\[0\] has a variance of 1e\+308"):
        control.precision_from_covariance(1e308 * np.eye(3)[None])
    Q = control.precision_from_covariance(1e200 * np.eye(3)[None])  # large but representable: tiny precision
    np.testing.assert_allclose(Q[0, :3, :3], 1e-200 * np.eye(3))


@pytest.mark.parametrize(
    "times, pattern",
    [(np.array([0.0, 0.1, 0.3]), "^times is not increasing with a uniform step"),
     (np.array([0.0, -0.1, -0.2]), "^times is not increasing"), (np.array([0.0]), "^times has shape"),
     (np.array([0.0, np.nan]), "^times contains non-finite")],
)
def test_bad_times_name_the_argument(times, pattern):
    with pytest.raises(ValueError, match=pattern):
        control.plan_from_mean_covariance(times, np.zeros((len(times), 1)), np.ones((len(times), 1, 1)))


@pytest.mark.slow  # compiles the LQR with the C compiler (a subprocess, ~2 s per shape) (JIT is the default)
def test_hold_terminal_weight_keeps_the_gains_up_to_the_end():
    """With terminal_weight="hold" every gain of a constant-precision plan is the infinite-horizon gain."""
    from scipy.linalg import solve_discrete_are

    T, dt, r = 150, 0.01, 0.1
    times = dt * np.arange(T + 1)
    mean = np.column_stack([np.linspace(0, 0.2, T + 1), np.zeros(T + 1), 0.3 * np.ones(T + 1)])
    cov = np.tile(np.diag([1e-4, 4e-4, 1e-3]), (T + 1, 1, 1))
    free = control.plan_from_mean_covariance(times, mean, cov, R=r)
    held = control.plan_from_mean_covariance(times, mean, cov, R=r, terminal_weight="hold")
    system = control.DoubleIntegrator(3, dt)
    Q = held.Q[-1]
    X = solve_discrete_are(system.A, system.B, Q, r * np.eye(3))
    K_inf = np.linalg.solve(r * np.eye(3) + system.B.T @ X @ system.B, system.B.T @ X @ system.A)
    np.testing.assert_allclose(held.gains, np.broadcast_to(K_inf, held.gains.shape), rtol=1e-8, atol=1e-8)
    assert np.trace(free.stiffness[-1]) < 0.2 * np.trace(held.stiffness[-1])  # without it, the end goes soft
    with pytest.raises(ValueError, match="terminal_weight is 'keep'"):
        control.plan_from_mean_covariance(times, mean, cov, terminal_weight="keep")


@pytest.mark.parametrize("D", [1, 2, 3, 4])
def test_precision_equals_the_clipped_eigen_decomposition(D):
    """Unclipped times take a closed-form inverse (D <= 3), clipped ones the eigenvalues: both agree with
    V diag(min(scale / max(λ, min_variance), max_precision)) Vᵀ computed directly."""
    rng = np.random.default_rng(D)
    a = rng.standard_normal((200, D, D))
    cov = a @ a.transpose(0, 2, 1) * 10.0 ** rng.uniform(-7, -1, (200, 1, 1))
    cov[::9] = 0.0  # exact via-points: every eigenvalue clipped
    scale, min_variance, max_precision = 2.0, 1e-6, 1e5
    Q = control.precision_from_covariance(cov, scale=scale, min_variance=min_variance, max_precision=max_precision)
    lam, vec = np.linalg.eigh(cov)
    q = np.minimum(scale / np.maximum(lam, min_variance), max_precision)
    expected = (vec * q[:, None, :]) @ vec.transpose(0, 2, 1)
    err = np.abs(Q[:, :D, :D] - expected).max(axis=(1, 2)) / np.abs(expected).max(axis=(1, 2))
    assert err.max() < 1e-9


def test_tracking_plan_reuses_the_precisions_of_equal_covariances_only():
    """With a precision cache, covariances equal to the end of the kept ones take the end of the kept precisions
    (the same plan as without the cache); any other covariance, or other settings, is bounded and inverted anew."""
    from control.posterior import tracking_plan

    rng = np.random.default_rng(4)
    T = 60
    times = 0.01 * np.arange(T + 1)
    mean = np.column_stack([np.sin(times), np.cos(times), times])
    a = rng.standard_normal((T + 1, 3, 3))
    cov = a @ a.transpose(0, 2, 1) * 10.0 ** rng.uniform(-8, -3, (T + 1, 1, 1))
    cov[40] = 1e-2 * np.eye(3)  # the largest entry, kept by both horizons
    lqr = control.TrackingLQR(control.DoubleIntegrator(3, 0.01), 0.1, jit=False)
    settings = dict(scale=1.0, min_variance=1e-6, max_precision=1e6, velocity_precision=0.0, terminal_weight=None)
    cache: dict = {}

    def plan(k, c, **changes):
        return tracking_plan(lqr, times[k:], mean[k:], c[k:], None, precision_cache=cache, **(settings | changes))

    first = plan(0, cov)
    later = plan(10, cov)  # the end of the same covariances: the kept precisions
    assert np.shares_memory(later.Q, first.Q)
    expected = control.precision_from_covariance(cov[11:], min_variance=1e-6, max_precision=1e6)
    np.testing.assert_array_equal(later.Q, expected)
    moved = cov.copy()
    moved[30, 0, 0] *= 1.5
    other = plan(10, moved)
    assert not np.shares_memory(other.Q, first.Q)
    np.testing.assert_array_equal(other.Q, control.precision_from_covariance(moved[11:], min_variance=1e-6,
                                                                             max_precision=1e6))
    shorter = plan(45, moved)  # the largest entry dropped: the rows kept, judged again where its tolerance decides
    assert np.shares_memory(shorter.Q, other.Q)
    np.testing.assert_array_equal(shorter.Q, control.precision_from_covariance(moved[46:], min_variance=1e-6,
                                                                               max_precision=1e6))
    stiffer = plan(10, moved, scale=2.0)  # other settings: computed anew
    np.testing.assert_array_equal(stiffer.Q, control.precision_from_covariance(moved[11:], scale=2.0,
                                                                               min_variance=1e-6, max_precision=1e6))

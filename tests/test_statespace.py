"""The state-space engine (gmrgp._engine.statespace) against the dense one: same likelihood, gradient and fit,
exactly."""

import warnings

import numpy as np
import pytest

import gmrgp
from gmrgp._engine import statespace as ss

MATERNS = [gmrgp.Matern12, gmrgp.Matern32, gmrgp.Matern52]


def _fitted_gmr(x, y, n_components):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # EM's convergence is not what is tested
        gmm = gmrgp.GaussianMixture(n_components, max_iter=60, random_state=0).fit(np.hstack([x, y]))
    return gmrgp.GMR(gmm, 1)


def demonstrations(n_outputs: int, n_times: int, grid: str, random_state: int = 0):
    """Five noisy demonstrations of a smooth D-dimensional curve on 0-2 s.

    grid 'shared': every demonstration at the same times (the dense engine's repeated-input form);
    'different': each its own times (jittered, subsampled with gaps, one with a repeated time and one time shared
    by three demonstrations), so some times hold several observations and most hold one."""
    rng = np.random.default_rng(random_state)
    base = np.linspace(0.0, 2.0, n_times)
    xs, ys = [], []
    for m in range(5):
        if grid == "shared":
            t = base
        else:
            t = np.sort(np.concatenate([base[m::2] + 0.003 * rng.standard_normal(base[m::2].size), [1.0]]))
            if m == 0:
                t = np.sort(np.concatenate([t, t[5:7]]))  # two times observed twice by one demonstration
        f = np.column_stack([np.sin((d + 1) * t + 0.2 * m) + 0.3 * d * t for d in range(n_outputs)])
        xs.append(t[:, None])
        ys.append(f + 0.05 * rng.standard_normal(f.shape))
    return np.vstack(xs), np.vstack(ys)


def model(kernels, n_components, n_outputs, x, y, noise=None):
    gmr = _fitted_gmr(x, y, n_components)
    noise = np.linspace(2e-3, 4e-3, n_outputs) if noise is None else noise
    return gmrgp.GMRGP(gmr, lengthscales=np.linspace(0.15, 0.6, n_components), noise_variance=noise,
                       kernels=kernels)


def relative(a, b):
    return np.max(np.abs(np.asarray(a) - np.asarray(b))) / max(np.max(np.abs(b)), 1e-300)


# ---------------------------------------------------------------- the state-space forms
@pytest.mark.parametrize("kind", MATERNS, ids=lambda k: k.__name__)
def test_state_space_form_reproduces_the_kernel_and_its_derivative(kind):
    kernel = kind(0.7)
    form = ss.state_space_form(kernel)
    r = np.linspace(0.0, 4.0, 50)
    s = form.rate * r / kernel.lengthscale
    phi = ss.transition(form, s)
    np.testing.assert_allclose((phi @ form.p_inf)[:, 0, 0], kernel.from_distance(r), rtol=1e-13, atol=1e-15)
    dphi = ss.transition_dlog(form, s, phi)
    np.testing.assert_allclose((dphi @ form.p_inf)[:, 0, 0], kernel.gradient_from_distance(r)[:, 0],
                               rtol=1e-12, atol=1e-15)
    # φ(s) = exp(F₁ s) (an independent matrix exponential) and P∞ is stationary: F₁ P∞ + P∞ F₁ᵀ = −q e_p e_pᵀ
    from scipy.linalg import expm

    np.testing.assert_allclose(phi[17], expm(form.f1 * s[17]), rtol=1e-12, atol=1e-14)
    lyap = form.f1 @ form.p_inf + form.p_inf @ form.f1.T
    q = -lyap[-1, -1]
    lyap[-1, -1] = 0.0
    assert q > 0 and np.abs(lyap).max() < 1e-14


def test_matern12_is_the_exponential_kernel():
    k = gmrgp.Matern12(0.3)
    r = np.linspace(0, 2, 30)
    np.testing.assert_allclose(k.from_distance(r), np.exp(-r / 0.3), rtol=1e-15)
    eps = 1e-6
    fd = (k.with_theta(k.theta + eps).from_distance(r) - k.with_theta(k.theta - eps).from_distance(r)) / (2 * eps)
    np.testing.assert_allclose(k.gradient_from_distance(r)[:, 0], fd, atol=1e-9)
    assert gmrgp.kernels.make_kernel("matern12", 0.3).lengthscale == 0.3


# ---------------------------------------------------------------- exactness against the dense engine
CASES = [(1, 1), (3, 2), (6, 3)]


@pytest.mark.parametrize("grid", ["shared", "different"])
@pytest.mark.parametrize("n_components,n_outputs", CASES)
@pytest.mark.parametrize("kind", MATERNS + ["mixed"], ids=lambda k: getattr(k, "__name__", k))
def test_likelihood_and_gradient_equal_the_dense_engine(kind, n_components, n_outputs, grid):
    x, y = demonstrations(n_outputs, 60, grid)
    if kind == "mixed":  # a different Matérn order per component
        kernels = [MATERNS[c % 3](0.2 + 0.1 * c) for c in range(n_components)]
    else:
        kernels = kind.__name__.lower()
    gp = model(kernels, n_components, n_outputs, x, y)
    dense, g_dense = gp.log_marginal_likelihood(x, y, eval_gradient=True, engine="dense")
    value, g_ss = gp.log_marginal_likelihood(x, y, eval_gradient=True, engine="statespace")
    assert abs(value - dense) <= 1e-8 * abs(dense)
    assert relative(g_ss, g_dense) <= 1e-8
    assert g_ss.shape == gp.theta.shape


@pytest.mark.slow
@pytest.mark.parametrize("n_times", [1000])
def test_exact_at_a_thousand_times(n_times):
    x, y = demonstrations(3, n_times, "shared")
    gp = model("matern52", 6, 3, x, y)
    dense, g_dense = gp.log_marginal_likelihood(x, y, eval_gradient=True, engine="dense")
    value, g_ss = gp.log_marginal_likelihood(x, y, eval_gradient=True, engine="statespace")
    assert abs(value - dense) <= 1e-8 * abs(dense)
    assert relative(g_ss, g_dense) <= 1e-8


def test_gradient_matches_finite_differences():
    """An independent check of the adjoint, on data where the dense engine is not involved at all."""
    x, y = demonstrations(2, 80, "different", random_state=3)
    gp = model("matern32", 3, 2, x, y)
    _, grad = gp.log_marginal_likelihood(x, y, eval_gradient=True, engine="statespace")
    eps = 1e-5
    for i in range(gp.theta.size):
        e = np.zeros(gp.theta.size)
        e[i] = eps
        up = gp._with_theta(gp.theta + e).log_marginal_likelihood(x, y, engine="statespace")
        down = gp._with_theta(gp.theta - e).log_marginal_likelihood(x, y, engine="statespace")
        assert abs((up - down) / (2 * eps) - grad[i]) <= 1e-5 * max(1.0, abs(grad[i]))


def test_demonstrations_in_any_order_give_the_same_likelihood():
    x, y = demonstrations(2, 50, "different")
    gp = model("matern52", 3, 2, x, y)
    perm = np.random.default_rng(0).permutation(x.shape[0])
    a = gp.log_marginal_likelihood(x, y, engine="statespace")
    b = gp.log_marginal_likelihood(x[perm], y[perm], engine="statespace")
    assert abs(a - b) <= 1e-10 * abs(a)


def test_fitted_hyperparameters_agree():
    x, y = demonstrations(2, 80, "shared", random_state=1)
    gp = model("matern52", 3, 2, x, y)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", gmrgp.BoundWarning)
        dense = gmrgp.GMRGP(gp.gmr, lengthscales=0.3, noise_variance=1e-3).fit(x, y, engine="dense")
        state = gmrgp.GMRGP(gp.gmr, lengthscales=0.3, noise_variance=1e-3).fit(x, y, engine="statespace")
    assert dense.fit_result_.engine == "dense" and state.fit_result_.engine == "statespace"
    assert abs(state.fit_result_.fun - dense.fit_result_.fun) <= 1e-8 * abs(dense.fit_result_.fun)
    np.testing.assert_allclose(state.theta, dense.theta, rtol=0, atol=1e-4)  # log space: 1e-4 relative
    # the same model: the posteriors given via-points agree
    tv, yv = np.array([[0.4], [1.5]]), np.array([[0.5, 0.8], [1.2, 0.1]])
    t = np.linspace(0, 2, 101)[:, None]
    m1, c1 = dense.condition(tv, yv).predict(t)
    m2, c2 = state.condition(tv, yv).predict(t)
    assert relative(m2, m1) < 1e-3 and relative(c2, c1) < 1e-2


# ---------------------------------------------------------------- the choice of the engine
def test_auto_picks_the_state_space_engine_by_size_only_where_it_applies():
    kernels = [gmrgp.Matern52(1.0)] * 2
    assert ss.engine_choice("auto", kernels, 1, ss.AUTO_MIN_TIMES + 1) == "statespace"
    assert ss.engine_choice("auto", kernels, 1, ss.AUTO_MIN_TIMES) == "dense"
    assert ss.engine_choice("auto", [gmrgp.RBF(1.0)] * 2, 1, 10**6) == "dense"
    assert ss.engine_choice("auto", kernels, 2, 10**6) == "dense"
    assert ss.engine_choice("dense", kernels, 1, 10**6) == "dense"
    x, y = demonstrations(2, ss.AUTO_MIN_TIMES + 20, "shared")
    gp = model("matern32", 2, 2, x, y)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert gp.fit(x, y, max_iter=2).fit_result_.engine == "statespace"


@pytest.mark.parametrize("kernels,what", [
    ("rbf", "RBF"),
    (gmrgp.Matern52(0.5) + gmrgp.RBF(1.0), "Sum"),
    (gmrgp.Matern32(0.5) * gmrgp.Matern32(1.0), "Product"),
])
def test_forcing_the_state_space_engine_on_other_kernels_says_why(kernels, what):
    x, y = demonstrations(1, 30, "shared")
    gp = model(kernels, 2, 1, x, y)
    with pytest.raises(ValueError, match=f"engine='statespace' does not apply: kernels {what}"):
        gp.log_marginal_likelihood(x, y, engine="statespace")
    with pytest.raises(ValueError, match="no exact state-space form"):
        gp.fit(x, y, engine="statespace")
    gp.log_marginal_likelihood(x, y)  # auto: the dense engine


def test_state_space_engine_needs_one_input():
    rng = np.random.default_rng(0)
    x = rng.uniform(0, 1, (40, 2))
    y = np.column_stack([np.sin(3 * x[:, 0]) + x[:, 1]])
    gmm = gmrgp.GaussianMixture(2, random_state=0).fit(np.hstack([x, y]))
    gp = gmrgp.GMRGP(gmrgp.GMR(gmm, 2), lengthscales=0.5, noise_variance=1e-2)
    with pytest.raises(ValueError, match="needs one input"):
        gp.log_marginal_likelihood(x, y, engine="statespace")


@pytest.mark.parametrize("engine,error", [("kalman", ValueError), (3, TypeError)])
def test_bad_engine_is_named(engine, error):
    x, y = demonstrations(1, 30, "shared")
    gp = model("matern52", 2, 1, x, y)
    with pytest.raises(error, match="engine must be"):
        gp.fit(x, y, engine=engine)


def test_mogp_has_the_dense_engine_only():
    x, y = demonstrations(2, 30, "shared")
    mogp = gmrgp.MOGP(1, W=np.ones((1, 2, 1)))
    dense = mogp.log_marginal_likelihood(x, y, engine="dense")
    assert mogp.log_marginal_likelihood(x, y) == dense
    with pytest.raises(ValueError, match="engine must be 'auto' or 'dense' for MOGP"):
        mogp.log_marginal_likelihood(x, y, engine="statespace")


# ---------------------------------------------------------------- coarse to fine
def test_coarse_steps_and_subsample():
    assert ss.coarse_steps(20000) == [100, 10]
    assert ss.coarse_steps(2000) == [10]
    assert ss.coarse_steps(ss.COARSE_MIN_TIMES - 1) == []
    assert ss.coarse_steps(1000, min_times=0) == []  # 100 times would be below the state-space engine's range
    x, _ = demonstrations(1, 100, "shared")
    np.testing.assert_array_equal(x[ss.subsample(x[:, 0], 10)], x[::10])  # every 10th sample of each demonstration
    t = np.array([0.3, 0.1, 0.2, 0.1, 0.4, 0.5])
    np.testing.assert_array_equal(ss.subsample(t, 2), [True, True, False, True, False, True])  # 0.1, 0.3, 0.5


def test_preconditioner_is_the_inverse_hessian_diagonal_in_theta():
    from scipy.optimize import minimize

    hess = np.array([[4.0, 1.0], [1.0, 9.0]])  # a quadratic whose L-BFGS-B inverse Hessian converges to hess⁻¹
    res = minimize(lambda v: (0.5 * v @ hess @ v, hess @ v), [1.0, -2.0], jac=True, method="L-BFGS-B")
    expected = np.sqrt(np.diag(np.linalg.inv(hess)))
    np.testing.assert_allclose(ss.preconditioner(res.hess_inv), expected, rtol=0.2)
    np.testing.assert_allclose(ss.preconditioner(np.linalg.inv(hess), np.array([2.0, 3.0])), expected * [2, 3],
                               rtol=1e-12)  # in θ when the level ran in θ / units


@pytest.mark.slow  # 2-3 s: kept out of the fast loop (under a minute)
def test_coarse_to_fine_reaches_a_stationary_point_of_the_full_likelihood():
    """The warm starts change where the last fit starts, not what it maximises: at its result the full likelihood's
    gradient is so small that a Newton step (Hessian by differences of the exact gradient) would gain less than the
    optimiser's own stopping tolerance, and the direct fit reaches the same point."""
    x, y = demonstrations(2, 1600, "shared", random_state=1)
    gmr = _fitted_gmr(x, y, 3)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", gmrgp.BoundWarning)
        direct = gmrgp.GMRGP(gmr, kernels="matern52").fit(x, y, coarse_to_fine=False)
        warm = gmrgp.GMRGP(gmr, kernels="matern52").fit(x, y)  # the default: 1600 distinct times
    assert direct.fit_result_.coarse_nfev == [] and len(warm.fit_result_.coarse_nfev) == 1
    assert not warm.fit_result_.at_bounds
    value, grad = warm.log_marginal_likelihood(x, y, eval_gradient=True)
    eps = 1e-4
    hess = np.empty((grad.size, grad.size))
    for i in range(grad.size):
        e = np.zeros(grad.size)
        e[i] = eps
        up = warm._with_theta(warm.theta + e).log_marginal_likelihood(x, y, eval_gradient=True)[1]
        down = warm._with_theta(warm.theta - e).log_marginal_likelihood(x, y, eval_gradient=True)[1]
        hess[i] = (up - down) / (2 * eps)
    hess = 0.5 * (hess + hess.T)
    assert np.linalg.eigvalsh(hess).max() < 0  # a maximum
    gain = -0.5 * grad @ np.linalg.solve(hess, grad)  # what a Newton step would still gain
    assert 0 <= gain <= 2.2e-9 * abs(value)  # L-BFGS-B's relative-reduction tolerance (factr 1e7)
    assert abs(value + direct.fit_result_.fun) <= 1e-8 * abs(value)
    np.testing.assert_allclose(warm.theta, direct.theta, rtol=0, atol=1e-3)  # log space


def test_coarse_to_fine_argument_is_checked():
    x, y = demonstrations(1, 30, "shared")
    gp = model("matern52", 2, 1, x, y)
    with pytest.raises(TypeError, match="coarse_to_fine must be a bool or None"):
        gp.fit(x, y, coarse_to_fine="yes")

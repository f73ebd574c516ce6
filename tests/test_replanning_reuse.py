"""Reuse of the last re-planning cycle's work: the GMR-based GP's conditioning set, the precisions of a receding
horizon and the Riccati recursion's factors. Each reuse is checked against the computation from scratch (1e-10
relative or tighter), with the cases where it must not apply."""

import pickle

import numpy as np
import pytest

import control
import gmrgp
from control import posterior as cp

DT = 0.01
TIMES = DT * np.arange(301)
SETTINGS = (1.0, 1e-6, 1e6, 0.0, 2)  # scale, min_variance, max_precision, velocity_precision, order


def rel(a, b):
    return float(np.abs(np.asarray(a) - np.asarray(b)).max() / max(np.abs(np.asarray(b)).max(), 1e-300))


@pytest.fixture(scope="module")
def prior():
    """The peg-in-hole sizes: a GMR-based GP of 3-D positions over 3 s (4 components), 5 via-points."""
    rng = np.random.default_rng(0)
    t = np.linspace(0.03, 3.0, 100)
    s = np.clip(t / 2.0, 0, 1) ** 3 * (10 - 15 * np.clip(t / 2.0, 0, 1) + 6 * np.clip(t / 2.0, 0, 1) ** 2)
    start, goal = np.array([0.3, 0.3, 0.4]), np.array([0.55, -0.1, 0.15])
    demos = [np.column_stack([t, start + s[:, None] * (goal - start)
                              + np.sin(np.pi * s)[:, None] * rng.normal([0.0, 0.0, 0.03], 0.02, 3)])
             for _ in range(5)]
    gmm = gmrgp.GaussianMixture(4, random_state=0, reg=1e-8).fit(np.vstack(demos), n_demos=5)
    model = gmrgp.GMRGP(gmrgp.GMR(gmm, 1), lengthscales=1.0, noise_variance=1e-4)
    x_via = np.array([[0.0], [0.8], [1.4], [2.0], [3.0]])
    y_via = model.predict(x_via)[0] + np.array([[0, 0, 0], [0, 0.05, 0.12], [0, 0.05, 0.12], [0, 0, 0.02],
                                                [0, 0, 0]])
    return model, x_via, y_via


def fresh(model):
    """A copy that has kept nothing (pickling drops the shared conditioning set)."""
    return pickle.loads(pickle.dumps(model))


# ------------------------------------------------------------------------------------------ the GMR-based GP
def test_conditioning_on_the_same_inputs_equals_a_fresh_conditioning(prior):
    model, x_via, y_via = prior
    model = fresh(model)
    rng = np.random.default_rng(1)
    model.condition(x_via, y_via, 1e-8).predict(TIMES[:, None])  # keeps the set and its prediction
    for k in (0, 3, 150, 299):
        y = y_via + rng.normal(0.0, 0.01, y_via.shape)
        post = model.condition(x_via, y, 1e-8)
        mean, cov = post.predict(TIMES[k:, None])  # the end of the kept prediction's inputs
        ref_mean, ref_cov = fresh(model).condition(x_via, y, 1e-8).predict(TIMES[k:, None])
        assert rel(mean, ref_mean) < 1e-12 and np.array_equal(cov, ref_cov)
        assert np.array_equal(post._factor.alpha, fresh(model).condition(x_via, y, 1e-8)._factor.alpha)


def test_other_inputs_noises_or_kernels_are_not_reused(prior):
    model, x_via, y_via = prior
    model = fresh(model)
    model.condition(x_via, y_via, 1e-8).predict(TIMES[:, None])
    moved = x_via + np.array([[0.0], [0.05], [0.0], [0.0], [0.0]])
    cases = [(moved, 1e-8, TIMES[10:]), (x_via, 1e-6, TIMES[10:]), (x_via, 1e-8, TIMES[10:] + 0.001)]
    for x, noise, t in cases:
        mean, cov = model.condition(x, y_via, noise).predict(t[:, None])
        ref_mean, ref_cov = fresh(model).condition(x, y_via, noise).predict(t[:, None])
        assert rel(mean, ref_mean) < 1e-12 and rel(cov, ref_cov) < 1e-12
    other = model._with_theta(model.theta + 0.3)  # other kernels: a copy keeps no set of its parent
    mean, cov = other.condition(x_via, y_via, 1e-8).predict(TIMES[:, None])
    ref_mean, ref_cov = fresh(other).condition(x_via, y_via, 1e-8).predict(TIMES[:, None])
    assert rel(mean, ref_mean) < 1e-12 and rel(cov, ref_cov) < 1e-12
    assert rel(cov, model.condition(x_via, y_via, 1e-8).predict(TIMES[:, None])[1]) > 1e-6


def test_predictions_of_a_shared_set_are_new_arrays(prior):
    model, x_via, y_via = prior
    post = fresh(model).condition(x_via, y_via, 1e-8)
    mean, cov = post.predict(TIMES[:, None])
    expected = (mean.copy(), cov.copy())
    mean[...], cov[...] = np.nan, np.nan  # the caller's arrays: the kept terms are untouched
    again = post.predict(TIMES[5:, None], include_noise=True)  # (adds the noise in place)
    again[1][...] = np.nan
    m2, c2 = post.predict(TIMES[5:, None])
    assert np.array_equal(c2, expected[1][5:]) and rel(m2, expected[0][5:]) < 1e-12


def test_incremental_updates_of_a_shared_posterior_are_exact(prior):
    model, x_via, y_via = prior
    post = fresh(model).condition(x_via, y_via, 1e-8)
    post.predict(TIMES[:, None])
    moved = post.replace_via_point(1, [[0.9]], y_via[1:2] + 0.01, 1e-8)
    x2, y2 = np.vstack([np.delete(x_via, 1, 0), [[0.9]]]), np.vstack([np.delete(y_via, 1, 0), y_via[1:2] + 0.01])
    mean, cov = moved.predict(TIMES[3:, None])
    ref_mean, ref_cov = fresh(model).condition(x2, y2, 1e-8).predict(TIMES[3:, None])
    assert rel(mean, ref_mean) < 1e-10 and rel(cov, ref_cov) < 1e-10


# ------------------------------------------------------------------------------------------ precisions
def reference_precision(cov, scale=1.0, min_variance=1e-6, max_precision=1e6):
    """The formula of precision_from_covariance by plain eigen-decompositions (no scaling, no closed forms)."""
    lam, vec = np.linalg.eigh(cov)
    q = np.minimum(scale / np.maximum(np.maximum(lam, 0.0), min_variance), max_precision)
    return (vec * q[:, None, :]) @ vec.transpose(0, 2, 1)


def posterior_covariances(prior):
    model, x_via, y_via = prior
    return fresh(model).condition(x_via, y_via, 1e-8).predict(TIMES[:, None])[1][1:]


def test_precision_agrees_with_plain_eigen_decompositions(prior):
    cov = posterior_covariances(prior)
    rng = np.random.default_rng(2)
    M = rng.standard_normal((200, 3, 3)) * np.logspace(-7, -3, 200)[:, None, None]
    for c, min_variance in ((cov, 1e-6), (M @ M.transpose(0, 2, 1), 1e-6), (1e300 * cov, 1e294)):
        Q = control.precision_from_covariance(c, 1.0, min_variance, np.inf)
        ref = reference_precision(c, 1.0, min_variance, np.inf)
        per_row = np.abs(Q[:, :3, :3] - ref).max(axis=(1, 2)) / np.abs(ref).max(axis=(1, 2))
        assert per_row.max() < 1e-10


def kept(cov, settings=SETTINGS):
    cache = {}
    Q, top, kind, lowest = cp._precision_terms(cov, *settings)
    Q.setflags(write=False)
    cache["entry"] = cp._KeptPrecision.of(cov.copy(), Q, settings, top, kind, lowest)
    return cache


def test_receding_precisions_equal_the_precisions_from_scratch(prior):
    cov = posterior_covariances(prior)
    cache, judged_again = kept(cov), 0
    for k in range(1, 299):
        before = cache["entry"].top
        Q = cp._cached_precision(cache, cov[k:], SETTINGS)
        assert Q is not None
        judged_again += cache["entry"].top != before
        assert np.array_equal(Q, control.precision_from_covariance(cov[k:], *SETTINGS[:3], order=2))
    assert judged_again >= 3  # the largest entry left the horizon: rows judged again at the new tolerance


def test_a_row_the_new_tolerance_rejects_raises_as_from_scratch():
    rng = np.random.default_rng(3)
    V = np.linalg.qr(rng.standard_normal((3, 3)))[0]
    cov = np.stack([np.eye(3) * 1e-2, V @ np.diag([-5e-12, 1e-4, 2e-4]) @ V.T, np.eye(3) * 1e-4])
    cache = kept(cov)  # row 1's negative eigenvalue is rounding against 1e-2, not against 2e-4
    with pytest.raises(ValueError, match=r"cov\[0\] is not positive semi-definite") as err:
        cp._cached_precision(cache, cov[1:], SETTINGS)
    with pytest.raises(ValueError) as scratch:
        control.precision_from_covariance(cov[1:], *SETTINGS[:3])
    assert str(err.value) == str(scratch.value)


def test_a_held_row_near_the_tolerance_is_judged_again():
    """A row held at the first largest entry only thanks to its tolerance (a lowest eigenvalue of -5e-12) is not
    taken as surely held: when the largest entry leaves, it is judged again and raises as from scratch; rows far
    from the tolerance are surely held (no test at a smaller largest entry)."""
    rng = np.random.default_rng(8)
    V = np.linalg.qr(rng.standard_normal((3, 3)))[0]
    near = V @ np.diag([-5e-12, 1e-8, 2e-8]) @ V.T
    cov = np.stack([np.eye(3) * 1e-2, 3e-8 * np.eye(3), near, np.eye(3) * 1e-4])
    cache = kept(cov)
    entry = cache["entry"]
    assert list(entry.kind[1:3]) == [cp._HELD, cp._HELD]
    safe = cp._surely_held(entry.cov, entry.kind, entry.top)
    assert safe[1] and not safe[2]
    with pytest.raises(ValueError) as err:
        cp._cached_precision(cache, cov[1:], SETTINGS)
    with pytest.raises(ValueError) as scratch:
        control.precision_from_covariance(cov[1:], *SETTINGS[:3])
    assert str(err.value) == str(scratch.value)


def test_precisions_are_not_reused_for_other_covariances_or_settings(prior):
    cov = posterior_covariances(prior)
    cache = kept(cov)
    assert cp._cached_precision(cache, cov[5:] * (1 + 1e-15), SETTINGS) is None
    assert cp._cached_precision(cache, cov[5:], (2.0,) + SETTINGS[1:]) is None
    assert cp._cached_precision(cache, np.concatenate([cov[:1], cov]), SETTINGS) is None


# ------------------------------------------------------------------------------------------ the Riccati factors
@pytest.fixture(scope="module")
def lqr_problem():
    rng = np.random.default_rng(4)
    lqr = control.TrackingLQR(control.DoubleIntegrator(3, DT), 0.1, jit=False)
    M = rng.standard_normal((120, 6, 6))
    Q = M @ M.transpose(0, 2, 1)
    Q.setflags(write=False)
    t = DT * np.arange(1, 121)
    reference = np.stack([0.3 * np.sin(t), 0.2 * np.cos(2 * t), 0.1 * t, 0.3 * np.cos(t), -0.4 * np.sin(2 * t),
                          0.1 + 0 * t], axis=1)
    W = rng.standard_normal((6, 6))
    return lqr, Q, reference, W @ W.T


def assert_same_plan(a, b, rtol=1e-10):
    for field in ("states", "controls", "gains", "feedforward"):
        assert rel(getattr(a, field), getattr(b, field)) < rtol, field
    assert abs(a.cost - b.cost) <= rtol * abs(b.cost)


def test_the_affine_pass_from_kept_factors_equals_a_full_solve(lqr_problem):
    lqr, Q, reference, Q_f = lqr_problem
    rng = np.random.default_rng(5)
    cache = {}
    assert_same_plan(lqr.solve(reference[0], reference, Q, terminal_weight=Q_f, horizon=128, factor_cache=cache),
                     lqr.solve(reference[0], reference, Q, terminal_weight=Q_f, horizon=128))
    entry = cache["entry"]
    for k in (1, 2, 5, 60, 119):
        r = reference[k:] + rng.normal(0.0, 0.05, reference[k:].shape)
        x0 = r[0] + rng.normal(0.0, 0.01, 6)
        plan = lqr.solve(x0, r, Q[k:], terminal_weight=Q_f, horizon=128, factor_cache=cache)
        assert cache["entry"] is entry  # the kept factors served it
        assert_same_plan(plan, lqr.solve(x0, r, Q[k:], terminal_weight=Q_f, horizon=128))
        assert_same_plan(plan, lqr.solve(x0, r, Q[k:], terminal_weight=Q_f))  # unpadded
        g, f = control.riccati_numpy(lqr.system.A, lqr.system.B, Q[k:], r, lqr.R, Q_f)
        assert rel(plan.gains, g) < 1e-10 and rel(plan.feedforward, f) < 1e-10


def test_a_short_problem_takes_the_prepared_half_horizon(lqr_problem, monkeypatch):
    """prepare(T, reuse=True) also compiles the affine pass of half the horizon: a problem that fits in it runs
    there (fewer padded steps), with the plan of a full solve."""
    from control import _riccati

    lqr, Q, reference, Q_f = lqr_problem
    lqr.prepare(128, reuse=True)
    ran = []
    affine = _riccati.RiccatiFunction.affine
    monkeypatch.setattr(_riccati.RiccatiFunction, "affine", lambda self, *a: ran.append(self.key.T) or affine(self, *a))
    cache = {}
    lqr.solve(reference[0], reference, Q, terminal_weight=Q_f, horizon=128, factor_cache=cache)
    rng = np.random.default_rng(9)
    for k in (30, 60, 100, 119):
        r = reference[k:] + rng.normal(0.0, 0.05, reference[k:].shape)
        x0 = r[0] + rng.normal(0.0, 0.01, 6)
        plan = lqr.solve(x0, r, Q[k:], terminal_weight=Q_f, horizon=128, factor_cache=cache)
        assert ran[-1] == (64 if 120 - k <= 64 else 128)
        assert_same_plan(plan, lqr.solve(x0, r, Q[k:], terminal_weight=Q_f, horizon=128))
    built = control.riccati_functions_built()
    other = 2.0 * Q[100:]  # a short problem with other precisions: the recursion of the horizon asked for, prepared
    plan = lqr.solve(reference[100], reference[100:], other, terminal_weight=Q_f, horizon=128, factor_cache=cache)
    assert control.riccati_functions_built() == built
    assert_same_plan(plan, lqr.solve(reference[100], reference[100:], other, terminal_weight=Q_f, horizon=128))


def test_factors_are_not_reused_for_other_precisions_or_terminal_weights(lqr_problem):
    lqr, Q, reference, Q_f = lqr_problem
    cache = {}
    lqr.solve(reference[0], reference, Q, terminal_weight=Q_f, factor_cache=cache)
    first = cache["entry"]
    changed = Q[10:].copy()
    changed[50] *= 1.5
    for q, w in ((changed, Q_f), (Q[10:], 2 * Q_f), (Q[10:], None)):
        plan = lqr.solve(reference[10], reference[10:], q, terminal_weight=w, factor_cache=cache)
        assert cache["entry"] is not first
        assert_same_plan(plan, lqr.solve(reference[10], reference[10:], q, terminal_weight=w))
        first = cache["entry"]


def test_a_changed_array_is_not_taken_for_the_kept_one(lqr_problem):
    lqr, Q, reference, Q_f = lqr_problem
    mine = Q.copy()  # writeable: the cache keeps a copy
    cache = {}
    lqr.solve(reference[0], reference, mine, terminal_weight=Q_f, factor_cache=cache)
    mine[100] *= 2.0
    plan = lqr.solve(reference[20], reference[20:], mine[20:], terminal_weight=Q_f, factor_cache=cache)
    assert_same_plan(plan, lqr.solve(reference[20], reference[20:], mine[20:], terminal_weight=Q_f))


# ------------------------------------------------------------------------------------------ the planner
def cycles(planner, x_via, y_via, seed=6):
    rng = np.random.default_rng(seed)
    state = np.r_[y_via[0], 0.0, 0.0, 0.0]
    plans = [planner.update(0.0, state, x_via, y_via).plan]
    for t in np.arange(0.02, 2.9, 0.1):
        noisy = y_via.copy()
        noisy[1:3] += rng.normal(0.0, 0.002, (2, 3))
        result = planner.update(float(t), state + rng.normal(0.0, 1e-3, 6), x_via, noisy)
        assert result.replanned
        plans.append(result.plan)
    return plans


def test_a_planner_that_reuses_plans_as_one_that_does_not(prior):
    model, x_via, y_via = prior
    kwargs = dict(via_variance=1e-8, R=0.1, max_precision=1e6, jit=False)
    reusing = cycles(control.RecedingPlanner(fresh(model), TIMES, **kwargs), x_via, y_via)
    scratch = cycles(control.RecedingPlanner(fresh(model), TIMES, reuse=False, **kwargs), x_via, y_via)
    for a, b in zip(reusing, scratch):
        assert_same_plan(a, b)


@pytest.mark.slow
def test_a_compiled_planner_that_reuses_plans_as_one_that_does_not(prior):
    model, x_via, y_via = prior
    kwargs = dict(via_variance=1e-8, R=0.1, max_precision=1e6, jit=True)
    planner = control.RecedingPlanner(fresh(model), TIMES, **kwargs).prepare()
    built = control.riccati_functions_built()
    reusing = cycles(planner, x_via, y_via)
    assert control.riccati_functions_built() == built  # both compiled functions were prepared
    scratch = cycles(control.RecedingPlanner(fresh(model), TIMES, reuse=False, **kwargs), x_via, y_via)
    for a, b in zip(reusing, scratch):
        assert_same_plan(a, b)


def test_cycles_of_an_unchanged_posterior_plan_as_from_scratch(prior):
    """Via-points that do not change: every cycle after the first takes the end of the last plan (no prediction);
    its precisions are those of the remaining covariances from scratch (judged for their own largest entry, which
    leaves the horizon several times) and its plans those of a planner that reuses nothing."""
    model, x_via, y_via = prior
    kwargs = dict(via_variance=1e-8, R=0.1, max_precision=1e6, jit=False)
    reusing = control.RecedingPlanner(fresh(model), TIMES, **kwargs)
    scratch = control.RecedingPlanner(fresh(model), TIMES, reuse=False, **kwargs)
    rng = np.random.default_rng(7)
    state = np.r_[y_via[0], 0.0, 0.0, 0.0]
    reusing.update(0.0, state, x_via, y_via)
    scratch.update(0.0, state, x_via, y_via)
    posterior, tops = reusing.posterior_, set()
    for k in range(2, 299, 9):
        t = float(TIMES[k])
        x = state + rng.normal(0.0, 1e-3, 6)
        a, b = reusing.update(t, x, x_via, y_via), scratch.update(t, x, x_via, y_via)
        assert a.replanned and a.timings.predict_s == 0.0 and reusing.posterior_ is posterior
        assert_same_plan(a.plan, b.plan)
        cov = fresh(model).condition(x_via, y_via, 1e-8).predict(TIMES[k:, None])[1]
        assert np.array_equal(a.plan.Q, control.precision_from_covariance(cov[1:], 1.0, 1e-6, 1e6))
        tops.add(float(np.abs(cov[1:]).max()))
    assert len(tops) >= 3  # the largest entry left the horizon: rows judged again at the new tolerance

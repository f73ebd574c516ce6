"""Every bad input gets a clear answer: the right exception type and a message naming the argument.

Policy (DEVELOPERS.md): a wrong type raises ``TypeError``; a wrong value raises ``ValueError`` (or one of its
subclasses, ``IllConditionedError`` and ``ModelFileError``). A number that is not an integer where an integer is
expected (2.5, NaN) is a wrong type, as ``gmrgp._checks.integer`` documents. The command lines answer a bad
argument with exit status 2 and one error line naming it, before doing any work, never with a traceback.

Numerical degeneracy is constructed so that the expected answer is certain on every CPU (duplicated via-points,
exactly contradictory values), never left to rounding luck.
"""

from __future__ import annotations

import functools
import json
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import control
import gmrgp

REPO = Path(__file__).resolve().parents[1]
EXAMPLES = REPO / "examples"
UNWRITABLE = "/proc/gmrgp-no-such-dir/x"  # /proc refuses new entries, even to root


# ---------------------------------------------------------------------------------------------- small models
@functools.cache
def gmm3() -> gmrgp.GaussianMixture:
    """Two components on z = [t, y1, y2] (one input, two outputs), t in about [0, 2]."""
    covs = np.array([
        [[0.10, 0.02, -0.01], [0.02, 0.20, 0.00], [-0.01, 0.00, 0.30]],
        [[0.20, -0.03, 0.01], [-0.03, 0.10, 0.02], [0.01, 0.02, 0.20]],
    ])
    return gmrgp.GaussianMixture.from_params([0.5, 0.5], [[0.5, 0.0, 1.0], [1.5, 1.0, 0.0]], covs)


@functools.cache
def gmr() -> gmrgp.GMR:
    return gmrgp.GMR(gmm3(), 1)


@functools.cache
def gp() -> gmrgp.GMRGP:
    return gmrgp.GMRGP(gmr(), lengthscales=0.5, noise_variance=1e-3)


@functools.cache
def mogp() -> gmrgp.MOGP:
    return gmrgp.MOGP(1, kernel="rbf", lengthscales=0.5, noise_variance=1e-3, W=[[[1.0], [0.5]]],
                      kappa=[[0.1, 0.1]])


@functools.cache
def letter_b():
    demos = gmrgp.make_letter_b(5, 100, random_state=0)
    return demos, *gmrgp.stack_demos(demos, 0.02)  # t in 0.02 ... 2.0


@functools.cache
def promp() -> gmrgp.ProMP:
    _, x, y = letter_b()
    return gmrgp.ProMP(n_basis=10, reg=1e-2).fit(x, y)


@functools.cache
def kmp() -> gmrgp.KMP:
    return gmrgp.KMP(gmr(), np.linspace(0.0, 2.0, 21), lambda_mean=1e-2, lambda_cov=22.0, lengthscale=0.3)


@functools.cache
def gmr_via() -> gmrgp.GMRViaPoints:
    return gmrgp.GMRViaPoints(gmr(), window=0.1)


PRIORS = {"GMRGP": gp, "MOGP": mogp, "ProMP": promp, "KMP": kmp, "GMRViaPoints": gmr_via}


@functools.cache
def panda():
    robots = pytest.importorskip("robots")
    return robots.Panda()


@functools.cache
def scene():
    import robots.peg.task

    return robots.peg.task.demonstration_scene()


def _reachable():
    import robots.peg.task

    return np.asarray(robots.peg.task.START_POSITION, dtype=float)


def _hold_plan():
    import robots

    return robots.CartesianPlan.hold(_reachable(), 0.05, 100.0)


def _osc(**kw):
    import robots

    return robots.OperationalSpaceController(panda(), **kw)


def _save_tmp(model, tmp_path, name="model.npz"):
    path = tmp_path / name
    gmrgp.save(model, path)
    return path


# ---------------------------------------------------------------------------------------------- the table
T = TypeError
V = ValueError
ILL = gmrgp.IllConditionedError
XV = [[0.3], [0.7]]
YV = [[0.0, 1.0], [1.0, 0.0]]


def case(id_, call, exc, name):
    return pytest.param(call, exc, name, id=id_)


def _ragged_demos():
    good = np.zeros((10, 2))
    return [good, [[0.0, 1.0]] * 5 + [[0.0]] * 5, good]


def _demo(n=10):
    return np.random.default_rng(n).random((n, 2))


def _constant_cov():
    return np.tile(np.eye(2), (4, 1, 1))


CASES = [
    # ------------------------------------------------------------------ GaussianMixture
    case("gmm-reg-str", lambda: gmrgp.GaussianMixture(3, reg="a"), T, "reg"),
    case("gmm-reg-negative", lambda: gmrgp.GaussianMixture(3, reg=-1.0), V, "reg"),
    case("gmm-reg-nan", lambda: gmrgp.GaussianMixture(3, reg=np.nan), V, "reg"),
    case("gmm-n_components-0", lambda: gmrgp.GaussianMixture(0), V, "n_components"),
    case("gmm-n_components-fractional", lambda: gmrgp.GaussianMixture(2.5), T, "n_components"),
    case("gmm-n_components-str", lambda: gmrgp.GaussianMixture("3"), T, "n_components"),
    case("gmm-tol-0", lambda: gmrgp.GaussianMixture(2, tol=0.0), V, "tol"),
    case("gmm-tol-nan", lambda: gmrgp.GaussianMixture(2, tol=np.nan), V, "tol"),
    case("gmm-max_iter-0", lambda: gmrgp.GaussianMixture(2, max_iter=0), V, "max_iter"),
    case("gmm-min_iter-negative", lambda: gmrgp.GaussianMixture(2, min_iter=-1), V, "min_iter"),
    case("gmm-init-unknown", lambda: gmrgp.GaussianMixture(2, init="random"), V, "init"),
    case("gmm-sample-negative", lambda: gmm3().sample(-1), V, "n_samples"),
    case("gmm-sample-fractional", lambda: gmm3().sample(2.5), T, "n_samples"),
    case("gmm-fit-nan", lambda: gmrgp.GaussianMixture(2).fit([[0.0, np.nan]] * 10), V, "X"),
    case("gmm-fit-n_demos-0", lambda: gmrgp.GaussianMixture(2).fit(np.random.default_rng(0).random((12, 2)),
                                                                   n_demos=0), V, "n_demos"),
    case("gmm-fit-n_demos-uneven", lambda: gmrgp.GaussianMixture(2).fit(np.random.default_rng(0).random((10, 2)),
                                                                        n_demos=3), V, "n_demos"),
    case("gmm-from_params-weights-sum", lambda: gmrgp.GaussianMixture.from_params(
        [0.5, 0.6], np.zeros((2, 1)), np.ones((2, 1, 1))), V, "weights"),
    case("gmm-from_params-covariances-asymmetric", lambda: gmrgp.GaussianMixture.from_params(
        [1.0], np.zeros((1, 2)), [[[1.0, 0.5], [0.0, 1.0]]]), V, "covariances"),
    case("gmm-score-columns", lambda: gmm3().score_samples(np.zeros((4, 2))), V, "X"),
    # ------------------------------------------------------------------ GMR
    case("gmr-in_dims-fractional", lambda: gmrgp.GMR(gmm3(), in_dims=[0.5]), T, "in_dims"),
    case("gmr-in_dims-out-of-range", lambda: gmrgp.GMR(gmm3(), in_dims=[5]), V, "in_dims"),
    case("gmr-in_dims-repeated", lambda: gmrgp.GMR(gmm3(), in_dims=[0, 0]), V, "in_dims"),
    case("gmr-in_dims-all", lambda: gmrgp.GMR(gmm3(), in_dims=3), V, "in_dims"),
    case("gmr-gmm-type", lambda: gmrgp.GMR("gmm"), T, "gmm"),
    case("gmr-predict-nan", lambda: gmr().predict([[np.nan]]), V, "x"),
    case("gmr-predict-columns", lambda: gmr().predict(np.zeros((3, 2))), V, "x"),
    # ------------------------------------------------------------------ kernels
    case("kernel-lengthscale-negative", lambda: gmrgp.Matern52(-1.0), V, "lengthscale"),
    case("kernel-lengthscale-nan", lambda: gmrgp.RBF(np.nan), V, "lengthscale"),
    case("kernel-lengthscale-str", lambda: gmrgp.Matern32("a"), T, "lengthscale"),
    # ------------------------------------------------------------------ GMRGP
    case("gmrgp-gmr-type", lambda: gmrgp.GMRGP("gmr"), T, "gmr"),
    case("gmrgp-lengthscales-negative", lambda: gmrgp.GMRGP(gmr(), lengthscales=-1.0), V, "lengthscales"),
    case("gmrgp-noise-0", lambda: gmrgp.GMRGP(gmr(), noise_variance=0.0), V, "noise_variance"),
    case("gmrgp-kernels-unknown", lambda: gmrgp.GMRGP(gmr(), kernels="cosine"), V, "kernel"),
    case("gmrgp-kernels-count", lambda: gmrgp.GMRGP(gmr(), kernels=[gmrgp.RBF()]), V, "kernels"),
    case("gmrgp-condition-x_via-nan", lambda: gp().condition([[np.nan]], [[0.0, 1.0]]), V, "x_via"),
    case("gmrgp-condition-y_via-columns", lambda: gp().condition([[0.5]], [[0.0, 1.0, 2.0]]), V, "y_via"),
    case("gmrgp-condition-rows", lambda: gp().condition(XV, [[0.0, 1.0]]), V, "y_via"),
    case("gmrgp-condition-noise-negative", lambda: gp().condition(XV, YV, -1.0), V, "via_variance"),
    case("gmrgp-predict-columns", lambda: gp().predict(np.zeros((3, 2))), V, "x"),
    case("gmrgp-sample-0", lambda: gp().sample([[0.5]], n_samples=0), V, "n_samples"),
    case("gmrgp-fit-bounds", lambda: gp().fit(np.zeros((4, 1)), np.zeros((4, 2)), lengthscale_bounds=(0.0, 1.0)),
         V, "lengthscale_bounds"),
    case("gmrgp-duplicate-contradictory", lambda: gp().condition([[0.5], [0.5]], YV, 0.0), ILL, "via-point"),
    # ------------------------------------------------------------------ MOGP
    case("mogp-n_kernels-0", lambda: gmrgp.MOGP(0), V, "n_kernels"),
    case("mogp-rank-0", lambda: gmrgp.MOGP(1, rank=0), V, "rank"),
    case("mogp-mean-unknown", lambda: gmrgp.MOGP(1, mean="linear"), V, "mean"),
    case("mogp-noise-negative", lambda: gmrgp.MOGP(1, noise_variance=-1.0), V, "noise_variance"),
    case("mogp-W-shape", lambda: gmrgp.MOGP(1, W=np.zeros((2, 1, 1))), V, "W"),
    case("mogp-kappa-without-W", lambda: gmrgp.MOGP(1, kappa=[[1.0]]), V, "kappa"),
    case("mogp-pivots-issue-example", lambda: mogp().condition([[0.5], [0.5]], [[1, 2], [3, 4]], 0.0), ILL,
         "via-point"),
    # ------------------------------------------------------------------ ProMP
    case("promp-n_basis-1", lambda: gmrgp.ProMP(n_basis=1), V, "n_basis"),
    case("promp-n_basis-fractional", lambda: gmrgp.ProMP(n_basis=2.5), T, "n_basis"),
    case("promp-basis_std-0", lambda: gmrgp.ProMP(basis_std=0.0), V, "basis_std"),
    case("promp-reg-negative", lambda: gmrgp.ProMP(reg=-1.0), V, "reg"),
    case("promp-fit_demos-dt-0", lambda: gmrgp.ProMP().fit_demos(letter_b()[0], dt=0.0), V, "dt"),
    case("promp-fit_demos-dt-inf", lambda: gmrgp.ProMP().fit_demos(letter_b()[0], dt=np.inf), V, "dt"),
    case("promp-condition-x_via-columns", lambda: promp().condition(np.zeros((1, 2)), [[0.0, 1.0]]), V, "x_via"),
    # ------------------------------------------------------------------ KMP
    case("kmp-gmr-type", lambda: gmrgp.KMP("gmr", [[0.0], [1.0]]), T, "gmr"),
    case("kmp-lambda_mean-0", lambda: gmrgp.KMP(gmr(), [[0.0], [1.0]], lambda_mean=0.0), V, "lambda_mean"),
    case("kmp-lambda_cov-nan", lambda: gmrgp.KMP(gmr(), [[0.0], [1.0]], lambda_cov=np.nan), V, "lambda_cov"),
    case("kmp-x_ref-repeated", lambda: gmrgp.KMP(gmr(), [[0.0], [0.0]]), V, "x_ref"),
    case("kmp-replace_radius-negative", lambda: kmp().condition([[0.5]], [[0.0, 1.0]], replace_radius=-1.0), V,
         "replace_radius"),
    # ------------------------------------------------------------------ GMRViaPoints
    case("gmrvia-gmr-type", lambda: gmrgp.GMRViaPoints("gmr"), T, "gmr"),
    case("gmrvia-window-negative", lambda: gmrgp.GMRViaPoints(gmr(), window=-1.0), V, "window"),
    case("gmrvia-window-nan", lambda: gmrgp.GMRViaPoints(gmr(), window=np.nan), V, "window"),
    # ------------------------------------------------------------------ demos
    case("stack_demos-dt-inf", lambda: gmrgp.stack_demos([np.zeros((5, 2))], dt=np.inf), V, "dt"),
    case("stack_demos-dt-0", lambda: gmrgp.stack_demos([np.zeros((5, 2))], dt=0.0), V, "dt"),
    case("stack_demos-dt-str", lambda: gmrgp.stack_demos([np.zeros((5, 2))], dt="0.01"), T, "dt"),
    case("stack_demos-empty", lambda: gmrgp.stack_demos([]), V, "demos"),
    case("stack_demos-ragged", lambda: gmrgp.stack_demos(_ragged_demos()), V, "demos[1]"),
    case("resample_demos-ragged", lambda: gmrgp.resample_demos(_ragged_demos(), 20), V, "demos[1]"),
    case("resample_demos-n_points-1", lambda: gmrgp.resample_demos([np.zeros((5, 2))], 1), V, "n_points"),
    case("time_input-n_points-0", lambda: gmrgp.time_input(0), V, "n_points"),
    case("time_input-dt-negative", lambda: gmrgp.time_input(10, dt=-0.01), V, "dt"),
    case("make_letter_b-timing_std-negative", lambda: gmrgp.make_letter_b(2, 50, timing_std=-0.1), V,
         "timing_std"),
    case("make_letter_b-timing_std-nan", lambda: gmrgp.make_letter_b(2, 50, timing_std=np.nan), V,
         "timing_std"),
    case("make_letter_b-spatial_std-nan", lambda: gmrgp.make_letter_b(2, 50, spatial_std=np.nan), V,
         "spatial_std"),
    case("make_letter_b-n_demos-0", lambda: gmrgp.make_letter_b(0, 50), V, "n_demos"),
    # ------------------------------------------------------------------ alignment, model selection, reading
    case("dtw-window-negative", lambda: gmrgp.dtw(_demo(), _demo(), window=-1), V, "window"),
    case("dtw-window-fractional", lambda: gmrgp.dtw(_demo(), _demo(), window=2.5), T, "window"),
    case("dtw-backend-unknown", lambda: gmrgp.dtw(_demo(), _demo(), backend="fortran"), V, "backend"),
    case("dtw-columns", lambda: gmrgp.dtw(_demo(), np.zeros((5, 3))), V, "b"),
    case("align_demos-method-unknown", lambda: gmrgp.align_demos([_demo(), _demo()], method="warp"), V, "method"),
    case("align_demos-n_points-1", lambda: gmrgp.align_demos([_demo(), _demo()], "resample", n_points=1), V,
         "n_points"),
    case("select_n_components-criterion", lambda: gmrgp.select_n_components(_demo(40), criterion="mdl"), V,
         "criterion"),
    case("select_n_components-candidates-0", lambda: gmrgp.select_n_components(_demo(40), candidates=[0]), V,
         "candidates"),
    case("read_demos-missing", lambda: gmrgp.read_demos("/nonexistent-gmrgp/x.csv"), V, "path"),
    # ------------------------------------------------------------------ io
    case("save-model-type", lambda: gmrgp.save("not a model", "no-such-dir/never-written.npz"), T, "model"),
    # ------------------------------------------------------------------ control
    case("precision-cov-1e308", lambda: control.precision_from_covariance(1e308 * _constant_cov()), V, "cov"),
    case("precision-cov-indefinite", lambda: control.precision_from_covariance(
        np.tile(np.diag([1.0, -0.5]), (3, 1, 1))), V, "cov"),
    case("precision-scale-0", lambda: control.precision_from_covariance(_constant_cov(), scale=0.0), V, "scale"),
    case("precision-min_variance-negative", lambda: control.precision_from_covariance(
        _constant_cov(), min_variance=-1.0), V, "min_variance"),
    case("precision-max_precision-nan", lambda: control.precision_from_covariance(
        _constant_cov(), max_precision=np.nan), V, "max_precision"),
    case("precision-velocity_precision-negative", lambda: control.precision_from_covariance(
        _constant_cov(), velocity_precision=-1.0), V, "velocity_precision"),
    case("precision-order-0", lambda: control.precision_from_covariance(_constant_cov(), order=0), V, "order"),
    case("precision-order-fractional", lambda: control.precision_from_covariance(_constant_cov(), order=1.5), T,
         "order"),
    case("plan-cov-1e308", lambda: control.plan_from_mean_covariance(
        np.linspace(0, 0.3, 4), np.zeros((4, 2)), 1e308 * _constant_cov()), V, "cov"),
    case("plan-times-nonuniform", lambda: control.plan_from_mean_covariance(
        [0.0, 0.1, 0.3, 0.4], np.zeros((4, 2)), _constant_cov()), V, "times"),
    case("plan-terminal_weight-unknown", lambda: control.plan_from_mean_covariance(
        np.linspace(0, 0.3, 4), np.zeros((4, 2)), _constant_cov(), terminal_weight="keep"), V, "terminal_weight"),
    case("plan_from_posterior-type", lambda: control.plan_from_posterior(object(), np.linspace(0, 0.3, 4)), T,
         "posterior"),
    case("double_integrator-dim-0", lambda: control.DoubleIntegrator(0, 0.1), V, "dim"),
    case("double_integrator-dt-nan", lambda: control.DoubleIntegrator(2, np.nan), V, "dt"),
    case("linear_system-A-not-square", lambda: control.LinearSystem(np.zeros((2, 3)), np.zeros((2, 1))), V, "A"),
    case("lqr-system-type", lambda: control.TrackingLQR("system"), T, "system"),
    case("lqr-R-0", lambda: control.TrackingLQR(control.DoubleIntegrator(2, 0.1), 0.0), V, "R"),
    case("lqr-prepare-T-0", lambda: control.TrackingLQR(control.DoubleIntegrator(2, 0.1)).prepare(0), V, "T"),
    case("lqr-solve-x0-shape", lambda: control.TrackingLQR(control.DoubleIntegrator(2, 0.1)).solve(
        np.zeros(3), np.zeros((3, 4)), np.eye(4)), V, "x0"),
    # ------------------------------------------------------------------ robots
    case("ik-tol-negative", lambda: panda().inverse_kinematics(_reachable(), tol=-1.0), V, "tol"),
    case("ik-tol-nan", lambda: panda().inverse_kinematics(_reachable(), tol=np.nan), V, "tol"),
    case("ik-tol-str", lambda: panda().inverse_kinematics(_reachable(), tol="a"), T, "tol"),
    case("ik-rotation_tol-negative", lambda: panda().inverse_kinematics(_reachable(), rotation_tol=-1.0), V,
         "rotation_tol"),
    case("ik-damping-nan", lambda: panda().inverse_kinematics(_reachable(), damping=np.nan), V, "damping"),
    case("ik-damping-negative", lambda: panda().inverse_kinematics(_reachable(), damping=-1.0), V, "damping"),
    case("ik-max_iter-0", lambda: panda().inverse_kinematics(_reachable(), max_iter=0), V, "max_iter"),
    case("ik-max_iter-fractional", lambda: panda().inverse_kinematics(_reachable(), max_iter=2.5), T, "max_iter"),
    case("ik-restarts-negative", lambda: panda().inverse_kinematics(_reachable(), restarts=-1), V, "restarts"),
    case("ik-position-shape", lambda: panda().inverse_kinematics([0.5, 0.0]), V, "position"),
    case("osc-singularity_check_every-nan", lambda: _osc(singularity_check_every=np.nan), T,
         "singularity_check_every"),
    case("osc-singularity_check_every-0", lambda: _osc(singularity_check_every=0), V, "singularity_check_every"),
    case("osc-singularity_threshold-negative", lambda: _osc(singularity_threshold=-1.0), V,
         "singularity_threshold"),
    case("osc-orientation_stiffness-nan", lambda: _osc(orientation_stiffness=np.nan), V, "orientation_stiffness"),
    case("panda-peg_radius-too-large", lambda: __import__("robots").Panda(peg_radius=1.0), V, "peg_radius"),
    case("insertion_success-empty", lambda: scene().insertion_success(np.zeros((0, 3))), V, "tip_path"),
    case("insertion_success-min_depth-negative", lambda: scene().insertion_success(
        np.tile(_reachable(), (3, 1)), min_depth=-1.0), V, "min_depth"),
    case("min_clearance-empty", lambda: scene().min_clearance(np.zeros((0, 3))), V, "tip_path"),
    case("clearances-empty", lambda: scene().clearances(np.zeros((0, 3))), V, "tip_path"),
    case("simulate-panda-type", lambda: __import__("robots").simulate("panda", _hold_plan()), T, "panda"),
    case("simulate-plan-type", lambda: __import__("robots").simulate(panda(), "plan"), T, "plan"),
    case("simulate-sim_dt-0", lambda: __import__("robots").simulate(panda(), _hold_plan(), sim_dt=0.0), V,
         "sim_dt"),
    case("plan-hold-duration-negative", lambda: __import__("robots").CartesianPlan.hold(_reachable(), -1.0, 100.0),
         V, "duration"),
    case("box-size-negative", lambda: __import__("robots").Box([0, 0, 0], [-1.0, 1.0, 1.0]), V, "size"),
]


@pytest.mark.parametrize("call, exc, name", CASES)
def test_bad_input_raises_the_right_type_naming_the_argument(call, exc, name):
    with pytest.raises(Exception) as info:
        call()
    err = info.value
    assert isinstance(err, exc), f"expected {exc.__name__}, got {type(err).__name__}: {err}"
    if exc is ValueError:  # a wrong value is never reported as a wrong type, nor as a bare numerical failure
        assert not isinstance(err, TypeError)
    assert name in str(err), f"the message does not name {name!r}: {err}"


# ---------------------------------------------------------------------------------------------- via-points
def _prior_mean(prior, x):
    return prior.predict(np.atleast_2d(x).reshape(-1, 1))[0]


def _check_valid_posterior(post, grid):
    mean, cov = post.predict(grid)
    assert np.isfinite(mean).all() and np.isfinite(cov).all()
    scale = max(1.0, float(np.abs(cov).max()))
    assert np.allclose(cov, np.swapaxes(cov, 1, 2), atol=1e-10 * scale)
    assert np.linalg.eigvalsh(0.5 * (cov + np.swapaxes(cov, 1, 2))).min() >= -1e-9 * scale
    return mean, cov


GRID = np.linspace(0.05, 1.95, 39)[:, None]


@pytest.mark.parametrize("model", list(PRIORS))
def test_equal_exact_duplicate_via_points_merge(model):
    """Two exact via-points at the same input with the same value are one via-point: no error, same posterior."""
    prior = PRIORS[model]()
    y_a = _prior_mean(prior, 0.3)[0] + 0.2
    y_b = _prior_mean(prior, 1.1)[0] - 0.3
    single = prior.condition([[0.3], [1.1]], [y_a, y_b], 0.0)
    double = prior.condition([[0.3], [1.1], [1.1]], [y_a, y_b, y_b], 0.0)
    m1, c1 = _check_valid_posterior(single, GRID)
    m2, c2 = _check_valid_posterior(double, GRID)
    scale = max(1.0, float(np.abs(c1).max()))
    np.testing.assert_allclose(m2, m1, atol=1e-6 * max(1.0, float(np.abs(m1).max())))
    np.testing.assert_allclose(c2, c1, atol=1e-6 * scale)
    mean_at, _ = double.predict([[1.1]])
    np.testing.assert_allclose(mean_at[0], y_b, atol=1e-5 * max(1.0, float(np.abs(y_b).max())))


@pytest.mark.parametrize("model", ["GMRGP", "MOGP", "ProMP"])
def test_equal_noisy_duplicates_are_one_point_with_the_combined_noise(model):
    """Bayes: two observations y of the same f(x) with noises a, b are one observation with noise ab / (a + b)."""
    prior = PRIORS[model]()
    y = _prior_mean(prior, 0.7)[0] + 0.25
    a, b = 2e-2, 6e-2
    double = prior.condition([[0.7], [0.7]], [y, y], [a, b])
    single = prior.condition([[0.7]], [y], a * b / (a + b))
    m2, c2 = _check_valid_posterior(double, GRID)
    m1, c1 = _check_valid_posterior(single, GRID)
    np.testing.assert_allclose(m2, m1, atol=1e-8 * max(1.0, float(np.abs(m1).max())))
    np.testing.assert_allclose(c2, c1, atol=1e-8 * max(1.0, float(np.abs(c1).max())))


def _names_indices(message: str, *indices: int) -> bool:
    return all(re.search(rf"(?<![\w.]){i}(?![\w.])", message) for i in indices)


@pytest.mark.parametrize("model", list(PRIORS))
def test_contradictory_exact_duplicates_raise_naming_both_indices(model):
    """Same input, different values, zero noise: certain to be contradictory, detected without any Cholesky luck."""
    prior = PRIORS[model]()
    m = _prior_mean(prior, 0.7)[0]
    x_via = [[0.3], [0.7], [1.1], [0.7]]
    y_via = [_prior_mean(prior, 0.3)[0], m + 1.0, _prior_mean(prior, 1.1)[0], m - 1.0]
    with pytest.raises(gmrgp.IllConditionedError) as info:
        prior.condition(x_via, y_via, 0.0)
    msg = str(info.value)
    assert _names_indices(msg, 1, 3), f"the message does not name via-points 1 and 3: {msg}"
    assert "via_variance" in msg, f"the message gives no remedy: {msg}"


@pytest.mark.parametrize("model", ["GMRGP", "MOGP"])
def test_contradictory_duplicates_one_ulp_apart_raise(model):
    """'The same x' means within a relative tolerance: one ulp apart is the same input."""
    prior = PRIORS[model]()
    x1 = np.nextafter(0.7, 1.0)
    m = _prior_mean(prior, 0.7)[0]
    with pytest.raises(gmrgp.IllConditionedError) as info:
        prior.condition([[0.7], [x1]], [m + 1.0, m - 1.0], 0.0)
    assert _names_indices(str(info.value), 0, 1), str(info.value)


def test_the_failing_readme_case_raises_on_every_cpu(b_model):
    """The test that failed on an AVX-512 machine, with the real B model: exact contradictory points at t = 1."""
    _, _, _, b_gmr = b_model
    gp5 = gmrgp.GMRGP(b_gmr, lengthscales=5.0)
    with pytest.raises(gmrgp.IllConditionedError) as info:
        gp5.condition([[1.0], [1.0]], [[0.0, 0.0], [1.0, 1.0]], 0.0)
    assert _names_indices(str(info.value), 0, 1), str(info.value)


def test_contradictory_duplicate_across_two_condition_calls_raises():
    """The duplicate may arrive in a later condition call: the check covers all the via-points a model holds."""
    first = gp().condition([[0.7]], [[0.0, 0.0]], 0.0)
    with pytest.raises(gmrgp.IllConditionedError):
        first.condition([[0.7]], [[1.0, 1.0]], 0.0)


def test_mogp_checks_pivots_relative_to_the_diagonal():
    """Inputs 1e-9 apart under an RBF of lengthscale 0.5: the Schur complement is ~1e-17 of the diagonal, below
    rounding. With contradictory exact values the factorisation must refuse, not return a huge mean."""
    with pytest.raises(gmrgp.IllConditionedError):
        mogp().condition([[0.5], [0.5 + 1e-9]], [[1.0, 2.0], [3.0, 4.0]], 0.0)


def test_mogp_issue_example_never_returns_a_negative_variance():
    """MOGP.condition([[.5],[.5]], [[1,2],[3,4]], 0.0) gave a mean of -1 048 576 and a variance of -1.5e-9."""
    with pytest.raises(gmrgp.IllConditionedError) as info:
        mogp().condition([[0.5], [0.5]], [[1.0, 2.0], [3.0, 4.0]], 0.0)
    assert _names_indices(str(info.value), 0, 1), str(info.value)


# ---------------------------------------------------------------------------------------------- GMM and demos
def test_reg_zero_with_a_constant_column_is_caught_at_fit_time(tmp_path):
    """reg=0 on data with a constant column: fit raises or warns naming reg; if it fits, GMR works and it loads."""
    rng = np.random.default_rng(0)
    t = np.linspace(0, 1, 60)
    X = np.column_stack([t, np.sin(3 * t) + 0.01 * rng.standard_normal(60), np.full(60, 2.0)])
    gm = gmrgp.GaussianMixture(2, reg=0.0)
    import warnings

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            gm.fit(X)
        except ValueError as exc:
            assert "reg" in str(exc), str(exc)
            return
    assert any("reg" in str(w.message) for w in caught), "fit neither raised nor warned about reg"
    # it fitted (with a warning): everything downstream must still give answers, not raw LinAlgErrors
    model = gmrgp.GMR(gm, 1)
    mean, cov = model.predict(t[:, None])
    assert np.isfinite(mean).all() and np.isfinite(cov).all()
    path = _save_tmp(model, tmp_path)
    gmrgp.load(path)


@pytest.mark.parametrize("timing_std", [0.15, 0.3])
def test_make_letter_b_is_never_nan(timing_std):
    for seed in range(200):
        demos = gmrgp.make_letter_b(5, 200, random_state=seed, timing_std=timing_std)
        assert all(np.isfinite(d).all() for d in demos), f"NaN at random_state={seed}, timing_std={timing_std}"


def test_make_letter_b_issue_example_is_finite():
    demos = gmrgp.make_letter_b(5, 200, random_state=26, timing_std=0.15)
    assert all(np.isfinite(d).all() for d in demos)


def test_mogp_predict_memory_is_bounded_by_a_block():
    """MOGP.predict on many times works in blocks: peak memory does not grow with N (ratio of two runs)."""
    import tracemalloc

    x_via = np.linspace(0.1, 1.9, 8)[:, None]
    post = mogp().condition(x_via, np.column_stack([np.sin(3 * x_via[:, 0]), np.cos(3 * x_via[:, 0])]), 1e-3)

    def peak(n):
        x = np.linspace(0, 2, n)[:, None]
        tracemalloc.start()
        post.predict(x)
        _, top = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        return top - x.nbytes

    small, large = peak(20_000), peak(200_000)
    # the output is (N, D) + (N, D, D) floats, 6 * 8 bytes a point at D = 2 (twice, counting one transposed copy);
    # a dense cross-kernel K(x, x_v) adds V D² = 32 floats a point at V = 8
    per_point_out = 6 * 8
    assert large - small < 3 * per_point_out * (200_000 - 20_000), (small, large)


# ---------------------------------------------------------------------------------------------- control
@pytest.mark.slow  # compiles the LQR with the C compiler (a subprocess, ~2 s per shape) (JIT is the default)
def test_plan_from_a_noise_zero_posterior_works():
    """A via-point of noise 0 makes the posterior exact there; rounding of that zero covariance is not indefinite."""
    post = gp().condition([[0.0], [0.5], [1.0]], [[0.0, 1.0], [0.5, 0.5], [1.0, 0.0]], 0.0)
    plan = control.plan_from_posterior(post, np.linspace(0.0, 1.0, 51))
    assert np.isfinite(plan.gains).all() and np.isfinite(plan.states).all()


def test_precision_judges_definiteness_relative_to_the_trajectory():
    """An eigenvalue of -6e-17 in one matrix of a trajectory of scale 1e-2 is rounding of zero: clipped, no error."""
    cov = np.tile(1e-2 * np.eye(2), (5, 1, 1))
    cov[2] = np.diag([-6e-17, 1e-20])
    Q = control.precision_from_covariance(cov)
    assert np.isfinite(Q).all()
    assert np.linalg.eigvalsh(Q).min() >= 0.0
    assert np.linalg.eigvalsh(Q[2, :2, :2]).max() <= control.DEFAULT_MAX_PRECISION * (1 + 1e-12)


def test_huge_covariance_gives_no_nan_and_no_silent_warning():
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # an overflow warning instead of an error is the bug
        with pytest.raises(ValueError, match="cov"):
            control.precision_from_covariance(np.tile(1e308 * np.eye(3), (2, 1, 1)))


# ---------------------------------------------------------------------------------------------- load and save
def _conditioned_gp():
    return gp().condition(XV, YV, 1e-3)


def _parts(path):
    with np.load(path, allow_pickle=False) as f:
        return {k: f[k] for k in f.files}


def _rewrite(tmp_path, name, parts):
    path = tmp_path / name
    np.savez(path, **parts)
    return path


def _meta_edit(**changes):
    def edit(parts):
        meta = json.loads(str(parts["meta"]))
        meta.update(changes)
        parts["meta"] = np.array(json.dumps(meta))
        return parts

    return edit


def _set(key, value):
    def edit(parts):
        parts[key] = np.asarray(value)
        return parts

    return edit


def _drop(key):
    def edit(parts):
        del parts[key]
        return parts

    return edit


# fields that exist only in a GMRGP file; the others are edited in a GMR file
GP_FIELDS = {"kernel-spec-string", "kernel-spec-negative-lengthscale", "kernels-not-a-list",
             "noise_variance-negative", "y_via-columns"}

FILE_EDITS = [
    pytest.param(_set("meta", np.array("[1, 2]")), "meta", id="meta-json-list"),
    pytest.param(_set("meta", np.array('"gmrgp"')), "meta", id="meta-json-string"),
    pytest.param(_set("meta", np.array("{not json")), "meta", id="meta-not-json"),
    pytest.param(_set("meta", np.arange(3)), "meta", id="meta-not-a-string"),
    pytest.param(_meta_edit(kernels=["matern52", "matern52"]), "kernel", id="kernel-spec-string"),
    pytest.param(_meta_edit(kernels=[{"type": "matern52", "lengthscale": -1.0}] * 2), "lengthscale",
                 id="kernel-spec-negative-lengthscale"),
    pytest.param(_meta_edit(kernels="matern52"), "kernels", id="kernels-not-a-list"),
    pytest.param(_meta_edit(reg=-1.0), "reg", id="reg-negative"),
    pytest.param(_meta_edit(reg=float("nan")), "reg", id="reg-nan"),
    pytest.param(_meta_edit(reg="a"), "reg", id="reg-string"),
    pytest.param(_meta_edit(version=2), "version", id="future-version"),
    pytest.param(_meta_edit(version="1"), "version", id="version-string"),
    pytest.param(_meta_edit(kind="Foo"), "kind", id="unknown-kind"),
    pytest.param(_meta_edit(format="other"), "format", id="foreign-format"),
    pytest.param(_set("in_dims", np.array([0.5])), "in_dims", id="in_dims-fractional"),
    pytest.param(_set("in_dims", np.array([7])), "in_dims", id="in_dims-out-of-range"),
    pytest.param(_drop("weights"), "weights", id="weights-missing"),
    pytest.param(_set("weights", np.array([0.5, np.nan])), "weights", id="weights-nan"),
    pytest.param(_set("noise_variance", np.array([-1.0, 1e-3])), "noise_variance", id="noise_variance-negative"),
    pytest.param(_set("y_via", np.zeros((2, 3))), "y_via", id="y_via-columns"),
]


@pytest.mark.parametrize("edit, name", FILE_EDITS)
def test_load_validates_every_field(tmp_path, request, edit, name):
    needs_gp = request.node.callspec.id in GP_FIELDS
    path = _save_tmp(_conditioned_gp() if needs_gp else gmr(), tmp_path)
    bad = _rewrite(tmp_path, "bad.npz", edit(_parts(path)))
    with pytest.raises(gmrgp.ModelFileError) as info:
        gmrgp.load(bad)
    assert name in str(info.value), f"the message does not name {name!r}: {info.value}"


def test_load_rejects_a_npy_file(tmp_path):
    path = tmp_path / "weights.npy"
    np.save(path, np.zeros(3))
    with pytest.raises(gmrgp.ModelFileError) as info:
        gmrgp.load(path)
    assert "weights.npy" in str(info.value)


def test_load_rejects_a_text_file(tmp_path):
    path = tmp_path / "notes.npz"
    path.write_text("hello")
    with pytest.raises(gmrgp.ModelFileError, match="notes.npz"):
        gmrgp.load(path)


def test_load_rejects_a_truncated_file(tmp_path):
    path = _save_tmp(gmr(), tmp_path)
    data = path.read_bytes()
    for cut in (len(data) // 3, len(data) // 2, len(data) - 10):
        short = tmp_path / f"short{cut}.npz"
        short.write_bytes(data[:cut])
        with pytest.raises(gmrgp.ModelFileError, match=f"short{cut}.npz"):
            gmrgp.load(short)


def test_load_rejects_a_pickled_object_array(tmp_path):
    path = _save_tmp(gmr(), tmp_path)
    parts = _parts(path)
    parts["weights"] = np.array([0.5, 0.5], dtype=object)
    bad = tmp_path / "pickled.npz"
    np.savez(bad, **parts)
    with pytest.raises(gmrgp.ModelFileError) as info:
        gmrgp.load(bad)
    assert "pickled.npz" in str(info.value) or "weights" in str(info.value)


@pytest.mark.parametrize("which", ["GaussianMixture", "GMR", "GMRGP-prior", "GMRGP-conditioned"])
def test_save_load_round_trip_is_the_identity(tmp_path, which):
    model = {"GaussianMixture": gmm3, "GMR": gmr, "GMRGP-prior": gp, "GMRGP-conditioned": _conditioned_gp}[which]()
    back = gmrgp.load(_save_tmp(model, tmp_path))
    if which == "GaussianMixture":
        z = gmm3().sample(20, random_state=0)
        np.testing.assert_array_equal(back.score_samples(z), model.score_samples(z))
    else:
        for a, b in zip(back.predict(GRID), model.predict(GRID)):
            np.testing.assert_array_equal(a, b)


# a save that fills the disk (a real write failure, in a child process): tests/test_io.py


def test_a_save_that_fails_before_the_replace_keeps_the_previous_file(tmp_path, monkeypatch):
    """The new file is written beside the old one and swapped in by os.replace: if the swap never happens, the old
    file is untouched."""
    path = _save_tmp(gmm3(), tmp_path)
    before = path.read_bytes()

    def refuse(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", refuse)
    with pytest.raises(OSError):
        gmrgp.save(gmr(), path)
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert isinstance(gmrgp.load(path), gmrgp.GaussianMixture)


def test_a_writer_that_raises_mid_write_keeps_the_previous_file(tmp_path, monkeypatch):
    path = _save_tmp(gmm3(), tmp_path)
    before = path.read_bytes()
    calls = []

    def half_then_fail(file, *args, **kwargs):
        calls.append(file)
        if hasattr(file, "write"):
            file.write(before[: len(before) // 2])
        else:
            Path(file).write_bytes(before[: len(before) // 2])
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(np, "savez", half_then_fail)
    monkeypatch.setattr(np, "savez_compressed", half_then_fail)
    try:
        gmrgp.save(gmr(), path)
    except OSError:
        pass
    monkeypatch.undo()
    if not calls:
        pytest.skip("save does not write through numpy.savez (the disk-full test of test_io.py covers it)")
    assert path.read_bytes() == before
    assert isinstance(gmrgp.load(path), gmrgp.GaussianMixture)


# ---------------------------------------------------------------------------------------------- command lines
CLI_CASES = [
    ("peg_in_hole", ["--seeds", "0"], "seeds"),
    ("peg_in_hole", ["--seeds", "-3"], "seeds"),
    ("peg_in_hole", ["--workers", "0"], "workers"),
    ("peg_in_hole", ["--out", UNWRITABLE], "out"),
    ("compliance_vs_precision", ["--scales", "-1"], "scales"),
    ("compliance_vs_precision", ["--scales", "nan"], "scales"),
    ("compliance_vs_precision", ["--via-noise", "-1"], "via-noise"),
    ("compliance_vs_precision", ["--out", UNWRITABLE], "out"),
    ("compare_methods", ["--repeat", "0"], "repeat"),
    ("compare_methods", ["--json", UNWRITABLE + ".json"], "json"),
    ("compare_methods", ["--out", UNWRITABLE], "out"),
    ("figures", ["all", "--out", UNWRITABLE], "out"),
    ("bench_gmrgp", ["--repeat", "0"], "repeat"),
    ("bench_gmrgp", ["--json", UNWRITABLE + ".json"], "json"),
    ("bench_gmrgp", ["--json", "."], "json"),  # a directory is not a writable file
    ("compare_methods", ["--json", "."], "json"),
    ("bench_control", ["--repeat", "0"], "repeat"),
    ("bench_control", ["--horizon", "0"], "horizon"),
    ("bench_control", ["--json", UNWRITABLE + ".json"], "json"),
    ("bench_robots", ["--repeats", "0"], "repeats"),
    ("bench_robots", ["--duration", "-1"], "duration"),
    ("bench_robots", ["--json", UNWRITABLE + ".json"], "json"),
    ("bench_statespace", ["--repeat", "0"], "repeat"),
    ("bench_statespace", ["--sizes", "10"], "sizes"),
    ("bench_statespace", ["--json", UNWRITABLE + ".json"], "json"),
    ("bench_statespace", ["--replot", "missing.json", "--figure", "x.png"], "replot"),
    ("bench_gmrgp", ["--data", "missing.mat"], "data"),
]


HANG_GUARD_S = 300.0  # only against a hang: a script that did the work instead would exit 0 and fail the test


def _run_script(script: str, args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    """Run an example script in its own process group; if it hangs, the whole group (workers too) is killed."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), str(EXAMPLES)]), "MPLBACKEND": "Agg"}
    cmd = [sys.executable, str(EXAMPLES / f"{script}.py"), *args]
    proc = subprocess.Popen(cmd, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            start_new_session=True)
    try:
        stdout, stderr = proc.communicate(timeout=HANG_GUARD_S)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        pytest.fail(f"{script} {' '.join(args)} was still running after {HANG_GUARD_S:.0f} s")
    return subprocess.CompletedProcess(cmd, proc.returncode, stdout, stderr)


@functools.cache
def _usage(script: str) -> list[str]:
    """The script's usage lines, as its ``--help`` prints them (up to the first blank line)."""
    out = _run_script(script, ["--help"], REPO)
    assert out.returncode == 0, out.stderr
    return out.stdout.split("\n\n", 1)[0].strip().splitlines()


@pytest.mark.slow  # runs each example script as a subprocess
@pytest.mark.parametrize("script, args, name", [pytest.param(*c, id=f"{c[0]}-{'-'.join(c[1])}") for c in CLI_CASES])
def test_script_rejects_bad_argument_before_any_work_with_one_line(tmp_path, script, args, name):
    if UNWRITABLE in " ".join(args) and not Path("/proc/self").exists():
        pytest.skip("needs /proc for a path that cannot be created")
    out = _run_script(script, args, tmp_path)
    assert "Traceback" not in out.stderr, out.stderr
    assert out.returncode == 2, f"exit status {out.returncode}; stderr: {out.stderr[-2000:]}"
    *usage, error = out.stderr.strip().splitlines()
    # before any work: the usage and one error line, nothing else (no result, progress bar, warning or file)
    assert usage == _usage(script), out.stderr
    assert "error" in error.lower() and out.stdout == "", out.stdout + out.stderr
    variants = {name, name.replace("-", "_"), name.replace("_", "-")}
    assert any(v in error for v in variants), f"the error line does not name {name!r}: {error}"
    assert sorted(p.name for p in tmp_path.iterdir()) == [], "a rejected run wrote files"

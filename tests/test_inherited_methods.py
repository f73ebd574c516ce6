"""Every public method and property of every model class of gmrgp.__all__ works, in every state of normal use.

The classes are discovered (every class of ``gmrgp.__all__`` with ``fit``, ``predict`` or ``condition``), and so are
their members: a new class, or a member a class inherits (from ``ViaPointModel``, ``GPConditioning``, ...), fails
here until this file says how to call it. Each model is used as a user would in turn: predict, then condition,
predict the posterior, condition it again, measure the via-point residuals, move a via-point. No attribute an
object stores may shadow a method or a read-only property of its class (the 0.1 ``PoseGMRGP`` stored ``_plan``,
its kernel plan, over ``ViaPointModel._plan``, so a model that had predicted could not be conditioned).
"""

from __future__ import annotations

import inspect
import warnings

import numpy as np
import pytest
from _round2 import euclidean, frames, pose, quiet, rotation_z

import gmrgp
from gmrgp import manifolds as M


def _model_classes() -> list[type]:
    out = []
    for name in gmrgp.__all__:
        obj = getattr(gmrgp, name)
        if inspect.isclass(obj) and not issubclass(obj, BaseException) and any(
                hasattr(obj, m) for m in ("fit", "predict", "condition")):
            out.append(obj)
    return out


MODEL_CLASSES = _model_classes()


def _members(cls: type) -> list[str]:
    return sorted(n for n in dir(cls) if not n.startswith("_"))


# ------------------------------------------------------------------------------------------- the states of use
def _via_states(prior, c, condition=None):
    """prior (after a predict), posterior (after a predict), a posterior conditioned again."""
    condition = condition or (lambda m, x, y: m.condition(x, y))
    prior.predict(c.xs)
    post = condition(prior, c.x_via, c.y_via)
    post.predict(c.xs)
    again = condition(post, c.x_more, c.y_more)
    return [prior, post, again]


@quiet
def _states(cls: type) -> list:
    e, p, f = euclidean(), pose(), frames()
    name = cls.__name__
    if name == "GaussianMixture":
        return [e.gmm]
    if name == "GMR":
        return [e.gmr]
    if name == "GMRGP":
        return _via_states(gmrgp.GMRGP(e.gmr).fit(e.x, e.y, max_iter=3), e)
    if name == "MOGP":
        return _via_states(gmrgp.MOGP(random_state=0).fit(e.x, e.y, max_iter=3), e)
    if name == "KMP":
        return _via_states(gmrgp.KMP(e.gmr, np.linspace(0, 1, 20)[:, None]), e)
    if name == "GMRViaPoints":
        return _via_states(gmrgp.GMRViaPoints(e.gmr, window=0.02), e)
    if name == "ProMP":
        return _via_states(gmrgp.ProMP(n_basis=8).fit(e.x, e.y), e)
    if name == "PoseGMM":
        return [p.gmm]
    if name == "PoseGMR":
        return [p.gmr]
    if name == "PoseGMRGP":
        return _via_states(gmrgp.PoseGMRGP(p.gmr, lengthscales=0.3, noise_variance=[1e-4, 1e-3],
                                           isotropic_noise=True), p)
    if name == "PoseChart":
        return [gmrgp.PoseChart.around(p.gmr, p.xs)]
    if name == "TaskParameterizedGMM":
        return [f.tpgmm]
    if name == "TaskParameterizedGMRGP":
        return [f.tpgp]
    if name == "TaskParameterizedPoseGMR":
        return [f.tppose]
    if name == "TaskParameterizedPoseGMM":
        return [f.tppose_gmm]
    if name == "TaskParameterizedPoseGMRGP":
        return [f.tppose_gp]
    if name == "Transformed":
        gp = gmrgp.GMRGP(e.gmr, lengthscales=0.1, noise_variance=1e-3)
        wrapped = gmrgp.Transformed(gp, rotation_z(0.3)[:2, :2], [0.1, -0.2])
        return _via_states(wrapped, e)
    raise AssertionError(f"{name} is a model class of gmrgp.__all__ without states here: add it to _states")


# ------------------------------------------------------------------------------------------- how to call each member
def _cov_ok(out, n):
    mean, cov = out
    assert mean.shape[0] == n and np.isfinite(mean).all() and np.isfinite(cov).all()


CALLS = {  # member name -> call(model, data): the generic signature; _CLASS_CALLS override per class
    "predict": lambda m, c: _cov_ok(m.predict(c.xs), len(c.xs)),
    "condition": lambda m, c: m.condition(c.x_more + 0.05, c.y_more),
    "sample": lambda m, c: m.sample(c.xs, 2, random_state=0),
    "via_residuals": lambda m, c: _residuals_hold(m),
    "replace_via_point": lambda m, c: m.replace_via_point(0, c.x_more + 0.1, c.y_more),
    "log_marginal_likelihood": lambda m, c: np.isfinite(m.log_marginal_likelihood(c.x, c.y)) or _fail(),
    "fit": lambda m, c: None,  # fitted in _states (fit returns the model: checked there)
    "check_fitted": lambda m, c: m.check_fitted(),
}


def _refused(exc, message, fn, *args):
    """A documented refusal (the class has no such use): the named error, never a crash."""
    with pytest.raises(exc, match=message):
        fn(*args)


def _fail():
    raise AssertionError("not finite")


def _residuals_hold(m):
    if m.x_via_ is None if hasattr(m, "x_via_") else m.model.x_via_ is None:
        with pytest.raises(ValueError, match="holds no via-points"):
            m.via_residuals()
        return
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", gmrgp.ViaPointMissWarning)
        r = m.via_residuals()
    held = m if hasattr(m, "x_via_") else m.model
    assert r.residual.shape == held.y_via_.shape and np.isfinite(r.ratio).all()


def _e():
    return euclidean()


def _p():
    return pose()


def _f():
    return frames()


_CLASS_CALLS = {
    ("GaussianMixture", "bic"): lambda m, c: m.bic(_e().z),
    ("GaussianMixture", "from_params"): lambda m, c: type(m).from_params(m.weights_, m.means_, m.covariances_),
    ("GaussianMixture", "n_parameters"): lambda m, c: m.n_parameters(),
    ("GaussianMixture", "predict_proba"): lambda m, c: m.predict_proba(_e().z),
    ("GaussianMixture", "sample"): lambda m, c: m.sample(5, random_state=0),
    ("GaussianMixture", "score"): lambda m, c: m.score(_e().z),
    ("GaussianMixture", "score_samples"): lambda m, c: m.score_samples(_e().z),
    ("GMR", "component_means"): lambda m, c: m.component_means(c.xs),
    ("GMR", "log_responsibilities"): lambda m, c: m.log_responsibilities(c.xs),
    ("GMR", "mean_terms"): lambda m, c: m.mean_terms(c.xs),
    ("GMR", "point_terms"): lambda m, c: m.point_terms(0.5),
    ("GMR", "predict_mean"): lambda m, c: m.predict_mean(c.xs),
    ("GMR", "responsibilities"): lambda m, c: m.responsibilities(c.xs),
    ("KMP", "sample"): lambda m, c: _refused(TypeError, "marginal distributions only", m.sample, c.xs),
    ("GMRViaPoints", "sample"): lambda m, c: m.sample(c.xs, 2, random_state=0) if m._joint else _refused(
        TypeError, "marginal distributions only", m.sample, c.xs),
    ("ProMP", "basis"): lambda m, c: m.basis(c.xs),
    ("ProMP", "fit_demos"): lambda m, c: gmrgp.ProMP(n_basis=8).fit_demos(_e().demos, dt=0.025),
    ("ProMP", "replace_via_point"): None,
    ("PoseGMM", "from_params"): lambda m, c: type(m).from_params(m.mixture_, m.orientations_),
    ("PoseGMR", "terms"): lambda m, c: m.terms(c.xs),
    ("PoseGMR", "prior_terms"): lambda m, c: m.prior_terms(c.xs),
    ("PoseGMRGP", "condition_residuals"): lambda m, c: m.condition_residuals(c.x_more, np.zeros((1, 6)),
                                                                               1e-4 * np.eye(6)[None]),
    ("PoseGMRGP", "fit"): lambda m, c: quiet(lambda: gmrgp.PoseGMRGP(_p().gmr).fit(_p().x, _p().y, max_iter=2))()
    if m.x_via_ is None else _refused(ValueError, "fit the prior", m.fit, _p().x, _p().y),
    ("PoseGMRGP", "residuals"): lambda m, c: m.residuals(c.xs, m.predict(c.xs)[0]),
    ("PoseGMRGP", "log_marginal_likelihood"): lambda m, c: m.log_marginal_likelihood(_p().x, _p().y),
    ("PoseChart", "around"): lambda m, c: type(m).around(_p().gmr, c.xs),
    ("PoseChart", "to_pose"): lambda m, c: m.to_pose(m.predict(c.xs)[0]),
    ("TaskParameterizedGMM", "frame_mixture"): lambda m, c: m.frame_mixture(1),
    ("TaskParameterizedGMM", "from_params"): lambda m, c: type(m).from_params(m.weights_, m.means_,
                                                                             m.covariances_),
    ("TaskParameterizedGMM", "gmr_at"): lambda m, c: m.gmr_at(_f().frames[0]),
    ("TaskParameterizedGMM", "mixture_at"): lambda m, c: m.mixture_at(_f().frames[0]),
    ("TaskParameterizedGMM", "objective"): lambda m, c: m.objective(_f().x, _f().y, _f().frames),
    ("TaskParameterizedGMRGP", "at_frames"): lambda m, c: m.at_frames(_f().frames[0]),
    ("TaskParameterizedGMRGP", "condition"): lambda m, c: m.condition(c.x_via, c.y_via, frames=_f().frames[0]),
    ("TaskParameterizedGMRGP", "frame_gp"): lambda m, c: m.frame_gp(0),
    ("TaskParameterizedGMRGP", "from_params"): lambda m, c: type(m).from_params(m.tpgmm, m.kernels_,
                                                                               m.noise_variance_),
    ("TaskParameterizedGMRGP", "log_marginal_likelihood"): lambda m, c: m.log_marginal_likelihood(
        _f().x, _f().y, _f().frames),
    ("TaskParameterizedGMRGP", "noise_at"): lambda m, c: m.noise_at(_f().frames[0]),
    ("TaskParameterizedGMRGP", "predict"): lambda m, c: _cov_ok(m.predict(c.xs, _f().frames[0]), len(c.xs)),
    ("TaskParameterizedGMRGP", "sample"): lambda m, c: m.sample(c.xs, 2, random_state=0, frames=_f().frames[0]),
    ("TaskParameterizedPoseGMR", "frame_predictions"): lambda m, c: m.frame_predictions(c.xs, _f().pose_frames[0]),
    ("TaskParameterizedPoseGMR", "predict"): lambda m, c: _cov_ok(m.predict(c.xs, _f().pose_frames[0]), len(c.xs)),
    ("TaskParameterizedPoseGMM", "frame_mixture"): lambda m, c: m.frame_mixture(1),
    ("TaskParameterizedPoseGMM", "gmr_at"): lambda m, c: _cov_ok(m.gmr_at(_f().pose_frames[0]).predict(c.xs),
                                                               len(c.xs)),
    ("TaskParameterizedPoseGMM", "mixture_at"): lambda m, c: m.mixture_at(_f().pose_frames[0]),
    ("TaskParameterizedPoseGMM", "objective"): lambda m, c: np.isfinite(m.objective(
        _f().pose_rows[:, :1], _f().pose_rows[:, 1:], _f().pose_frames)) or _fail(),
    ("TaskParameterizedPoseGMRGP", "at_frames"): lambda m, c: m.at_frames(_f().pose_frames[0]),
    ("TaskParameterizedPoseGMRGP", "condition"): lambda m, c: _cov_ok(m.condition(
        c.x_via, c.pose_y_via, frames=_f().pose_frames[0]).predict(c.xs), len(c.xs)),
    ("TaskParameterizedPoseGMRGP", "frame_gp"): lambda m, c: m.frame_gp(0),
    ("TaskParameterizedPoseGMRGP", "log_marginal_likelihood"): lambda m, c: np.isfinite(m.log_marginal_likelihood(
        _f().pose_rows[:, :1], _f().pose_rows[:, 1:], _f().pose_frames)) or _fail(),
    ("TaskParameterizedPoseGMRGP", "noise_at"): lambda m, c: m.noise_at(_f().pose_frames[0]),
    ("TaskParameterizedPoseGMRGP", "predict"): lambda m, c: _cov_ok(m.predict(c.xs, _f().pose_frames[0]),
                                                                   len(c.xs)),
}

_DATA = {"GaussianMixture": euclidean, "GMR": euclidean, "GMRGP": euclidean, "MOGP": euclidean, "KMP": euclidean,
         "GMRViaPoints": euclidean, "ProMP": euclidean, "Transformed": euclidean, "PoseGMM": pose, "PoseGMR": pose,
         "PoseGMRGP": pose, "PoseChart": pose, "TaskParameterizedGMM": frames, "TaskParameterizedGMRGP": frames,
         "TaskParameterizedPoseGMR": frames, "TaskParameterizedPoseGMM": frames, "TaskParameterizedPoseGMRGP": frames}


def _call(cls: type, name: str):
    key = (cls.__name__, name)
    if key in _CLASS_CALLS:
        return _CLASS_CALLS[key]
    if name in CALLS:
        return CALLS[name]
    raise AssertionError(f"{cls.__name__}.{name} is public but this test does not know how to call it: add it to "
                         "CALLS or _CLASS_CALLS")


def _shadowed(obj) -> list[str]:
    """Instance attributes that hide a method, class/static method or read-only property of the object's class."""
    out = []
    for attr in vars(obj):
        for klass in type(obj).__mro__:
            member = vars(klass).get(attr)
            if member is None:
                continue
            if inspect.isfunction(member) or isinstance(member, (classmethod, staticmethod)) or (
                    isinstance(member, property) and member.fset is None):
                out.append(f"{type(obj).__name__}.{attr} (hides {klass.__name__}.{attr})")
            break
    return out


@pytest.mark.parametrize("cls", MODEL_CLASSES, ids=lambda c: c.__name__)
def test_every_public_member_works_in_every_state_of_use(cls):
    data = _DATA.get(cls.__name__)
    assert data is not None, f"{cls.__name__}: add its data to _DATA"
    c = data()
    states = _states(cls)
    for i, model in enumerate(states):
        assert isinstance(model, cls)
        for name in _members(cls):
            member = inspect.getattr_static(cls, name)
            if isinstance(member, property) or not callable(getattr(cls, name)):
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", DeprecationWarning)  # renamed attributes, for one release
                    getattr(model, name)
                continue
            call = _call(cls, name)
            if call is None:  # the class has no such use (documented: e.g. ProMP moves no via-point)
                continue
            if name == "replace_via_point" and getattr(model, "x_via_", None) is None:
                with pytest.raises(ValueError, match="index"):
                    call(model, c)
                continue
            try:
                call(model, c)
            except Exception as exc:  # name the state and the member: the point of this test
                raise AssertionError(f"{cls.__name__}.{name} failed in state {i} ({model!r}): "
                                     f"{type(exc).__name__}: {exc}") from exc
        assert not _shadowed(model), _shadowed(model)


def test_a_pose_model_that_predicted_conditions_as_one_that_did_not():
    """The 0.1 crash (TypeError: 'tuple' object is not callable): the same posterior either way, to rounding."""
    p = pose()
    fresh = gmrgp.PoseGMRGP(p.gmr, lengthscales=0.3, noise_variance=[1e-4, 1e-3], isotropic_noise=True)
    used = gmrgp.PoseGMRGP(p.gmr, lengthscales=0.3, noise_variance=[1e-4, 1e-3], isotropic_noise=True)
    used.predict(p.xs)
    a, b = fresh.condition(p.x_via, p.y_via).predict(p.xs), used.condition(p.x_via, p.y_via).predict(p.xs)
    np.testing.assert_allclose(a[0], b[0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(a[1], b[1], rtol=0, atol=1e-12)
    moved = used.condition(p.x_via, p.y_via).replace_via_point(0, p.x_more, p.y_more)
    direct = fresh.condition(np.vstack([p.x_via[1:], p.x_more]), np.vstack([p.y_via[1:], p.y_more]))
    np.testing.assert_allclose(moved.predict(p.xs)[0], direct.predict(p.xs)[0], rtol=0, atol=1e-9)


def test_pose_via_residuals_are_the_misses_of_the_predicted_pose():
    """With a loose via-pose the position residual is exactly the via position minus the predicted position (an
    independent computation); with a tight one the predicted pose reaches the via-pose and the residual vanishes."""
    p = pose()
    gp = gmrgp.PoseGMRGP(p.gmr, lengthscales=0.3, noise_variance=[1e-4, 1e-3], isotropic_noise=True)
    loose = gp.condition(p.x_via, p.y_via, 1e-2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", gmrgp.ViaPointMissWarning)
        r = loose.via_residuals()
    mean, _ = loose.predict(p.x_via)
    np.testing.assert_allclose(r.residual[:, :3], p.y_via[:, :3] - mean[:, :3], rtol=0, atol=1e-12)
    assert np.abs(r.residual).max() > 1e-3  # the loose via-pose is missed visibly
    tight = gp.condition(p.x_via, p.y_via, 1e-12)
    rt = tight.via_residuals()
    mean, _ = tight.predict(p.x_via)
    assert np.abs(rt.residual).max() < 1e-3 * np.abs(r.residual).max() and not rt.missed.size
    assert M.geodesic_angle(mean[:, 3:], p.y_via[:, 3:]).max() < 1e-3 * np.abs(r.residual[:, 3:]).max()
    assert np.abs(mean[:, :3] - p.y_via[:, :3]).max() < 1e-3 * np.abs(r.residual[:, :3]).max()

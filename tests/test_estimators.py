"""Rules every estimator of gmrgp follows, checked on every one found by discovery: each exported class with ``fit``
or ``predict`` in the ``__all__`` of a public module."""

from __future__ import annotations

import importlib
import inspect
import pkgutil
import warnings

import numpy as np
import pytest

import gmrgp


def discovered() -> dict[str, type]:
    """Every estimator class exported by a public module of gmrgp (no ``_`` in its path), by qualified name."""
    found = {}
    for info in pkgutil.walk_packages(gmrgp.__path__, "gmrgp."):
        if any(part.startswith("_") for part in info.name.split(".")):
            continue
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            module = importlib.import_module(info.name)
        for name in getattr(module, "__all__", []):
            obj = getattr(module, name)
            estimator = callable(getattr(obj, "fit", None)) or callable(getattr(obj, "predict", None))
            if inspect.isclass(obj) and estimator:
                found[f"{obj.__module__}.{obj.__qualname__}"] = obj
    return found


@pytest.fixture(scope="module")
def arguments() -> dict[type, dict]:
    """Non-default arguments for every estimator (a new estimator without an entry fails the test below)."""
    x, y = gmrgp.stack_demos(gmrgp.make_letter_b(3, 40, random_state=0))
    gmm = gmrgp.GaussianMixture(2, max_iter=300).fit(np.hstack([x, y]), n_demos=3)
    gmr = gmrgp.GMR(gmm, [0])
    rng = np.random.default_rng(0)
    t = np.tile(np.linspace(0.0, 1.0, 20), 3)
    angles = 0.5 * t[:, None] + 0.05 * rng.standard_normal((60, 3))
    q = np.column_stack([np.cos(np.linalg.norm(angles, axis=1) / 2), np.sin(angles / 2)])
    poses = np.column_stack([t, np.cos(t), np.sin(t), t]) + 0.01 * rng.standard_normal((60, 4))
    pose_gmm = gmrgp.PoseGMM(2).fit(np.column_stack([t, poses[:, 1:], q / np.linalg.norm(q, axis=1)[:, None]]),
                                    n_demos=3)
    pose_gmr = gmrgp.PoseGMR(pose_gmm)
    frames = [gmrgp.TaskFrames(np.eye(2)[None], np.zeros((1, 2)))] * 3
    tpgmm = gmrgp.TaskParameterizedGMM(2).fit(x, y, frames)
    pose_frames = [gmrgp.PoseTaskFrames(np.eye(3)[None], np.zeros((1, 3)), [[1.0, 0.0, 0.0, 0.0]])] * 3
    tp_pose = gmrgp.TaskParameterizedPoseGMM(2).fit(
        t[:, None], np.column_stack([poses[:, 1:], q / np.linalg.norm(q, axis=1)[:, None]]), pose_frames)
    pose_eval = gmrgp.pose_eval
    return {
        gmrgp.GaussianMixture: dict(n_components=3, init="kmeans", reg=1e-7, tol=1e-4, max_iter=50, min_iter=2,
                                    random_state=5),
        gmrgp.GMR: dict(gmm=gmm, in_dims=1),
        gmrgp.GMRGP: dict(gmr=gmr, lengthscales=[0.2, 0.3], noise_variance=1e-3, kernels="matern32"),
        gmrgp.MOGP: dict(n_kernels=2, kernel="rbf", rank=1, mean="constant", lengthscales=0.4, noise_variance=0.1,
                         W=np.ones((2, 2, 1)), kappa=None, mean_value=[0.1, 0.2], random_state=3),
        gmrgp.ProMP: dict(n_basis=7, basis_std=0.2, reg=1e-5),
        gmrgp.KMP: dict(gmr=gmr, x_ref=np.linspace(0, 0.4, 9)[:, None], lambda_mean=0.5, lambda_cov=30.0,
                        kernel="rbf", lengthscale=0.2),
        gmrgp.GMRViaPoints: dict(gmr=gmr, window=0.05),
        gmrgp.PoseGMM: dict(n_components=3, n_inputs=1, orientation=np.True_, reg=1e-5, tol=1e-4, max_iter=40,
                            min_iter=2),
        gmrgp.PoseGMR: dict(gmm=pose_gmm, max_iter=12, tol=1e-10),
        gmrgp.PoseGMRGP: dict(gmr=pose_gmr, lengthscales=0.3, noise_variance=[1e-4, 1e-3], kernels="rbf",
                              isotropic_noise=np.True_, block_diagonal=np.True_),
        gmrgp.PoseChart: dict(model=pose_gmr, base=[0.0, 1.0, 0.0, 0.0], n_euclidean=3),
        gmrgp.TaskParameterizedGMM: dict(n_components=3, n_inputs=1, init="kmeans", reg=1e-7, tol=1e-4, max_iter=50,
                                         min_iter=2, random_state=5),
        gmrgp.TaskParameterizedGMRGP: dict(tpgmm=tpgmm, lengthscales=[0.1] * 2, noise_variance=1e-3,
                                           kernels="matern32"),
        gmrgp.TaskParameterizedPoseGMR: dict(n_components=4, n_inputs=1, reg=1e-6, tol=1e-4, max_iter=30, min_iter=3),
        gmrgp.TaskParameterizedPoseGMM: dict(n_components=3, n_inputs=1, reg=1e-6, tol=1e-4, max_iter=30, min_iter=3,
                                             block_diagonal=np.False_),
        gmrgp.TaskParameterizedPoseGMRGP: dict(tpgmm=tp_pose, lengthscales=0.3, noise_variance=[1e-4, 1e-3],
                                               kernels="rbf", isotropic_noise=np.True_, block_diagonal=np.False_),
        gmrgp.Transformed: dict(model=gmr, rotation=[[0.0, -1.0], [1.0, 0.0]], translation=[0.5, 0.0]),
        pose_eval.NaiveQuaternionGP: dict(n_components=3, reg=1e-5),
        pose_eval.TangentProMP: dict(n_basis=9),
    }


def test_every_estimator_is_discovered_and_has_arguments(arguments):
    found = set(discovered().values())
    assert len(found) >= 17
    assert found == set(arguments), sorted(c.__name__ for c in found ^ set(arguments))


def test_init_only_stores_its_arguments_as_given(arguments):
    """scikit-learn's rule: after ``__init__`` an estimator holds exactly its constructor's arguments, under their
    names and as given (nothing computed from them, no fitted attribute; a scalar may be held as the equal plain
    number); what follows from them is computed on first use or by ``fit``."""
    for cls, kw in arguments.items():
        model = cls(**kw)
        names = set(inspect.signature(cls).parameters)
        assert set(vars(model)) == names, f"{cls.__name__}: {sorted(set(vars(model)) ^ names)}"
        for name, value in kw.items():
            held = getattr(model, name)
            assert held is value or (np.ndim(value) == 0 and held == value), f"{cls.__name__}.{name}: {held!r}"


@pytest.mark.parametrize("cls, bad, exc, name", [
    (gmrgp.TaskParameterizedPoseGMR, dict(n_components=0), ValueError, "n_components"),
    (gmrgp.TaskParameterizedPoseGMR, dict(n_components=2, tol=0.0), ValueError, "tol"),
    (gmrgp.TaskParameterizedPoseGMR, dict(n_components=2, n_inputs="1"), TypeError, "n_inputs"),
    (gmrgp.PoseGMM, dict(n_components=2.5), TypeError, "n_components"),
    (gmrgp.PoseChart, dict(model=gmrgp.Transformed(None), base=[1.0, 0.0, 0.0]), ValueError, "base"),
    (gmrgp.pose_eval.NaiveQuaternionGP, dict(n_components=0), ValueError, "n_components"),
    (gmrgp.pose_eval.TangentProMP, dict(n_basis=1), ValueError, "n_basis"),
])
def test_a_bad_argument_is_refused_where_the_estimator_is_made(cls, bad, exc, name):
    """These estimators check their arguments in ``__init__`` (cheaply, naming the argument), as every other does."""
    with pytest.raises(exc, match=name):
        cls(**bad)


def test_the_values_derived_on_first_use_equal_the_eager_ones(arguments):
    """What ``__init__`` leaves to first use is computed then, from the stored arguments."""
    x, _ = gmrgp.stack_demos(gmrgp.make_letter_b(3, 40, random_state=0))
    by_class = {cls: cls(**arguments[cls]) for cls in (gmrgp.GMR, gmrgp.GMRGP, gmrgp.KMP, gmrgp.MOGP)}
    gmr = by_class[gmrgp.GMR]
    mean, cov = gmr.predict(x[:5])
    assert gmr.in_dims == 1 and gmr.in_dims_.tolist() == [0] and gmr.out_dims_.tolist() == [1, 2]
    with pytest.warns(DeprecationWarning, match="out_dims_"):
        assert gmr.out_dims is gmr.out_dims_
    gp = by_class[gmrgp.GMRGP]
    np.testing.assert_allclose(gp.lengthscales_, [0.2, 0.3], rtol=0)
    assert all(isinstance(k, gmrgp.Matern32) for k in gp.kernels_)
    kmp = by_class[gmrgp.KMP]
    assert kmp.kernel == "rbf" and isinstance(kmp.kernel_, gmrgp.RBF) and kmp.kernel_.lengthscale == 0.2
    ref_mean, ref_cov = kmp.gmr.predict(kmp.x_ref)
    np.testing.assert_allclose(kmp.mean_db_, ref_mean, rtol=0)
    mogp = by_class[gmrgp.MOGP]
    np.testing.assert_array_equal(mogp.W_, np.ones((2, 2, 1)))
    assert mogp.predict(x[:3])[0].shape == (3, 2)
    # a value set before first use is kept (e.g. kernels set by hand), the rest derived around it
    fresh = gmrgp.GMRGP(gp.gmr)
    fresh.kernels_ = [gmrgp.RBF(0.7), gmrgp.RBF(0.9)]
    np.testing.assert_allclose(fresh.lengthscales_, [0.7, 0.9], rtol=0)
    assert fresh.noise_variance_.shape == (2,) and fresh.predict(x[:2])[0].shape == (2, 2)

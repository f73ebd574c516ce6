"""The renames of CHANGELOG.md: every old name still works for one release, with a DeprecationWarning that names the
new one and points at the caller's line, and gives what the new name gives."""

import warnings

import numpy as np
import pytest

import gmrgp

DEMOS = gmrgp.make_letter_b(3, 60, random_state=0)
XV, YV = np.array([[0.2], [0.45]]), np.array([[1.0, 2.0], [0.5, -1.0]])


def _models():
    x, y = gmrgp.stack_demos(DEMOS)
    gmm = gmrgp.GaussianMixture(3, max_iter=500).fit(np.hstack([x, y]), n_demos=3)
    gmr = gmrgp.GMR(gmm, 1)
    mogp = gmrgp.MOGP(1, W=[[[1.0], [0.5]]], kappa=[[0.1, 0.1]], lengthscales=0.2)
    return {
        "GMRGP": gmrgp.GMRGP(gmr, lengthscales=0.2, noise_variance=1e-3),
        "MOGP": mogp,
        "ProMP": gmrgp.ProMP(8).fit(x, y),
        "KMP": gmrgp.KMP(gmr, np.linspace(0.01, 0.6, 15)),
        "GMRViaPoints": gmrgp.GMRViaPoints(gmr, window=0.05),
    }


def _deprecated(call, old):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        out = call()
    dep = [w for w in caught if issubclass(w.category, DeprecationWarning)]
    assert len(dep) == 1 and old in str(dep[0].message), [str(w.message) for w in caught]
    assert dep[0].filename == __file__, f"the warning points at {dep[0].filename}, not the caller"
    return out, str(dep[0].message)


@pytest.mark.parametrize("name", ["GMRGP", "MOGP", "ProMP", "KMP", "GMRViaPoints"])
def test_condition_accepts_noise_variance_with_a_warning_and_the_same_result(name):
    model = _models()[name]
    t = np.linspace(0.0, 0.6, 7)[:, None]
    new = model.condition(XV, YV, via_variance=1e-3)
    old, message = _deprecated(lambda: model.condition(XV, YV, noise_variance=1e-3), "noise_variance")
    assert f"{name}.condition(noise_variance=...)" in message and "via_variance" in message
    for a, b in zip(new.predict(t), old.predict(t)):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(new.via_variance_, model.condition(XV, YV, 1e-3).via_variance_, rtol=0)  # positional
    held, _ = _deprecated(lambda: new.noise_via_, "noise_via_")  # the attribute's former name
    assert held is new.via_variance_
    with pytest.raises(TypeError, match="noise_variance"):
        model.condition(XV, YV, via_variance=1e-3, noise_variance=1e-3)


@pytest.mark.parametrize("name", ["GMRGP", "MOGP"])
def test_replace_via_point_accepts_noise_variance_with_a_warning(name):
    post = _models()[name].condition(XV, YV, 1e-3)
    new = post.replace_via_point(0, [[0.3]], [[0.0, 0.0]], via_variance=1e-2)
    old, _ = _deprecated(lambda: post.replace_via_point(0, [[0.3]], [[0.0, 0.0]], noise_variance=1e-2),
                         "noise_variance")
    t = np.linspace(0.0, 0.6, 5)[:, None]
    np.testing.assert_allclose(new.predict(t)[1], old.predict(t)[1], rtol=1e-12, atol=1e-14)


def test_condition_gmr_accepts_noise_variance():
    gmr = _models()["KMP"].gmr
    new = gmrgp.condition_gmr(gmr, XV, YV, via_variance=1e-3, window=0.05)
    old, _ = _deprecated(lambda: gmrgp.condition_gmr(gmr, XV, YV, noise_variance=1e-3, window=0.05), "noise_variance")
    np.testing.assert_array_equal(new.via_variance_, old.via_variance_)


def test_mogp_random_state_moved_to_the_constructor():
    x, y = gmrgp.stack_demos(DEMOS)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # few iterations
        warnings.simplefilter("ignore", gmrgp.BoundWarning)
        new = gmrgp.MOGP(2, random_state=3).fit(x, y, max_iter=5)
        old, message = _deprecated(lambda: gmrgp.MOGP(2).fit(x, y, random_state=3, max_iter=5), "random_state")
        other = gmrgp.MOGP(2, random_state=4).fit(x, y, max_iter=5)
    assert "MOGP(random_state=...)" in message
    np.testing.assert_allclose(new.W_, old.W_, rtol=1e-12)
    assert not np.allclose(new.W_, other.W_)  # the seed is used
    with pytest.raises(TypeError, match="random_state"):
        gmrgp.MOGP(2, random_state="seed")


def test_make_letter_b_std_keywords():
    new = gmrgp.make_letter_b(2, 50, random_state=1, spatial_std=0.3, timing_std=0.02)
    old, _ = _deprecated(lambda: gmrgp.make_letter_b(2, 50, random_state=1, spatial_noise=0.3, timing_std=0.02),
                         "spatial_noise")
    np.testing.assert_array_equal(np.stack(new), np.stack(old))
    old, _ = _deprecated(lambda: gmrgp.make_letter_b(2, 50, random_state=1, spatial_std=0.3, timing_noise=0.02),
                         "timing_noise")
    np.testing.assert_array_equal(np.stack(new), np.stack(old))


@pytest.mark.parametrize("func", [gmrgp.GMRGP.condition, gmrgp.MOGP.condition, gmrgp.KMP.condition,
                                  gmrgp.ProMP.condition, gmrgp.GMRViaPoints.condition, gmrgp.GMRGP.replace_via_point,
                                  gmrgp.condition_gmr, gmrgp.make_letter_b, gmrgp.ProMP])
def test_renamed_functions_keep_their_documented_signature(func):
    import inspect

    params = inspect.signature(func).parameters  # what the API reference shows: the new names only
    assert not {"noise_variance", "spatial_noise", "timing_noise", "width"} & set(params)
    assert {"via_variance"} <= set(params) or {"spatial_std", "timing_std"} <= set(params) or "basis_std" in params
    assert func.__doc__ and any(n in func.__doc__ for n in ("via_variance", "spatial_std", "basis_std"))


def test_stationary_is_public_for_user_kernels():
    assert gmrgp.Stationary is gmrgp.kernels.Stationary and "Stationary" in gmrgp.__all__
    assert issubclass(gmrgp.Matern52, gmrgp.Stationary)


def test_promp_width_is_basis_std():
    x, y = gmrgp.stack_demos(DEMOS)
    new = gmrgp.ProMP(8, basis_std=0.1).fit(x, y)
    old, message = _deprecated(lambda: gmrgp.ProMP(8, width=0.1), "ProMP(width=...)")
    assert "basis_std" in message and old.basis_std == 0.1
    old.fit(x, y)
    np.testing.assert_array_equal(old.predict(x[:5])[0], new.predict(x[:5])[0])
    held, _ = _deprecated(lambda: new.width_, "width_")
    assert held == new.basis_std_ == 0.1


def test_the_em_and_via_point_internals_renamed_keep_their_old_names():
    """models.gmm.m_step is the EM core's Euclidean M-step, ViaPoints.noise its via_variance, NOISE_RTOL
    VIA_VARIANCE_RTOL: each old name warns and gives the very object of the new one."""
    import gmrgp._engine.em as em
    import gmrgp._engine.via as via
    import gmrgp.models.gmm as gmm

    with pytest.warns(DeprecationWarning, match="gaussian_m_step"):
        assert gmm.m_step is em.gaussian_m_step
    with pytest.warns(DeprecationWarning, match="VIA_VARIANCE_RTOL"):
        assert via.NOISE_RTOL == via.VIA_VARIANCE_RTOL
    points = gmrgp.GMRGP(_models()["GMRGP"].gmr, lengthscales=0.2, noise_variance=1e-3)._checked_via(XV, YV, 1e-4)
    with pytest.warns(DeprecationWarning, match="via_variance"):
        assert points.noise is points.via_variance
    np.testing.assert_array_equal(points.via_variance, 1e-4 * np.tile(np.eye(2), (2, 1, 1)))

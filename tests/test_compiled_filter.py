"""The per-time filter of the state-space engine (gmrgp._engine.compiled) against the blocked numpy filter of
gmrgp._engine.statespace: the same likelihood and gradient to 1e-10, plain Python and, where numba is installed,
compiled; and the switch that turns the compiled filter off."""

import importlib.util
import warnings

import numpy as np
import pytest

import gmrgp
from gmrgp._engine import compiled
from gmrgp._engine import statespace as ss

MATERNS = [gmrgp.Matern12, gmrgp.Matern32, gmrgp.Matern52]
HAS_NUMBA = importlib.util.find_spec("numba") is not None
needs_numba = pytest.mark.skipif(not HAS_NUMBA, reason="numba is not installed (the 'fast' extra)")


def demonstrations(n_outputs: int, n_times: int, grid: str, random_state: int = 0):
    """Five noisy demonstrations of a smooth curve on 0-2 s: on one grid ('shared') or each on its own jittered,
    subsampled times with a time observed twice by one demonstration ('different')."""
    rng = np.random.default_rng(random_state)
    base = np.linspace(0.0, 2.0, n_times)
    xs, ys = [], []
    for m in range(5):
        t = base if grid == "shared" else np.sort(base[m::2] + 0.003 * rng.standard_normal(base[m::2].size))
        if grid != "shared" and m == 0:
            t = np.sort(np.concatenate([t, t[3:4]]))
        f = np.column_stack([np.sin((d + 1) * t + 0.2 * m) + 0.3 * d * t for d in range(n_outputs)])
        xs.append(t[:, None])
        ys.append(f + 0.05 * rng.standard_normal(f.shape))
    return np.vstack(xs), np.vstack(ys)


def model_and_terms(kind, n_components, n_outputs, n_times, grid):
    x, y = demonstrations(n_outputs, n_times, grid)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        gmm = gmrgp.GaussianMixture(n_components, max_iter=60, random_state=0).fit(np.hstack([x, y]))
    kernels = ([MATERNS[c % 3](0.2 + 0.1 * c) for c in range(n_components)] if kind == "mixed"
               else kind.__name__.lower())
    gp = gmrgp.GMRGP(gmrgp.GMR(gmm, 1), lengthscales=np.linspace(0.15, 0.6, n_components),
                     noise_variance=np.linspace(2e-3, 4e-3, n_outputs), kernels=kernels)
    return gp, gp._likelihood_terms(x, y, "statespace")


def blocked(gp, terms, monkeypatch, need_grad=True):
    """The blocked numpy filter (today's path), forced through the environment variable."""
    monkeypatch.setenv(compiled.ENV_VAR, "0")
    assert not compiled.enabled()
    out = ss.statespace_lml(gp.kernels_, gp._cov, gp.noise_variance_, terms, need_grad)
    monkeypatch.delenv(compiled.ENV_VAR)
    return out


def relative(a, b):
    return float(np.max(np.abs(np.asarray(a) - np.asarray(b))) / max(np.max(np.abs(b)), 1e-300))


@pytest.mark.parametrize("kind,n_components,n_outputs,grid", [
    (gmrgp.Matern52, 3, 2, "shared"), ("mixed", 3, 2, "different"), (gmrgp.Matern12, 1, 1, "different"),
    (gmrgp.Matern32, 2, 3, "shared")], ids=["matern52", "mixed-orders", "matern12-one-output", "matern32"])
def test_plain_python_per_time_filter_equals_the_blocked_filter(kind, n_components, n_outputs, grid, monkeypatch):
    """The algorithm itself, without numba (as plain Python: small problems only)."""
    gp, terms = model_and_terms(kind, n_components, n_outputs, 30, grid)
    value, grad = ss.pertime_lml(gp.kernels_, gp._cov, gp.noise_variance_, terms, use_numba=False)
    ref, ref_grad = blocked(gp, terms, monkeypatch)
    assert abs(value - ref) <= 1e-10 * abs(ref)
    assert relative(grad, ref_grad) <= 1e-10
    assert grad.shape == gp.theta.shape


@needs_numba
@pytest.mark.parametrize("kind,grid", [(gmrgp.Matern52, "shared"), ("mixed", "different")],
                         ids=["matern52-shared", "mixed-different"])
def test_compiled_filter_equals_the_blocked_filter(kind, grid, monkeypatch):
    monkeypatch.delenv(compiled.ENV_VAR, raising=False)
    assert compiled.enabled()
    gp, terms = model_and_terms(kind, 4, 3, 200, grid)
    value, grad = ss.statespace_lml(gp.kernels_, gp._cov, gp.noise_variance_, terms)  # the compiled filter
    ref, ref_grad = blocked(gp, terms, monkeypatch)
    assert abs(value - ref) <= 1e-10 * abs(ref)
    assert relative(grad, ref_grad) <= 1e-10
    value_only, _ = ss.statespace_lml(gp.kernels_, gp._cov, gp.noise_variance_, terms, need_grad=False)
    assert abs(value_only - ref) <= 1e-10 * abs(ref)


@needs_numba
def test_compiled_filter_is_the_plain_python_one():
    gp, terms = model_and_terms("mixed", 3, 2, 30, "different")
    fast = ss.pertime_lml(gp.kernels_, gp._cov, gp.noise_variance_, terms)
    plain = ss.pertime_lml(gp.kernels_, gp._cov, gp.noise_variance_, terms, use_numba=False)
    assert abs(fast[0] - plain[0]) <= 1e-12 * abs(plain[0])
    assert relative(fast[1], plain[1]) <= 1e-12


@needs_numba
def test_fit_reaches_the_same_optimum_with_either_filter(monkeypatch):
    x, y = demonstrations(2, 300, "shared", random_state=2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        gmr = gmrgp.GMR(gmrgp.GaussianMixture(3, max_iter=60, random_state=0).fit(np.hstack([x, y])), 1)
    fits = []
    for setting in ("1", "0"):
        monkeypatch.setenv(compiled.ENV_VAR, setting)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", gmrgp.BoundWarning)
            fits.append(gmrgp.GMRGP(gmr, kernels="matern52").fit(x, y, engine="statespace"))
    assert fits[0].fit_result_.engine == fits[1].fit_result_.engine == "statespace"
    assert abs(fits[0].fit_result_.fun - fits[1].fit_result_.fun) <= 1e-8 * abs(fits[1].fit_result_.fun)
    assert relative(np.log(fits[0].lengthscales_), np.log(fits[1].lengthscales_)) <= 1e-3


@pytest.mark.parametrize("setting", ["0", "false", "No", "off"])
def test_environment_variable_turns_the_compiled_filter_off(setting, monkeypatch):
    monkeypatch.setenv(compiled.ENV_VAR, setting)
    assert not compiled.enabled()
    assert compiled.kernels() == (compiled.filter_forward, compiled.filter_backward)  # the plain functions


def test_enabled_exactly_when_numba_imports(monkeypatch):
    monkeypatch.delenv(compiled.ENV_VAR, raising=False)
    assert compiled.enabled() == HAS_NUMBA


def test_not_positive_definite_innovation_raises_the_named_error(monkeypatch):
    """A Σ_ε of zero on data with repeated times: the compiled or plain filter reports IllConditionedError as the
    blocked one does, never a NaN likelihood."""
    gp, terms = model_and_terms(gmrgp.Matern52, 2, 2, 30, "shared")
    cov = np.zeros_like(gp._cov)  # no signal and no noise: S_f = 0
    for use_numba in (False, True):
        with pytest.raises(gmrgp.IllConditionedError):
            ss.pertime_lml(gp.kernels_, cov, np.zeros(2), terms, use_numba=use_numba)

"""The one EM core (gmrgp/_engine/em.py) under GaussianMixture, TaskParameterizedGMM and PoseGMM: each agrees with
a textbook EM written here independently (scipy's densities and rotations, loops over the components), and the
three fail and warn alike."""

from __future__ import annotations

import inspect
import warnings

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scipy.special import logsumexp
from scipy.stats import multivariate_normal

import gmrgp
from gmrgp import GaussianMixture, PoseGMM, TaskFrames, TaskParameterizedGMM

N_ITER = 8  # fixed iterations: the reference and the model take the same steps


def fixed(cls, n_components, **kw):
    return cls(n_components, tol=1e-300, max_iter=N_ITER, min_iter=N_ITER, **kw)


def quietly(fit, *args, **kw):
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "EM did not converge", RuntimeWarning)  # on purpose: fixed iterations
        return fit(*args, **kw)


def kbins(n, n_demos, c):
    """k-bins labels, written out: sample k of a demonstration of length T falls in bin floor-ish(k C / T)."""
    t = n // n_demos
    edges = np.round(np.linspace(0, t, c + 1)).astype(int)
    return np.tile(np.concatenate([np.full(edges[j + 1] - edges[j], j) for j in range(c)]), n_demos)


def start_from_labels(labels, c, reg, deviations):
    """Weights, locations and covariances + R of a k-bins start; ``deviations(mask)`` -> (location, (m, d))."""
    d = reg.size
    whole = deviations(np.ones(labels.size, bool))[1]
    overall = whole.T @ whole / (labels.size - 1) + np.diag(reg)
    weights, locs, covs = [], [], []
    for k in range(c):
        mask = labels == k
        loc, dev = deviations(mask)
        cov = dev.T @ dev / max(mask.sum() - 1, 1) + np.diag(reg)
        covs.append(0.5 * (cov + overall) if mask.sum() <= d else cov)
        weights.append(mask.sum())
        locs.append(loc)
    return np.array(weights) / labels.size, locs, np.array(covs)


def penalty(cov, reg):
    return -0.5 * np.trace(np.diag(reg) @ np.linalg.inv(cov))


# ---------------------------------------------------------------------------------------------- Euclidean
def reference_gmm(x, labels, c, reg, n_iter):
    weights, means, covs = start_from_labels(labels, c, reg, lambda m: (x[m].mean(0), x[m] - x[m].mean(0)))
    means = np.array(means)
    history = []
    for it in range(n_iter + 1):
        joint = np.column_stack([np.log(weights[k]) + multivariate_normal(means[k], covs[k]).logpdf(x).reshape(-1)
                                 + penalty(covs[k], reg) for k in range(c)])
        norm = logsumexp(joint, axis=1)
        history.append(norm.mean())
        if it == n_iter:
            break
        resp = np.exp(joint - norm[:, None])
        for k in range(c):
            r = resp[:, k]
            means[k] = r @ x / r.sum()
            covs[k] = np.cov(x.T, aweights=r, bias=True).reshape(covs[k].shape) + np.diag(reg)
        weights = resp.mean(0)
    return weights, means, covs, np.array(history)


@pytest.mark.parametrize("n_components, columns, reg", [(5, slice(0, 3), 1e-4), (9, slice(0, 3), None),
                                                        (4, slice(0, 1), 1e-3)])
def test_gaussian_mixture_is_textbook_penalised_em(n_components, columns, reg):
    x, y = gmrgp.stack_demos(gmrgp.make_letter_b(4, 60, random_state=0))
    data = np.hstack([x, y])[:, columns]
    gmm = quietly(fixed(GaussianMixture, n_components, reg=reg).fit, data, n_demos=4)
    ref = reference_gmm(data, kbins(data.shape[0], 4, n_components), n_components, gmm.reg_, N_ITER)
    for got, want in zip((gmm.weights_, gmm.means_, gmm.covariances_, gmm.log_likelihood_history_), ref):
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12 * np.abs(want).max())
    assert gmm.n_iter_ == N_ITER and not gmm.converged_


# ---------------------------------------------------------------------------------------------- task frames
def _rot(a):
    return np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])


def frame_demos(n_demos=4, seed=3):
    rng = np.random.default_rng(seed)
    x, y = gmrgp.stack_demos(gmrgp.make_letter_b(n_demos, 60, random_state=1))
    frames = [TaskFrames(np.stack([np.eye(2), _rot(rng.uniform(-1, 1))]), rng.normal(size=(2, 2)))
              for _ in range(n_demos)]
    return x, y, frames


def reference_tp(x, y, frames, c, reg, n_iter):
    """EM on z = [x, X⁽¹⁾, X⁽²⁾] with log p(z | c) = Σ_j log N_cj([x, X⁽ʲ⁾]) − (P − 1) log N(x | μ_c^x, Σ_c^xx) and
    the penalty distributed the same way; each frame's M-step the Euclidean one, input blocks from frame 0."""
    t, p, ni = x.shape[0] // len(frames), frames[0].n_frames, x.shape[1]
    local = [np.vstack([np.linalg.solve(f.A[j], (y[m * t:(m + 1) * t] - f.b[j]).T).T for m, f in enumerate(frames)])
             for j in range(p)]
    z = [np.hstack([x, lj]) for lj in local]
    labels = kbins(x.shape[0], len(frames), c)
    starts = [start_from_labels(labels, c, reg[j], lambda m, zj=zj: (zj[m].mean(0), zj[m] - zj[m].mean(0)))
              for j, zj in enumerate(z)]
    weights = starts[0][0]
    means = [np.array(s[1]) for s in starts]
    covs = [s[2] for s in starts]
    history = []
    for it in range(n_iter + 1):
        for j in range(1, p):
            means[j][:, :ni], covs[j][:, :ni, :ni] = means[0][:, :ni], covs[0][:, :ni, :ni]
        joint = np.empty((x.shape[0], c))
        for k in range(c):
            joint[:, k] = np.log(weights[k]) - (p - 1) * (
                multivariate_normal(means[0][k, :ni], covs[0][k, :ni, :ni]).logpdf(x).reshape(-1)
                + penalty(covs[0][k, :ni, :ni], reg[0][:ni]))
            for j in range(p):
                joint[:, k] += multivariate_normal(means[j][k], covs[j][k]).logpdf(z[j]) + penalty(covs[j][k], reg[j])
        norm = logsumexp(joint, axis=1)
        history.append(norm.mean())
        if it == n_iter:
            break
        resp = np.exp(joint - norm[:, None])
        for j in range(p):
            for k in range(c):
                means[j][k] = resp[:, k] @ z[j] / resp[:, k].sum()
                covs[j][k] = np.cov(z[j].T, aweights=resp[:, k], bias=True) + np.diag(reg[j])
        weights = resp.mean(0)
    return weights, np.stack(means), np.stack(covs), np.array(history)


def test_task_parameterized_mixture_is_textbook_em_over_the_frames():
    x, y, frames = frame_demos()
    tp = quietly(fixed(TaskParameterizedGMM, 4).fit, x, y, frames)
    ref = reference_tp(x, y, frames, 4, tp.reg_, N_ITER)
    for got, want in zip((tp.weights_, tp.means_, tp.covariances_, tp.log_likelihood_history_), ref):
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12 * np.abs(want).max())


# ---------------------------------------------------------------------------------------------- poses
def _wxyz(rot):
    return rot.as_quat()[..., [3, 0, 1, 2]]


def _rotation(q):
    return Rotation.from_quat(np.asarray(q)[..., [1, 2, 3, 0]])


def pose_demos(n_demos=4, n=50, seed=0):
    """Rows [t, position (3), quaternion (4)] along a rotation path with per-demonstration deviations, signs mixed."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, n)
    rows = []
    for _ in range(n_demos):
        bend = np.outer(np.sin(np.pi * t), rng.normal(size=3) * 0.1)
        rot = Rotation.from_rotvec(np.outer(t, [0.9, -0.4, 1.6]) + bend)
        q = _wxyz(rot) * rng.choice([-1.0, 1.0], size=(n, 1))
        p = np.column_stack([np.cos(2 * t), np.sin(2 * t), t]) + np.outer(np.sin(np.pi * t), rng.normal(size=3) * 0.05)
        rows.append(np.column_stack([t, p, q]))
    return np.vstack(rows)


def log_at(q, base):
    """Rotation vectors (world coordinates) of q seen from base, with scipy: the rotation q base⁻¹."""
    return (_rotation(q) * _rotation(base).inv()).as_rotvec()


def karcher(q, w, start):
    """The weighted Fréchet mean on SO(3) (fixed point of Σ w_i Log_μ(q_i) = 0), with scipy's rotations."""
    mu = _rotation(start)
    for _ in range(200):
        step = (w / w.sum()) @ log_at(q, _wxyz(mu))
        mu = Rotation.from_rotvec(step) * mu
        if np.linalg.norm(step) < 1e-15:
            break
    out = _wxyz(mu)
    return out if out[0] >= 0 else -out


def reference_pose(z, n_demos, c, reg, n_iter):
    xe, q = z[:, :4], z[:, 4:]
    labels = kbins(z.shape[0], n_demos, c)

    def deviations(mask):
        base = karcher(q[mask], np.ones(mask.sum()), q[mask][0])
        mean = xe[mask].mean(0)
        return (mean, base), np.hstack([xe[mask] - mean, log_at(q[mask], base)])

    weights, locs, covs = start_from_labels(labels, c, reg, deviations)
    means, bases = np.array([m for m, _ in locs]), np.array([b for _, b in locs])
    history = []
    for it in range(n_iter + 1):
        joint = np.column_stack([
            np.log(weights[k]) + multivariate_normal(np.zeros(reg.size), covs[k]).logpdf(
                np.hstack([xe - means[k], log_at(q, bases[k])])) + penalty(covs[k], reg) for k in range(c)])
        norm = logsumexp(joint, axis=1)
        history.append(norm.mean())
        if it == n_iter:
            break
        resp = np.exp(joint - norm[:, None])
        for k in range(c):
            r = resp[:, k]
            means[k] = r @ xe / r.sum()
            bases[k] = karcher(q, r, bases[k])
            u = np.hstack([xe - means[k], log_at(q, bases[k])])
            covs[k] = (r[:, None] * u).T @ u / r.sum() + np.diag(reg)
        weights = resp.mean(0)
    return weights, means, bases, covs, np.array(history)


def test_pose_mixture_is_textbook_em_in_the_tangent_spaces():
    z = pose_demos()
    gmm = quietly(fixed(PoseGMM, 4).fit, z, n_demos=4)
    weights, means, bases, covs, history = reference_pose(z, 4, 4, gmm.reg_, N_ITER)
    np.testing.assert_allclose(gmm.mixture_.weights_, weights, rtol=1e-9)
    np.testing.assert_allclose(gmm.mixture_.means_[:, :4], means, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(gmm.orientations_, bases, atol=1e-10)
    np.testing.assert_allclose(gmm.mixture_.covariances_, covs, rtol=1e-7, atol=1e-10 * np.abs(covs).max())
    np.testing.assert_allclose(gmm.log_likelihood_history_, history, rtol=1e-9)


# ---------------------------------------------------------------------------------------------- alike
def _letters():
    x, y = gmrgp.stack_demos(gmrgp.make_letter_b(3, 40, random_state=0))
    return x, y


def _fits():
    """(model, good fit, degenerate fit with reg=0) of each mixture: the degenerate data hold a constant column."""
    x, y = _letters()
    flat = np.column_stack([y[:, 0], np.full(y.shape[0], 0.25)])
    identity = [TaskFrames(np.eye(2)[None], np.zeros((1, 2)))] * 3
    z = pose_demos(3, 40)
    z_flat = z.copy()
    z_flat[:, 3] = 0.7  # a constant position coordinate
    return [
        (GaussianMixture(3, reg=0.0), lambda m: m.fit(np.hstack([x, y]), n_demos=3),
         lambda m: m.fit(np.hstack([x, flat]), n_demos=3)),
        (TaskParameterizedGMM(3, reg=0.0), lambda m: m.fit(x, y, identity), lambda m: m.fit(x, flat, identity)),
        (PoseGMM(3, reg=0.0), lambda m: m.fit(z, n_demos=3), lambda m: m.fit(z_flat, n_demos=3)),
    ]


@pytest.mark.parametrize("index", range(3), ids=["GaussianMixture", "TaskParameterizedGMM", "PoseGMM"])
def test_a_failed_fit_leaves_every_mixture_unfitted(index):
    """A singular covariance at the end of EM raises IllConditionedError naming reg, and the model then holds its
    constructor's arguments only: no reg_, n_iter_, history or parameters, not even those of an earlier fit."""
    model, good, bad = _fits()[index]
    arguments = set(inspect.signature(type(model)).parameters)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        good(model)
    assert model.is_fitted and "n_iter_" in vars(model)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        with pytest.raises(gmrgp.IllConditionedError, match="raise reg"):
            bad(model)
    assert set(vars(model)) == arguments, sorted(set(vars(model)) ^ arguments)
    assert not model.is_fitted
    with pytest.raises(gmrgp.NotFittedError):
        model.check_fitted()


@pytest.mark.parametrize("index", range(3), ids=["GaussianMixture", "TaskParameterizedGMM", "PoseGMM"])
def test_em_that_does_not_converge_warns_alike_at_the_callers_line(index):
    model, good, _ = _fits()[index]
    model.max_iter, model.min_iter, model.tol, model.reg = 2, 0, 1e-300, None
    with pytest.warns(RuntimeWarning, match=r"EM did not converge in 2 iterations \(last gain .* > tol=1e-300\)") \
            as caught:
        good(model)
    assert caught[0].filename == __file__
    assert model.n_iter_ == 2 and not model.converged_ and model.log_likelihood_history_.shape == (3,)

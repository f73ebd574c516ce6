"""Unit-variance scalar kernels with log-space hyperparameters and analytic gradients.

Every kernel maps two sets of inputs to a matrix (``__call__``) and gives the derivative of that matrix with
respect to its hyperparameters ``theta`` (``gradient``, one slice per hyperparameter). The stationary kernels have a
single hyperparameter, the log-lengthscale; their variance is fixed to one, as in the GMR-based GP where the scale
comes from the GMR covariances. ``+`` and ``*`` compose kernels (``Sum``, ``Product``).

A user's kernel subclasses :class:`Kernel` (the methods it must define are listed there) or, for an isotropic
stationary one, :class:`Stationary` (only k(s) and its log-lengthscale derivative are required).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from ._checks import real
from ._linalg import distance

__all__ = ["Kernel", "Stationary", "Matern52", "Matern32", "Matern12", "RBF", "Sum", "Product", "make_kernel",
           "kernel_from_spec"]

_SQRT3 = np.sqrt(3.0)
_SQRT5 = np.sqrt(5.0)
_SQRT3_F, _SQRT5_F = math.sqrt(3.0), math.sqrt(5.0)


class Kernel:
    """Base class: ``theta`` (log-space hyperparameters), ``__call__`` and ``gradient``.

    A subclass defines ``theta``, ``with_theta``, ``from_distance(r)`` (the kernel matrix from the Euclidean
    distances r, any shape) and ``gradient_from_distance(r)`` (its derivative w.r.t. ``theta`` on a last axis);
    ``__call__`` and ``gradient`` evaluate them on the distances between the inputs. ``spec`` is needed only to save
    a model (:mod:`gmrgp.io`).
    """

    @property
    def theta(self) -> np.ndarray:
        raise NotImplementedError

    def with_theta(self, theta: ArrayLike) -> Kernel:
        """A copy of the kernel with new log-space hyperparameters."""
        raise NotImplementedError

    def __call__(self, x: np.ndarray, x2: np.ndarray | None = None) -> np.ndarray:
        """Kernel matrix, shape (n, m), for x (n, n_inputs) and x2 (m, n_inputs) (x2 = x when omitted)."""
        return self.from_distance(distance(x, x if x2 is None else x2))

    def gradient(self, x: np.ndarray, x2: np.ndarray | None = None) -> np.ndarray:
        """Derivative of the kernel matrix w.r.t. ``theta``, shape (n, m, n_theta)."""
        return self.gradient_from_distance(distance(x, x if x2 is None else x2))

    def from_distance(self, r: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def gradient_from_distance(self, r: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def spec(self) -> dict:
        """A JSON-serialisable description, inverse of :func:`kernel_from_spec`."""
        raise NotImplementedError

    def __add__(self, other: Kernel) -> Sum:
        return Sum(self, other)

    def __mul__(self, other: Kernel) -> Product:
        return Product(self, other)


class Stationary(Kernel):
    """Isotropic stationary kernel k(r / ℓ) with unit variance; ``theta = [log ℓ]``.

    Writing a kernel: subclass ``Stationary`` and define its formula once, as a function of s = r / ℓ >= 0.

    Required
        ``profile(s)``: k(s), any shape (or, instead, ``profile_inplace``);
        ``profile_dlog(s)``: −s k'(s), the derivative of k(r / ℓ) with respect to log ℓ (likelihood gradients).

    Optional accelerated forms, used by the GMR-based GP's marginal and one-point paths (the generic versions
    evaluate ``profile``, so a kernel defining only the two required methods works on every path):
        ``neg_scale`` (a negative class attribute, −1 by default) and ``profile_inplace(sigma, work)``: k written as
        a function of σ = ``neg_scale`` · s, evaluated in place on preallocated arrays;
        ``weighted_values(r, inv_ls, h)``: the values h_c · k(r_v / ℓ_c) on Python floats.

    The built-in kernels write their formula in ``profile_inplace`` (``profile`` is then the generic form).
    """

    name = "stationary"

    #: σ = ``neg_scale`` · s (σ <= 0) is the argument of :meth:`profile_inplace`
    neg_scale = -1.0

    def __init__(self, lengthscale: float = 1.0):
        self.lengthscale = real(lengthscale, "lengthscale", low=0.0, low_open=True)

    @property
    def theta(self) -> np.ndarray:
        return np.array([np.log(self.lengthscale)])

    def with_theta(self, theta: ArrayLike) -> Stationary:
        (log_l,) = np.asarray(theta, dtype=float).reshape(1)
        return type(self)(np.exp(log_l))

    def from_distance(self, r: np.ndarray) -> np.ndarray:
        return self.profile(r / self.lengthscale)

    def gradient_from_distance(self, r: np.ndarray) -> np.ndarray:
        # d k(r/ℓ) / d log ℓ = -(r/ℓ) k'(r/ℓ)
        return self.profile_dlog(r / self.lengthscale)[..., None]

    def profile(self, s: np.ndarray) -> np.ndarray:
        """k(s) at s = r / ℓ >= 0 (any shape). Generic form: :meth:`profile_inplace`."""
        if type(self).profile_inplace is Stationary.profile_inplace:
            raise NotImplementedError(
                f"{type(self).__name__} must define profile(s), the kernel as a function of r / ℓ")
        s = np.asarray(s, dtype=float)
        return self.profile_inplace(self.neg_scale * s, np.empty_like(s))

    def profile_dlog(self, s: np.ndarray) -> np.ndarray:
        """−s k'(s) at s = r / ℓ, the derivative of k(r / ℓ) with respect to log ℓ."""
        raise NotImplementedError(
            f"{type(self).__name__} must define profile_dlog(s) = -s k'(s) for likelihood gradients")

    def profile_inplace(self, sigma: np.ndarray, work: np.ndarray) -> np.ndarray:
        """k at σ = ``neg_scale`` · r / ℓ, written over ``sigma`` when the subclass can (``work``: scratch of the
        same shape); use the returned array. Generic form: :meth:`profile`."""
        return self.profile(sigma / self.neg_scale)

    def weighted_values(self, r: list[float], inv_ls: list[float], h: list[float]) -> list[float]:
        """[h_c · k(r_v / ℓ_c)] for every (v, c), v-major and flat.

        The one-point fast path of the GMR-based GP; the built-in kernels compute it on Python floats (C · V values
        without numpy's per-call overhead), the generic form with one call of :meth:`profile`.
        """
        return (self.profile(np.multiply.outer(r, inv_ls)) * h).ravel().tolist()

    def spec(self) -> dict:
        return {"type": self.name, "lengthscale": self.lengthscale}

    def __repr__(self) -> str:
        return f"{type(self).__name__}(lengthscale={self.lengthscale:.6g})"


class Matern52(Stationary):
    """Matérn 5/2: k(s) = (1 + √5 s + 5 s²/3) exp(−√5 s), s = r / ℓ."""

    name = "matern52"
    neg_scale = -_SQRT5_F

    def profile_inplace(self, sigma, work):
        np.multiply(sigma, 1.0 / 3.0, out=work)  # σ = −√5 s: k = (1 − σ + σ²/3) e^σ
        work -= 1.0
        work *= sigma
        work += 1.0
        sigma = np.exp(sigma, out=sigma)
        sigma *= work
        return sigma

    def profile_dlog(self, s):
        return (5.0 / 3.0) * s * s * (1.0 + _SQRT5 * s) * np.exp(-_SQRT5 * s)

    @staticmethod
    def weighted_values(r, inv_ls, h):  # the formula of profile_inplace on floats, a = √5 s = −σ
        exp, scaled = math.exp, [_SQRT5_F * il for il in inv_ls]
        return [hc * (1.0 + (a := c * ri) * (1.0 + a / 3.0)) * exp(-a) for ri in r for c, hc in zip(scaled, h)]


class Matern32(Stationary):
    """Matérn 3/2: k(s) = (1 + √3 s) exp(−√3 s), s = r / ℓ."""

    name = "matern32"
    neg_scale = -_SQRT3_F

    def profile_inplace(self, sigma, work):
        np.subtract(1.0, sigma, out=work)  # σ = −√3 s: k = (1 − σ) e^σ
        sigma = np.exp(sigma, out=sigma)
        sigma *= work
        return sigma

    def profile_dlog(self, s):
        return 3.0 * s * s * np.exp(-_SQRT3 * s)

    @staticmethod
    def weighted_values(r, inv_ls, h):  # the formula of profile_inplace on floats, a = √3 s = −σ
        exp, scaled = math.exp, [_SQRT3_F * il for il in inv_ls]
        return [hc * (1.0 + (a := c * ri)) * exp(-a) for ri in r for c, hc in zip(scaled, h)]


class Matern12(Stationary):
    """Matérn 1/2 (exponential, Ornstein-Uhlenbeck): k(s) = exp(−s), s = r / ℓ."""

    name = "matern12"
    neg_scale = -1.0

    def profile_inplace(self, sigma, work):
        return np.exp(sigma, out=sigma)  # σ = −s: k = e^σ

    def profile_dlog(self, s):
        return s * np.exp(-s)

    @staticmethod
    def weighted_values(r, inv_ls, h):  # the formula of profile_inplace on floats
        exp = math.exp
        return [hc * exp(-il * ri) for ri in r for il, hc in zip(inv_ls, h)]


class RBF(Stationary):
    """Squared exponential: k(s) = exp(−s²/2), s = r / ℓ."""

    name = "rbf"
    neg_scale = -math.sqrt(0.5)

    def profile_inplace(self, sigma, work):
        np.square(sigma, out=sigma)  # σ = −s / √2: k = exp(−σ²)
        np.negative(sigma, out=sigma)
        return np.exp(sigma, out=sigma)

    def profile_dlog(self, s):
        return s * s * np.exp(-0.5 * s * s)

    @staticmethod
    def weighted_values(r, inv_ls, h):  # the formula of profile_inplace on floats, −σ² = −s²/2
        exp, scaled = math.exp, [-0.5 * il * il for il in inv_ls]
        return [hc * exp(c * ri * ri) for ri in r for c, hc in zip(scaled, h)]


class _Pair(Kernel):
    def __init__(self, k1: Kernel, k2: Kernel):
        for name, k in (("k1", k1), ("k2", k2)):
            if not isinstance(k, Kernel):
                raise TypeError(f"{name} must be a Kernel, got {type(k).__name__}")
        self.k1, self.k2 = k1, k2

    @property
    def theta(self) -> np.ndarray:
        return np.concatenate([self.k1.theta, self.k2.theta])

    def with_theta(self, theta: ArrayLike) -> Kernel:
        theta = np.asarray(theta, dtype=float)
        n1 = self.k1.theta.size
        return type(self)(self.k1.with_theta(theta[:n1]), self.k2.with_theta(theta[n1:]))

    def spec(self) -> dict:
        return {"type": self.name, "kernels": [self.k1.spec(), self.k2.spec()]}


class Sum(_Pair):
    """k1 + k2."""

    name = "sum"

    def from_distance(self, r):
        return self.k1.from_distance(r) + self.k2.from_distance(r)

    def gradient_from_distance(self, r):
        return np.concatenate([self.k1.gradient_from_distance(r), self.k2.gradient_from_distance(r)], axis=-1)

    def __repr__(self) -> str:
        return f"{self.k1!r} + {self.k2!r}"


class Product(_Pair):
    """k1 · k2."""

    name = "product"

    def from_distance(self, r):
        return self.k1.from_distance(r) * self.k2.from_distance(r)

    def gradient_from_distance(self, r):
        g1 = self.k1.gradient_from_distance(r) * self.k2.from_distance(r)[..., None]
        g2 = self.k2.gradient_from_distance(r) * self.k1.from_distance(r)[..., None]
        return np.concatenate([g1, g2], axis=-1)

    def __repr__(self) -> str:
        return f"({self.k1!r}) * ({self.k2!r})"


_STATIONARY = {cls.name: cls for cls in (Matern52, Matern32, Matern12, RBF)}


def make_kernel(kind: str | Kernel, lengthscale: float = 1.0) -> Kernel:
    """A kernel from its name ('matern52', 'matern32', 'matern12', 'rbf') or an existing kernel (returned as is)."""
    if isinstance(kind, Kernel):
        return kind
    if not isinstance(kind, str):
        raise TypeError(f"kernel must be a name {sorted(_STATIONARY)} or a Kernel, got {type(kind).__name__} {kind!r}")
    try:
        return _STATIONARY[str(kind).lower().replace(" ", "").replace("/", "")](lengthscale)
    except KeyError:
        raise ValueError(f"kernel must be one of {sorted(_STATIONARY)} or a Kernel, got {kind!r}") from None


def kernel_from_spec(spec: dict) -> Kernel:
    """Rebuild a kernel from :meth:`Kernel.spec`."""
    kind = spec.get("type")
    if kind in _STATIONARY:
        return _STATIONARY[kind](float(spec["lengthscale"]))
    if kind in ("sum", "product"):
        k1, k2 = (kernel_from_spec(s) for s in spec["kernels"])
        return Sum(k1, k2) if kind == "sum" else Product(k1, k2)
    raise ValueError(f"unknown kernel type {kind!r} in kernel spec")

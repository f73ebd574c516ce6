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
from ._engine.linalg import distance

__all__ = ["Kernel", "Stationary", "PolynomialExponential", "Matern52", "Matern32", "Matern12", "RBF", "Sum", "Product",
           "make_kernel", "kernel_from_spec"]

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

    A kernel of the form P(a) e^(−a), a = c · s or c · s² (the Matérn family with half-integer order, the RBF),
    subclasses :class:`PolynomialExponential` instead and only states c, the power and P's coefficients: all the
    forms above, and ``profile_dlog``, are evaluated from them (that is how the built-in kernels write their
    formula once).

    Example
    -------
    >>> import numpy as np
    >>> from gmrgp import Stationary
    >>> class Cauchy(Stationary):
    ...     name = "cauchy"
    ...     def profile(self, s):
    ...         return 1.0 / (1.0 + np.square(s))
    ...     def profile_dlog(self, s):
    ...         return 2.0 * np.square(s) / np.square(1.0 + np.square(s))
    >>> Cauchy(0.5)(np.zeros((1, 1)), np.ones((1, 1)))
    array([[0.2]])

    Pass an instance (or one per component) as ``kernels=`` of :class:`gmrgp.GMRGP` or ``kernel=`` of
    :class:`gmrgp.MOGP`. Saving a model needs ``spec`` (:mod:`gmrgp.io` rebuilds only the built-in kernels).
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


class PolynomialExponential(Stationary):
    """Stationary kernel k(s) = P(a) e^(−a), a = ``scale`` · s^``power`` (s = r / ℓ), P a polynomial.

    The built-in kernels are of this family: their formula is written once, as the class attributes ``scale``,
    ``power`` (1 or 2) and ``coefficients`` (of P, constant term first), and every form is evaluated from them:
    :meth:`profile_inplace` (numpy, in place, Horner's rule), :meth:`weighted_values` (Python floats, the expression
    compiled once per class from the coefficients), :meth:`profile` and the log-lengthscale derivative
    :meth:`profile_dlog` = −s k'(s) = ``power`` · a (P(a) − P'(a)) e^(−a).

    The argument of :meth:`profile_inplace` is σ = ``neg_scale`` · s with ``neg_scale`` = −``scale``^(1/``power``):
    σ = −a for ``power`` 1 (then P(a) = Q(σ), Q the polynomial with alternating signs) and σ² = a for ``power`` 2.
    A user's kernel of this family subclasses it and sets the three attributes.
    """

    name = "polynomial-exponential"
    scale: float = 1.0
    power: int = 1
    coefficients: tuple[float, ...] = (1.0,)

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        if cls.power not in (1, 2):
            raise TypeError(f"{cls.__name__}.power must be 1 or 2, got {cls.power!r}")
        q = tuple(float(c) for c in cls.coefficients)
        cls.neg_scale = -float(cls.scale) ** (1.0 / cls.power)
        # coefficients in the variable of profile_inplace once it holds −a: Q(σ) = P(−σ)
        cls._horner = tuple(c * (-1.0) ** k for k, c in enumerate(q))
        # d/da: P − P', constant term first
        cls._dlog = tuple(c - (k + 1) * q[k + 1] if k + 1 < len(q) else c for k, c in enumerate(q))
        cls._floats = staticmethod(_float_values(cls._horner, cls.power))

    # ------------------------------------------------------------------ the formula, from its coefficients
    def profile_inplace(self, sigma, work):
        q = self._horner
        if self.power == 2:
            np.square(sigma, out=sigma)  # a = σ²
            np.negative(sigma, out=sigma)  # σ ← −a, as for power 1
        if len(q) == 1:  # k = q0 e^σ
            sigma = np.exp(sigma, out=sigma)
            if q[0] != 1.0:
                sigma *= q[0]
            return sigma
        if q[-1] == -1.0:  # Horner's rule, the leading step without a multiplication when it can
            np.subtract(q[-2], sigma, out=work)
        elif q[-1] == 1.0:
            np.add(sigma, q[-2], out=work)
        else:
            np.multiply(sigma, q[-1], out=work)
            work += q[-2]
        for c in q[-3::-1]:
            work *= sigma
            work += c
        sigma = np.exp(sigma, out=sigma)  # e^σ = e^(−a)
        sigma *= work
        return sigma

    def profile_dlog(self, s):
        a = self.scale * np.asarray(s, dtype=float) ** self.power
        return self.power * a * np.polynomial.polynomial.polyval(a, self._dlog) * np.exp(-a)

    def weighted_values(self, r: list[float], inv_ls: list[float], h: list[float]) -> list[float]:
        """As :meth:`Stationary.weighted_values`, on Python floats: h_c P(a) e^(−a) with a = scale (r / ℓ_c)^power."""
        c = -self.scale
        scaled = [c * il for il in inv_ls] if self.power == 1 else [c * il * il for il in inv_ls]
        return self._floats(r, scaled, h, math.exp)


def _float_values(q: tuple[float, ...], power: int):
    """[h_c · Q(b) e^b] with b = c · r_v^power, c = −scale / ℓ_c^power (so b = −a and Q(b) = P(a)), v-major, as one
    list comprehension compiled from Q's coefficients: Python floats without a call per value (one-point path)."""
    b = "c * rv" if power == 1 else "c * rv * rv"
    if len(q) == 1:
        value = "exp(b := " + b + ")" if q[0] == 1.0 else f"{q[0]!r} * exp(b := {b})"
    else:
        poly = repr(q[-1])
        for c in q[-2::-1]:  # Horner's rule: q0 + b · (q1 + b · (...)), evaluated left to right
            poly = f"({c!r} + b * {poly})"
        value = f"{poly} * exp(b)".replace("b", f"(b := {b})", 1)  # b assigned where first evaluated
    source = f"lambda r, scaled, h, exp: [hc * {value} for rv in r for c, hc in zip(scaled, h)]"
    return eval(source, {"__builtins__": {}, "zip": zip})  # noqa: S307 (the source is built from floats only)


class Matern52(PolynomialExponential):
    """Matérn 5/2: k(s) = (1 + √5 s + 5 s²/3) exp(−√5 s), s = r / ℓ; with a = √5 s, (1 + a + a²/3) e^(−a)."""

    name = "matern52"
    scale, power, coefficients = _SQRT5_F, 1, (1.0, 1.0, 1.0 / 3.0)


class Matern32(PolynomialExponential):
    """Matérn 3/2: k(s) = (1 + √3 s) exp(−√3 s), s = r / ℓ; with a = √3 s, (1 + a) e^(−a)."""

    name = "matern32"
    scale, power, coefficients = _SQRT3_F, 1, (1.0, 1.0)


class Matern12(PolynomialExponential):
    """Matérn 1/2 (exponential, Ornstein-Uhlenbeck): k(s) = exp(−s), s = r / ℓ; with a = s, e^(−a)."""

    name = "matern12"
    scale, power, coefficients = 1.0, 1, (1.0,)


class RBF(PolynomialExponential):
    """Squared exponential: k(s) = exp(−s²/2), s = r / ℓ; with a = s²/2, e^(−a)."""

    name = "rbf"
    scale, power, coefficients = 0.5, 2, (1.0,)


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

"""The GMR-based GP on R^d × S³: a GP on the tangent residual around the GMR's mean pose.

See :mod:`gmrgp.pose` for the geometry and the conventions.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from .. import _checks, _scales
from .._checks import as_points, float_array, positive_vector
from .._derived import Derived, forwarded
from .._engine import dense
from .._engine.dense import (
    Factor,
    FitBox,
    GPConditioning,
    bounds_pair,
    kernel_list,
    kernel_theta_names,
    repeated_inputs,
    repeated_lml,
)
from .._engine.linalg import distance
from .._engine.via import ViaPointModel, ViaPoints, via_points
from ..kernels import Kernel, Stationary
from .gmm import check_pose_rows, pose_exp, pose_log
from .gmr import (
    PoseGMR,
    exp_coefficients,
    exp_columns,
    rotate_tangent_block,
    rotate_tangent_entries,
    transported_sum,
)
from .manifolds import (
    continuous,
    transport_matrix,
    transport_matrix_entries,
)

__all__ = ["PoseGMRGP"]


class PoseGMRGP(Derived, GPConditioning, ViaPointModel):
    """The GMR-based GP on poses: a GP on the tangent residual around the GMR's mean pose.

    Parameters
    ----------
    gmr : PoseGMR
        The pose GMR that gives the prior mean pose, the responsibilities h_ℓ and the tangent covariances Σ̂_ℓ.
    lengthscales : None, float or array-like, shape (n_components,)
        Of the scalar kernels k_ℓ (None: the inputs' standard deviation, from the mixture).
    noise_variance : None, float or array-like
        The demonstrations' observation noise Σ_ε in tangent coordinates (m², rad²): with ``isotropic_noise`` one
        variance per block (Euclidean, rotation), shape (2,) (or (1,) without orientation), else one per tangent
        dimension. None: 1e-3 times the block's (or the dimension's) mean prior variance.
    kernels : None, str, Kernel or sequence of Kernel
        As :class:`gmrgp.GMRGP`.
    isotropic_noise : bool
        One noise variance per block (keeps the model equivariant to a rotation of the world) or one per tangent
        dimension (default, as :class:`gmrgp.GMRGP`; it won on the Baxter folds, docs/pose.md).
    block_diagonal : bool
        The kernel's Σ̂_ℓ without their position–rotation blocks (Σ̂_ℓ^pr = 0; default): a via-pose's orientation
        then no longer moves the position (nor its position the orientation) through the components'
        cross-covariances. The GMR's mean and covariance are unchanged; the model stays equivariant. Only with
        Euclidean outputs and a quaternion. False: the coupled kernel of the full Σ̂_ℓ.

    Attributes
    ----------
    kernels_, noise_variance_ (shape (n_tangent,), the diagonal of Σ_ε), fit_result_
        As :class:`gmrgp.GMRGP`.
    x_via_ : ndarray or None, shape (n_via, n_inputs)
    y_via_ : ndarray or None, shape (n_via, n_tangent)
        The via-poses as tangent residuals Log_ŷ(x_v)(y_v) at the prior mean; :attr:`pose_via_` gives the poses.
    via_variance_ : ndarray or None, shape (n_via, n_tangent, n_tangent)
        Their noise, in the tangent space of the prior mean.
    """

    _n_fixed = 0
    _input_name = "input dimensions"

    def __init__(self, gmr: PoseGMR, lengthscales: None | float | ArrayLike = None,
                 noise_variance: None | float | ArrayLike = None,
                 kernels: None | str | Kernel | Sequence[Kernel] = None, isotropic_noise: bool = False,
                 block_diagonal: bool = True):
        if not isinstance(gmr, PoseGMR):
            raise TypeError(f"gmr must be a PoseGMR, got {type(gmr).__name__}")
        if not isinstance(isotropic_noise, (bool, np.bool_)):
            raise TypeError(f"isotropic_noise must be a bool, got {type(isotropic_noise).__name__}")
        self.gmr = gmr
        self.lengthscales, self.noise_variance, self.kernels = lengthscales, noise_variance, kernels
        if not isinstance(block_diagonal, (bool, np.bool_)):
            raise TypeError(f"block_diagonal must be a bool, got {type(block_diagonal).__name__}")
        self.isotropic_noise = bool(isotropic_noise)
        self.block_diagonal = bool(block_diagonal)
        if noise_variance is not None:
            self._checked_noise(noise_variance)  # validated here, used on first need
        if kernels is not None or lengthscales is not None:
            kernel_list(kernels, gmr.n_components, "kernels", 1.0 if lengthscales is None else lengthscales)

    _derived_names = frozenset({"_kernels", "_noise", "_factor", "_x_obs", "_local", "_covariances"})

    def _checked_noise(self, noise_variance) -> np.ndarray:
        """The noise variances (one per block or per dimension) of an explicit ``noise_variance``."""
        noise = float_array(noise_variance, "noise_variance")
        if self.isotropic_noise and noise.shape == (self.n_outputs,) and self.n_outputs != self._n_noise:
            if any(np.ptp(noise[b]) > 0 for b in self._blocks):  # the full diagonal: constant on every block
                raise ValueError(f"noise_variance must be one variance per block ({self._n_noise}) with "
                                 f"isotropic_noise=True, or constant on each block, got {noise}")
            noise = self._block_means(noise)
        return positive_vector(noise, "noise_variance", self._n_noise)

    def _derive(self) -> None:
        """The initial hyperparameters from the constructor's arguments, or the data's scales (from the mixture) for
        those left None (:mod:`gmrgp._derived`: run on first use; values set since, e.g. fitted ones, win)."""
        gmr, state = self.gmr, self.__dict__
        _, cov = _scales.mixture_moments(gmr.gmm.mixture_.weights_, gmr.gmm.mixture_.means_,
                                         gmr.gmm.mixture_.covariances_)
        ni = gmr.n_inputs
        if "_kernels" not in state:
            ls = _scales.initial_lengthscale(cov[:ni, :ni]) if self.lengthscales is None else self.lengthscales
            state["_kernels"] = kernel_list(self.kernels, gmr.n_components, "kernels", ls)
        if "_noise" not in state:
            if self.noise_variance is None:
                var = np.diag(cov)[ni:]
                noise = _scales.initial_noise(self._block_means(var) if self.isotropic_noise else var)
            else:
                noise = self._checked_noise(self.noise_variance)
            state["_noise"] = self._expand(noise)
        state.setdefault("_covariances", self._kernel_covariances())
        state.setdefault("_factor", Factor.empty())
        state.setdefault("_x_obs", None)
        state.setdefault("_local", threading.local())

    def _kernel_covariances(self) -> np.ndarray:
        """The Σ̂_ℓ of the kernel (C, D, D): the GMR's, without their position–rotation blocks if ``block_diagonal``."""
        cov = self.gmr.gmr.conditional_covariances_
        ne = self.gmr.n_euclidean_outputs
        if not (self.block_diagonal and self.gmr.orientation and ne):
            return cov
        cov = cov.copy()
        cov[:, :ne, ne:] = 0.0
        cov[:, ne:, :ne] = 0.0
        return cov

    @property
    def kernels_(self) -> list[Kernel]:
        """The scalar kernels k_ℓ (the constructor's or the data's defaults, then the maximum-likelihood ones)."""
        return self._kernels

    @kernels_.setter
    def kernels_(self, kernels: list[Kernel]) -> None:
        self.__dict__["_kernels"] = list(kernels)

    @property
    def noise_variance_(self) -> np.ndarray:
        """The diagonal of Σ_ε, shape (n_tangent,) (constant on each block with ``isotropic_noise``)."""
        return self._noise

    @noise_variance_.setter
    def noise_variance_(self, noise: np.ndarray) -> None:
        self.__dict__["_noise"] = np.asarray(noise, dtype=float)

    # ------------------------------------------------------------------ blocks of the noise
    n_outputs = forwarded("gmr.n_tangent", "Tangent dimension of the output (the GP's output dimension).")
    n_components = forwarded("gmr.n_components", "Number of components of the mixture (one kernel each).")

    @property
    def _blocks(self) -> list[slice]:
        ne = self.gmr.n_euclidean_outputs
        blocks = [slice(0, ne)] if ne else []
        return blocks + ([slice(ne, ne + 3)] if self.gmr.orientation else [])

    @property
    def _n_noise(self) -> int:
        return len(self._blocks) if self.isotropic_noise else self.n_outputs

    def _block_means(self, v: np.ndarray) -> np.ndarray:
        return np.array([v[b].mean() for b in self._blocks])

    def _expand(self, noise: np.ndarray) -> np.ndarray:
        if not self.isotropic_noise:
            return noise
        out = np.empty(self.n_outputs)
        for b, s in zip(self._blocks, noise):
            out[b] = s
        return out

    @property
    def theta(self) -> np.ndarray:
        """The kernels' log hyperparameters, then the log noise variances (one per block or per dimension)."""
        noise = self._block_means(self.noise_variance_) if self.isotropic_noise else self.noise_variance_
        return np.concatenate([k.theta for k in self.kernels_] + [np.log(noise)])

    def _with_theta(self, theta: np.ndarray) -> PoseGMRGP:
        new = self._replace()
        sizes = np.cumsum([0] + [k.theta.size for k in self.kernels_])
        new.kernels_ = [k.with_theta(theta[a:b]) for k, a, b in zip(self.kernels_, sizes[:-1], sizes[1:])]
        new.noise_variance_ = self._expand(np.exp(theta[sizes[-1]:]))
        return new

    @property
    def lengthscales_(self) -> np.ndarray:
        """The kernels' lengthscales, shape (n_components,) (NaN for a kernel without one)."""
        return np.array([getattr(k, "lengthscale", np.nan) for k in self.kernels_])

    # ------------------------------------------------------------------ kernel pieces
    def _transports(self, p: np.ndarray | None, n: int) -> np.ndarray:
        """A_ℓ(x) = diag(I, P_ℓ(x)), shape (C, N, D, D)."""
        d = self.n_outputs
        a = np.broadcast_to(np.eye(d), (self.n_components, n, d, d)).copy()
        if p is not None:
            a[:, :, d - 3:, d - 3:] = p
        return a

    def _pose_terms(self, x: np.ndarray):
        """h (C, N), prior mean pose (N, n_outputs_pose) and A_ℓ (C, N, D, D) at checked inputs."""
        h, mean, p, _ = self.gmr.terms(x)
        return h, mean, self._transports(p, x.shape[0])

    def _points(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rows [x | h(x)ᵀ | A_ℓ(x) flattened] of the conditioning set, and the prior mean of the residual (zero)."""
        h, _, a = self._pose_terms(x)
        n = x.shape[0]
        rows = np.hstack([x, h.T, a.transpose(1, 0, 2, 3).reshape(n, -1)])
        return rows, np.zeros((n, self.n_outputs))

    def _split(self, rows: np.ndarray):
        i, c, d = self.gmr.n_inputs, self.n_components, self.n_outputs
        return rows[:, :i], rows[:, i:i + c].T, rows[:, i + c:].reshape(-1, c, d, d).transpose(1, 0, 2, 3)

    def _scalar_kernels(self, r: np.ndarray) -> np.ndarray:
        return np.stack([k.from_distance(r) for k in self.kernels_])

    def _cross_cov(self, p1: np.ndarray, p2: np.ndarray) -> np.ndarray:
        """K(x1, x2) = Σ_ℓ h_ℓ h_ℓ' k_ℓ A_ℓ(x1) Σ̂_ℓ A_ℓ(x2)ᵀ, time-major (n1 D, n2 D)."""
        x1, h1, a1 = self._split(p1)
        x2, h2, a2 = self._split(p2)
        w = self._scalar_kernels(distance(x1, x2)) * h1[:, :, None] * h2[:, None, :]
        return self._kernel(w, a1, a2)

    def _kernel(self, w: np.ndarray, a1: np.ndarray, a2: np.ndarray) -> np.ndarray:
        """Σ_ℓ A_ℓ(x1) (w_ℓ ⊗ Σ̂_ℓ) A_ℓ(x2)ᵀ for weights w (C, n1, n2)."""
        cov = self._covariances
        n1, n2, d = w.shape[1], w.shape[2], self.n_outputs
        out = np.zeros((n1, d, n2, d))
        for c in range(self.n_components):  # short axis
            s1 = a1[c] @ cov[c]  # A_ℓ(x1) Σ̂_ℓ, (n1, D, D)
            out += np.einsum("nm,nab,mcb->namc", w[c], s1, a2[c], optimize=True)
        return out.reshape(n1 * d, n2 * d)

    def _default_via_variance(self) -> np.ndarray:
        return self.noise_variance_

    def _via_scale(self) -> float:
        return float(np.diagonal(self._covariances, axis1=1, axis2=2).max())

    # ------------------------------------------------------------------ via-poses
    def _checked_via(self, x_via, y_via, via_variance) -> ViaPoints:
        """Via-poses as tangent residuals at the prior mean, their noise transported there."""
        gmr = self.gmr
        xv = as_points(float_array(x_via, "x_via"), "x_via", gmr.n_inputs, "input dimensions")
        yv = check_pose_rows(y_via, "y_via", gmr.n_outputs, gmr.orientation)
        if yv.shape[0] != xv.shape[0]:
            raise ValueError(f"y_via has {yv.shape[0]} rows but x_via has {xv.shape[0]} (one per via-pose)")
        _, mean, p, _ = gmr.terms(xv)
        resid = pose_log(yv, mean, gmr.n_euclidean_outputs) if gmr.orientation else yv - mean
        via = via_points(xv, resid, via_variance, gmr.n_inputs, self.n_outputs, self._default_via_variance())
        if gmr.orientation and via_variance is not None:  # given at the via-pose: moved to the prior mean's space
            back = transport_matrix(yv[:, -4:], mean[:, -4:])
            via = ViaPoints(via.x, via.y, rotate_tangent_block(via.via_variance, back, gmr.n_euclidean_outputs))
        return via

    def condition(self, x_via: ArrayLike, y_via: ArrayLike, via_variance: ArrayLike | None = None) -> PoseGMRGP:
        """A new model conditioned on via-poses (and on those this model holds).

        Parameters
        ----------
        x_via : array-like, shape (n_via, n_inputs)
        y_via : array-like, shape (n_via, n_outputs)
            Poses [Euclidean, quaternion (w, x, y, z)], unit quaternions of either sign.
        via_variance : None, float, array-like of shape (n_via,) or (n_via, D, D)
            Tangent noise of each via-pose (m², rad²; D = 6 for a pose), in the tangent space at the via-pose
            (transported to the prior mean's). None: the model's Σ_ε.
        """
        return ViaPointModel.condition(self, x_via, y_via, via_variance)

    def condition_residuals(self, x_via: ArrayLike, r_via: ArrayLike, via_variance: ArrayLike) -> PoseGMRGP:
        """A new model conditioned on via-points given as tangent residuals at the prior mean (what ``y_via_`` and
        ``via_variance_`` hold; :mod:`gmrgp.io` reloads a model this way).

        Parameters
        ----------
        x_via : array-like, shape (n_via, n_inputs)
        r_via : array-like, shape (n_via, D)
        via_variance : array-like, shape (n_via, D, D)
            In the tangent space of the prior mean.
        """
        r_via = as_points(float_array(r_via, "r_via"), "r_via", self.n_outputs, "tangent dimensions")
        via = via_points(x_via, r_via, via_variance, self.gmr.n_inputs, self.n_outputs, self._default_via_variance())
        return self._conditioned(*self._plan(via))

    def _posterior_at_via(self) -> tuple[np.ndarray, np.ndarray]:
        """Residual and posterior variances at the via-poses, in the tangent space of the prior mean (that of
        ``y_via_`` and ``via_variance_``)."""
        mean_r, cov_r, _ = self._residual_marginals(self.x_via_)
        return self.y_via_ - mean_r, np.einsum("iiv->vi", cov_r)

    def _condition_held(self, x_via: np.ndarray, y_via: np.ndarray, via_variance: np.ndarray) -> PoseGMRGP:
        return self.condition_residuals(x_via, y_via, via_variance)

    @property
    def pose_via_(self) -> np.ndarray | None:
        """The via-poses (n_via, n_outputs) (Exp of the residuals at the prior mean)."""
        if self.x_via_ is None:
            return None
        _, mean, _, _ = self.gmr.terms(self.x_via_)
        return self._retract(self.y_via_, mean)

    def _retract(self, r: np.ndarray, mean: np.ndarray) -> np.ndarray:
        if not self.gmr.orientation:
            return mean + r
        ne = self.gmr.n_euclidean_outputs
        if r.ndim != 2:
            return pose_exp(r, mean, ne)
        q = exp_columns(np.ascontiguousarray(r[:, ne:].T), np.ascontiguousarray(mean[:, ne:].T)).T  # Exp(r) ⊗ ŷ
        return np.hstack([mean[:, :ne] + r[:, :ne], continuous(q)])

    # ------------------------------------------------------------------ prediction
    def _fresh(self) -> None:
        GPConditioning._fresh(self)
        self._local = threading.local()
        if self.x_via_ is not None:
            self._gains()

    def _gains(self) -> None:
        """G_ℓv = h_ℓ(x_v) Σ̂_ℓ A_ℓ(x_v)ᵀ folded with L⁻¹ and α, built once per conditioned model.

        Rows k < V D of Γ_ℓv = [L⁻¹_v G_ℓvᵀ; (G_ℓv α_v)ᵀ] (V D + 1, D) give B = L⁻¹ K(x_v, x), the last row the mean
        correction. Their Euclidean columns are summed with the weights w_vℓ(x) = h_ℓ(x) k_ℓ(x, x_v) (one product,
        ``_gain_e``); their rotation columns b with the weights w_vℓ(x) P_ℓ(x)[a, b] (``_gain_r``), which carry the
        transport A_ℓ(x)ᵀ = diag(I, P_ℓ(x)ᵀ) of every component into the same product.

        When the kernel's Σ̂_ℓ and every via-pose noise are block-diagonal (position, rotation; the default
        ``block_diagonal=True`` with a scalar or block-diagonal ``via_variance``), K_vv + Σ is block-diagonal up to
        the order of its rows, so are L and L⁻¹ (exactly: their cross entries are sums of products with a zero
        factor), and B's Euclidean columns are zero on the rotation rows and its rotation columns on the position
        rows. Each column block then keeps only its own rows (``_rows_e``, ``_rows_r``): half the products, the
        same numbers, and no position–rotation terms in Bᵀ B.
        """
        xv, hv, av = self._split(self._x_obs)
        cov = self._covariances
        v, d = self.y_via_.shape
        c, ne = self.n_components, self.gmr.n_euclidean_outputs
        g = np.einsum("cv,cab,cvdb->cvad", hv, cov, av)  # (C, V, D, D)
        alpha = self._factor.alpha.reshape(v, d)
        linv = self._factor.inv.reshape(v * d, v, d)  # L⁻¹ columns by via-point
        gamma = np.concatenate([np.einsum("kve,cvae->cvka", linv, g),  # L⁻¹[:, v] G_ℓvᵀ, (C, V, V D, D)
                                np.einsum("cvad,vd->cva", g, alpha)[:, :, None]], axis=2)  # + G_ℓv α_v
        rows = np.arange(v * d + 1)
        self._rows_e = self._rows_r = rows
        self._split_blocks = False
        if self.gmr.orientation and ne:
            position = np.r_[np.arange(v * d) % d < ne, False]  # the rows of position dimensions (mean row last)
            full, pos = linv.reshape(v * d, v * d), position[:-1]
            if not (np.any(cov[:, :ne, ne:]) or np.any(full[np.ix_(pos, ~pos)]) or np.any(full[np.ix_(~pos, pos)])):
                self._rows_e, self._rows_r = rows[position | (rows == v * d)], rows[~position]
                self._split_blocks = True
        ge = gamma[:, :, self._rows_e, :ne]  # (C, V, rows_e, ne)
        self._gain_e = np.ascontiguousarray(ge.transpose(3, 2, 0, 1).reshape(ne * self._rows_e.size, c * v))
        self._gain_r = (None if not self.gmr.orientation else  # columns (v, ℓ, b)
                        np.ascontiguousarray(gamma[:, :, self._rows_r, ne:].transpose(2, 1, 0, 3)
                                             .reshape(self._rows_r.size, v * c * 3)))

    @property
    def _kernel_plan(self) -> tuple[np.ndarray | None, np.ndarray]:
        """1 / ℓ_ℓ (C, 1, 1) when every k_ℓ is the same stationary type (one vectorised call; else None) and
        k_ℓ(x, x) (C, 1), kept with the kernels they come from."""
        plan = self.__dict__.get("_kernel_plan_cache")  # not "_plan": that is ViaPointModel's method
        if plan is None or plan[0] is not self.kernels_:
            kernels = self.kernels_
            same = len({type(k) for k in kernels}) == 1 and isinstance(kernels[0], Stationary)
            inv_ls = np.array([1.0 / k.lengthscale for k in kernels])[:, None, None] if same else None
            k0 = np.array([k.from_distance(np.zeros((1, 1)))[0, 0] for k in kernels])[:, None]
            plan = self.__dict__["_kernel_plan_cache"] = (kernels, inv_ls, k0)
        return plan[1], plan[2]

    def _workspace(self, n: int) -> dict[str, np.ndarray]:
        """Scratch arrays of the marginal posterior at n points, per thread, reused across calls (fresh arrays of a
        few hundred kB page-fault on every allocation, which costs more than their arithmetic)."""
        cache = self._local.__dict__.setdefault("via", {})
        if n not in cache:
            if len(cache) > 2:
                cache.clear()
            v, c, ne = self.x_via_.shape[0], self.n_components, self.gmr.n_euclidean_outputs
            re, rr = self._rows_e.size, self._rows_r.size
            cache[n] = {"be": np.empty((ne, re, n)), "u": np.empty((v, c, 3, 3, n)), "rot": np.empty((rr, 3 * n)),
                        "w": np.empty((c, v, n)), "work": np.empty((c, v, n))}
        return cache[n]

    def _prior_scratch(self, n: int) -> dict:
        """The per-thread scratch arrays of the transported prior covariance at n points (reused, see below)."""
        cache = self._local.__dict__.setdefault("prior", {})
        if n not in cache:
            if len(cache) > 2:
                cache.clear()
            cache[n] = {}
        return cache[n]

    def _residual_marginals(self, x: np.ndarray):
        """Residual mean (N, D), covariance entry-first (D, D, N) and the prior mean pose at checked inputs.

        Small matrices are held entry-first with the points last, (rows, columns, ..., N); components and
        via-points are folded into matrix products with the gains of :meth:`_gains`: Σ_ℓ h_ℓ² A_ℓ Σ̂_ℓ A_ℓᵀ (the
        marginal of eq. 10), the mean correction Σ_ℓ A_ℓ Σ_v w_vℓ G_ℓv α_v (eq. 5) and
        B = Σ_ℓ Σ_v w_vℓ L⁻¹_v G_ℓvᵀ A_ℓᵀ, Σ −= Bᵀ B (eq. 6).
        """
        gmr = self.gmr
        h, mean_pose, pt = gmr.prior_terms(x)  # transports (3, 3, C, N)
        ne, d, n = gmr.n_euclidean_outputs, self.n_outputs, x.shape[0]
        inv_ls, k0 = self._kernel_plan
        cov = transported_sum(h * h * k0, self._covariances, pt, ne, self._prior_scratch(n))  # (D, D, N)
        if self.x_via_ is None:
            return np.zeros((n, d)), cov, mean_pose
        r = distance(self.x_via_, x)
        ws = self._workspace(n)
        if inv_ls is not None:  # one stationary kernel type: in place on the workspace
            sigma = np.multiply(r[None], self.kernels_[0].neg_scale * inv_ls, out=ws["w"])  # σ = scale r / ℓ_ℓ
            w = self.kernels_[0].profile_inplace(sigma, ws["work"])
        else:
            w = self._scalar_kernels(r)
        w *= h[:, None, :]  # h_ℓ(x) k_ℓ(x_v, x), (C, V, N)
        be = ws["be"]  # the Euclidean columns of [B | mean] on their rows, (ne, rows_e, N)
        np.matmul(self._gain_e, w.reshape(-1, n), out=be.reshape(-1, n))
        parts = [be]
        if pt is not None:  # weights w_vℓ P_ℓ[a, b] in rows (v, ℓ, b), columns (a, n)
            u = np.multiply(w.transpose(1, 0, 2)[:, :, None, None, :], pt.transpose(2, 1, 0, 3)[None], out=ws["u"])
            u = u.reshape(-1, 3 * n)  # (V C 3, 3 N)
            rot = np.matmul(self._gain_r, u, out=ws["rot"])  # one product: u is read once (blocks by via-point
            parts.append(rot.reshape(-1, 3, n).transpose(1, 0, 2))  # would skip L⁻¹'s zeros but read it V times)
        if len(parts) == 2 and self._split_blocks:  # block-diagonal: each column block on its own rows
            mean = np.vstack([parts[0][:, -1], parts[1][:, -1]]).T
            for blk, sl in zip(parts, (slice(0, ne), slice(ne, d))):
                _subtract_gram(cov[sl, sl], blk[:, :-1])  # Bᵀ B of the block
            return mean, cov, mean_pose
        b = np.concatenate(parts, axis=0)  # (D, rows, N)
        mean = np.ascontiguousarray(b[:, -1].T)
        _subtract_gram(cov, b[:, :-1])  # Bᵀ B
        return mean, cov, mean_pose

    def predict(self, x: ArrayLike, full_cov: bool = False,
                include_noise: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Mean pose and tangent covariance of the GP (prior, or posterior given its via-poses).

        Parameters
        ----------
        x : array-like, shape (n_points, n_inputs)
        full_cov : bool
            True: the joint covariance of the residual (n_points D, n_points D), time-major, in the tangent spaces
            of the prior mean (for samples); the mean is still the pose.
        include_noise : bool
            Add Σ_ε.

        Returns
        -------
        mean : ndarray, shape (n_points, n_outputs)
            [Euclidean, quaternion (w, x, y, z)], continuous signs (first row w >= 0).
        cov : ndarray, shape (n_points, D, D)
            In the tangent space at the predicted mean pose (D = 6 for a pose: position m², rotation vector rad²).
        """
        full_cov, include_noise = _checks.flag(full_cov, "full_cov"), _checks.flag(include_noise, "include_noise")
        x = as_points(float_array(x, "x"), "x", self.gmr.n_inputs, "input dimensions")
        if full_cov:
            mean_r, cov_r, prior = self._residual_joint(x)
        else:
            mean_r, cov_r, prior = self._residual_marginals(x)
        if include_noise:
            if full_cov:
                cov_r[np.diag_indices(cov_r.shape[0])] += np.tile(self.noise_variance_, x.shape[0])
            else:
                cov_r += np.diag(self.noise_variance_)[:, :, None]
        if full_cov:
            return self._retract(mean_r, prior), cov_r
        if not self.gmr.orientation:
            return prior + mean_r, cov_r.transpose(2, 0, 1).copy()
        ne = self.gmr.n_euclidean_outputs
        mean, back = _retract_back(mean_r, prior, ne)
        if ne and not np.any(cov_r[:ne, ne:]):  # block-diagonal: only the rotation block moves
            rotate_tangent_entries(cov_r[ne:, ne:], back, 0)
        else:
            cov_r = rotate_tangent_entries(cov_r, back, ne)  # to the posterior mean's tangent space
        return mean, cov_r.transpose(2, 0, 1).copy()  # a new array (cov_r may be the workspace's)

    def _residual_joint(self, x: np.ndarray):
        pts, _ = self._points(x)
        k = self._cross_cov(pts, pts)
        d = self.n_outputs
        mean = np.zeros(x.shape[0] * d)
        if self.x_via_ is not None:
            kxv = self._cross_cov(pts, self._x_obs)
            b = self._factor.inv @ kxv.T
            mean = kxv @ self._factor.alpha
            k -= b.T @ b
        _, prior, _, _ = self.gmr.terms(x)
        return mean.reshape(-1, d), 0.5 * (k + k.T), prior

    def sample(self, x: ArrayLike, n_samples: int = 1,
               random_state: int | np.random.Generator | None = None) -> np.ndarray:
        """Joint samples of the pose trajectory at x, shape (n_samples, n_points, n_outputs): Gaussian residuals in
        the tangent spaces of the prior mean, mapped by Exp."""
        n = _checks.integer(n_samples, "n_samples", minimum=1)
        rng = _checks.random_state(random_state)
        x = as_points(float_array(x, "x"), "x", self.gmr.n_inputs, "input dimensions")
        mean, cov, prior = self._residual_joint(x)
        vals, vecs = np.linalg.eigh(cov)
        root = vecs * np.sqrt(np.clip(vals, 0.0, None))
        r = mean[None] + (rng.standard_normal((n, cov.shape[0])) @ root.T).reshape(n, *mean.shape)
        return np.stack([self._retract(ri, prior) for ri in r])

    # ------------------------------------------------------------------ likelihood and fitting
    def residuals(self, x: ArrayLike, y: ArrayLike) -> np.ndarray:
        """Tangent residuals Log_ŷ(x)(y) of poses y (n, n_outputs) at the prior mean, shape (n, D)."""
        x = as_points(float_array(x, "x"), "x", self.gmr.n_inputs, "input dimensions")
        y = check_pose_rows(y, "y", self.gmr.n_outputs, self.gmr.orientation, x.shape[0])
        _, mean, _, _ = self.gmr.terms(x)
        return pose_log(y, mean, self.gmr.n_euclidean_outputs) if self.gmr.orientation else y - mean

    def _likelihood_terms(self, x: np.ndarray, resid: np.ndarray):
        data = repeated_inputs(x, resid)
        h, _, a = self._pose_terms(data.x0)
        return data, data.ybar, h[:, :, None] * h[:, None, :], a

    def _lml(self, terms, need_grad: bool = True):
        data, rbar, hh, a = terms
        w = self._scalar_kernels(data.r) * hh
        k = self._kernel(w, a, a)
        value, w4, _, noise_grad = repeated_lml(k, self.noise_variance_, data, rbar, need_grad)
        if not need_grad:
            return value, np.empty(0)
        n, d = rbar.shape
        wmat = w4.reshape(n, n, d, d)
        cov = self._covariances
        grads = []
        for c, kern in enumerate(self.kernels_):  # ½ M Σ_ij tr(A_iᵀ W_ij A_j Σ̂ᵀ) h_i h_j dk_ij
            t = np.einsum("iba,ijbc,jcd,ad->ij", a[c], wmat, a[c], cov[c], optimize=True)
            dk = kern.gradient_from_distance(data.r) * hh[c][:, :, None]
            grads.append(0.5 * data.m * (t.ravel() @ dk.reshape(n * n, -1)))
        if self.isotropic_noise:
            noise_grad = np.array([noise_grad[b].sum() for b in self._blocks])
        return value, np.concatenate(grads + [noise_grad])

    def log_marginal_likelihood(self, x: ArrayLike, y: ArrayLike,
                                eval_gradient: bool = False) -> float | tuple[float, np.ndarray]:
        """log p(residuals of the poses y | x) under the prior (see :meth:`gmrgp.GMRGP.log_marginal_likelihood`)."""
        eval_gradient = _checks.flag(eval_gradient, "eval_gradient")
        x = as_points(float_array(x, "x"), "x", self.gmr.n_inputs, "input dimensions")
        value, grad = self._lml(self._likelihood_terms(x, self.residuals(x, y)), eval_gradient)
        return (value, grad) if eval_gradient else value

    def fit(self, x: ArrayLike, y: ArrayLike, lengthscale_bounds: tuple[float, float] | None = None,
            noise_bounds: tuple[float, float] | None = None, max_iter: int = 200) -> PoseGMRGP:
        """Maximum-likelihood lengthscales and noise (L-BFGS-B) on the demonstrations' tangent residuals.

        Parameters
        ----------
        x : array-like, shape (n_points, n_inputs)
        y : array-like, shape (n_points, n_outputs)
            Poses (unit quaternions of either sign).
        lengthscale_bounds, noise_bounds
            As :meth:`gmrgp.GMRGP.fit`; None: from the data (noise: [1e-6, 1] times each block's mean residual
            variance, so the box is rotation invariant).
        """
        if self.x_via_ is not None:
            raise ValueError("fit the prior model before conditioning it on via-poses")
        x = as_points(float_array(x, "x"), "x", self.gmr.n_inputs, "input dimensions")
        resid = self.residuals(x, y)
        if self.isotropic_noise:  # the noise box per block: rotation invariant
            ls = _scales.lengthscale_bounds(x) if lengthscale_bounds is None else lengthscale_bounds
            ls = bounds_pair(ls, "lengthscale_bounds")
            if noise_bounds is None:
                noise = _scales.noise_bounds(self._block_means(_scales.output_variances(resid, "y residuals")))
            else:
                noise = np.tile(bounds_pair(noise_bounds, "noise_bounds"), (self._n_noise, 1))
            box = FitBox(np.log(ls), np.log(noise))
        else:  # per dimension: GMRGP's box and standardised objective
            box = dense.fit_box(x, resid, lengthscale_bounds, noise_bounds)
        n_kernel = self.theta.size - self._n_noise
        bounds = [tuple(box.lengthscales)] * n_kernel + [tuple(b) for b in box.noise]
        names = kernel_theta_names(self.kernels_) + [f"noise_variance_[{d}]" for d in range(self._n_noise)]
        fitted, self.fit_result_ = dense.maximise(self, self._likelihood_terms(x, resid), bounds, names, max_iter, box)
        self.kernels_, self.noise_variance_ = fitted.kernels_, fitted.noise_variance_
        return self

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state.pop("_local", None)
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._local = threading.local()

    def __repr__(self) -> str:
        via = "prior" if self.x_via_ is None else f"{self.x_via_.shape[0]} via-poses"
        return f"PoseGMRGP(n_components={self.n_components}, orientation={self.gmr.orientation}, {via})"


def _subtract_gram(cov: np.ndarray, b: np.ndarray) -> None:
    """cov −= Bᵀ B per point, in place: cov (m, m, N), the columns of B entry-first b (m, K, N); lower triangle, then
    mirrored (m (m + 1) / 2 one-axis contractions cost less than numpy's batched forms)."""
    for i in range(b.shape[0]):
        for j in range(i + 1):
            cov[i, j] -= np.einsum("kn,kn->n", b[i], b[j])
            cov[j, i] = cov[i, j]


def _retract_back(mean_r: np.ndarray, prior: np.ndarray, ne: int) -> tuple[np.ndarray, np.ndarray]:
    """The posterior mean pose [ŷ_E + r_E, Exp(r_R) ⊗ ŷ_q] (N, n_outputs, continuous signs) of residuals r (N, D) at
    the prior mean ŷ, and the transport (3, 3, N) from ŷ's tangent space to the mean's, from canonical(ŷ ⊗ m*) =
    ±Exp(r_R)* = ±(cos(|r|/2), −sin(|r|/2) r/|r|): no quaternion products (the signs of ŷ and m drop out)."""
    rv = np.ascontiguousarray(mean_r[:, ne:].T)
    cw, half = coefficients = exp_coefficients(rv)
    q = exp_columns(rv, np.ascontiguousarray(prior[:, ne:].T), coefficients).T
    sign = np.where(cw < 0, -1.0, 1.0)
    back = transport_matrix_entries(np.vstack([cw * sign, rv * (-half * sign)]))
    return np.hstack([prior[:, :ne] + mean_r[:, :ne], continuous(q)]), back


# ---------------------------------------------------------------------------------------------- one chart for planning

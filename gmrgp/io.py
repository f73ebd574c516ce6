"""Saving and loading fitted models as versioned ``.npz`` files (no pickle: loading never runs code).

File layout (format version 1): a NumPy ``.npz`` archive holding

- ``meta``: a JSON string ``{"format": "gmrgp", "version": 1, "kind": ..., ...}`` with the model's kind
  ("GaussianMixture", "GMR" or "GMRGP") and its scalar settings (``reg``; for GMRGP the kernel specs);
- float arrays ``weights`` (C,), ``means`` (C, d), ``covariances`` (C, d, d) of the mixture;
- ``in_dims`` (int array) for GMR and GMRGP;
- ``noise_variance`` (D,) for GMRGP, and when it is conditioned ``x_via`` (V, n_inputs), ``y_via`` (V, D),
  ``noise_via`` (V, D, D);
- for a fitted GMRGP, ``meta["fit_result"]``: what its fit reported (``fun``, ``success``, ``message``, ``nit``,
  ``nfev``, ``x`` and ``at_bounds``, the hyperparameters on a bound), read back as ``fit_result_`` (a
  ``scipy.optimize.OptimizeResult`` whose ``at_bounds`` is a tuple of :class:`gmrgp.BoundHit`). Files without it
  (a model built without ``fit``, or written before) load without ``fit_result_``.
- for the task-parameterized models ("TaskParameterizedGMM", "TaskParameterizedGMRGP", :mod:`gmrgp.tp`): ``means``
  (P, C, d) and ``covariances`` (P, C, d, d) in each frame's coordinates, ``n_inputs`` in the meta, and for the GP
  its kernel specs and ``noise_variance`` (P, D).
- The pose models (kinds "PoseGMM", "PoseGMR", "PoseGMRGP", :mod:`gmrgp.pose`): the mixture in tangent
  coordinates as above, ``orientations`` (C, 4) (the components' base quaternions, (w, x, y, z)) when meta's
  ``orientation`` is true, meta ``n_inputs``; for the GMR ``max_iter`` and ``tol``; for the GP the kernel specs,
  ``isotropic_noise``, ``block_diagonal`` (absent in older files: false), ``noise_variance`` (D,) and the
  via-points as tangent residuals at the prior mean (``y_via`` (V, D), ``noise_via`` (V, D, D)).

:func:`save` writes atomically (a temporary file in the same folder, fsync, ``os.replace``): a failed write leaves
the previous file as it was. It also rebuilds the model from what it is about to write, so a model that saves
loads. :func:`load` validates every field as the constructors validate their arguments and raises
:class:`ModelFileError` for anything that is not a model file this version wrote.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import numbers
import os
import uuid
import zipfile
import zlib
from collections.abc import Iterator
from typing import IO

import numpy as np
from scipy.optimize import OptimizeResult

from ._engine.dense import BoundHit
from .frames.tp import TaskParameterizedGMM, TaskParameterizedGMRGP
from .kernels import kernel_from_spec
from .models.gmm import GaussianMixture
from .models.gmr import GMR
from .models.gp import GMRGP
from .pose import PoseGMM, PoseGMR, PoseGMRGP

__all__ = ["save", "load", "atomic_write", "ModelFileError", "FORMAT_VERSION"]

FORMAT_VERSION = 1

_KINDS = {
    "GaussianMixture": {"weights", "means", "covariances"},
    "GMR": {"weights", "means", "covariances", "in_dims"},
    "GMRGP": {"weights", "means", "covariances", "in_dims", "noise_variance"},
    "TaskParameterizedGMM": {"weights", "means", "covariances"},
    "TaskParameterizedGMRGP": {"weights", "means", "covariances", "noise_variance"},
    # the pose models (gmrgp.pose): the mixture in tangent coordinates, plus the components' base quaternions
    # ``orientations`` (C, 4) when there is an orientation; meta holds ``n_inputs`` and ``orientation``
    "PoseGMM": {"weights", "means", "covariances"},
    "PoseGMR": {"weights", "means", "covariances"},
    "PoseGMRGP": {"weights", "means", "covariances", "noise_variance"},
}
_VIA = ("x_via", "y_via", "noise_via")  # optional arrays of a conditioned GMRGP (all three or none)


class ModelFileError(ValueError):
    """A model file is missing parts, corrupt, or of an unknown format or version."""


# ---------------------------------------------------------------------------------------------------- model -> file
def _model_state(model) -> tuple[dict, dict]:
    """(meta, arrays) describing ``model``: the one place that reads the models' attributes."""
    if isinstance(model, GaussianMixture):
        model.check_fitted()
        gmm, extra, meta = model, {}, {"kind": "GaussianMixture"}
    elif isinstance(model, GMR):
        gmm, extra, meta = model.gmm, {"in_dims": model.in_dims_}, {"kind": "GMR"}
    elif isinstance(model, GMRGP):
        gmm = model.gmr.gmm
        meta = {"kind": "GMRGP", "kernels": [k.spec() for k in model.kernels_]}  # fitted hyperparameters
        extra = {"in_dims": model.gmr.in_dims_, "noise_variance": model.noise_variance_}
        via = {"x_via": model.x_via_, "y_via": model.y_via_, "noise_via": model.via_variance_}  # fitted via-points
        if via["x_via"] is not None:
            extra.update(via)
        if getattr(model, "fit_result_", None) is not None:
            meta["fit_result"] = _fit_result_state(model.fit_result_)
    elif isinstance(model, (TaskParameterizedGMM, TaskParameterizedGMRGP)):
        return _tp_state(model)
    elif isinstance(model, (PoseGMM, PoseGMR, PoseGMRGP)):
        return _pose_state(model)
    else:
        raise TypeError(f"model must be a GaussianMixture, GMR, GMRGP, a pose model or a task-parameterized model, "
                        f"got {type(model).__name__}")
    meta = {"format": "gmrgp", "version": FORMAT_VERSION, **meta, "reg": gmm.reg}
    arrays = {"weights": gmm.weights_, "means": gmm.means_, "covariances": gmm.covariances_, **extra}
    return meta, {k: np.asarray(v) for k, v in arrays.items()}


def _finite_or_none(value) -> float | None:
    value = float(value)
    return value if math.isfinite(value) else None


def _fit_result_state(result) -> dict:
    """The JSON-able part of a fit's OptimizeResult (non-finite numbers as null)."""
    hits = [{"name": h.name, "side": h.side, "bound": float(h.bound), "gain": _finite_or_none(h.gain)}
            for h in getattr(result, "at_bounds", ())]
    return {"fun": _finite_or_none(result.fun), "success": bool(result.success), "message": str(result.message),
            "nit": int(getattr(result, "nit", 0)), "nfev": int(getattr(result, "nfev", 0)),
            "x": [_finite_or_none(v) for v in np.ravel(result.x)], "at_bounds": hits}


def _fit_result(state, where: str):
    """The OptimizeResult of ``meta["fit_result"]``, every field checked."""

    def number(v, what):
        if v is None:
            return float("nan")
        if isinstance(v, bool) or not isinstance(v, numbers.Real):
            raise ModelFileError(f"{where}: fit_result {what} must be a number or null, got {v!r}")
        return float(v)

    if not isinstance(state, dict) or not {"fun", "success", "message", "x", "at_bounds"} <= set(state):
        raise ModelFileError(f"{where}: 'fit_result' must be a JSON object with fun, success, message, x and "
                             f"at_bounds, got {state!r}")
    hits = state["at_bounds"]
    if not isinstance(hits, list) or not all(isinstance(h, dict) and {"name", "side", "bound"} <= set(h)
                                             and isinstance(h["name"], str) and h["side"] in ("lower", "upper")
                                             for h in hits):
        raise ModelFileError(f"{where}: fit_result at_bounds must list objects with name, side ('lower' or "
                             f"'upper') and bound, got {hits!r}")
    if not isinstance(state["x"], list) or not isinstance(state["success"], bool):
        raise ModelFileError(f"{where}: fit_result x must be a list and success a bool")
    return OptimizeResult(
        fun=number(state["fun"], "fun"), success=state["success"], message=str(state["message"]),
        nit=int(number(state.get("nit", 0), "nit")), nfev=int(number(state.get("nfev", 0), "nfev")),
        x=np.array([number(v, "x") for v in state["x"]]),
        at_bounds=tuple(BoundHit(h["name"], h["side"], number(h["bound"], "bound"), number(h.get("gain"), "gain"))
                        for h in hits))


def _tp_state(model) -> tuple[dict, dict]:
    """(meta, arrays) of a task-parameterized model."""
    gp = model if isinstance(model, TaskParameterizedGMRGP) else None
    tp = model.tpgmm if gp is not None else model
    tp.check_fitted()
    meta = {"format": "gmrgp", "version": FORMAT_VERSION, "kind": type(model).__name__, "reg": tp.reg,
            "n_inputs": tp.n_inputs}
    arrays = {"weights": tp.weights_, "means": tp.means_, "covariances": tp.covariances_}
    if gp is not None:
        gp.check_fitted()
        meta["kernels"] = [k.spec() for k in gp.kernels_]
        arrays["noise_variance"] = gp.noise_variance_
    return meta, {k: np.asarray(v) for k, v in arrays.items()}


def _build_tp(kind: str, meta: dict, data: dict, reg, where: str):
    n_inputs = meta.get("n_inputs")
    if isinstance(n_inputs, bool) or not isinstance(n_inputs, int) or n_inputs < 1:
        raise ModelFileError(f"{where}: n_inputs must be a positive integer, got {n_inputs!r}")
    tp = TaskParameterizedGMM.from_params(
        _float_array(data, "weights", 1, where), _float_array(data, "means", 3, where),
        _float_array(data, "covariances", 4, where), n_inputs=n_inputs, reg=None if reg is None else float(reg))
    if kind == "TaskParameterizedGMM":
        return tp
    specs = meta.get("kernels")
    if not isinstance(specs, list):
        raise ModelFileError(f"{where}: 'kernels' must be a JSON list of kernel specs, got {specs!r}")
    return TaskParameterizedGMRGP.from_params(tp, [_kernel_spec(s, where) for s in specs],
                                              _float_array(data, "noise_variance", 2, where))


def _pose_state(model) -> tuple[dict, dict]:
    """(meta, arrays) of a pose model: its tangent mixture, base quaternions, and for the GP its hyperparameters and
    via-points as tangent residuals at the prior mean (``y_via`` (V, D), ``noise_via`` (V, D, D))."""
    gmr = model.gmr if isinstance(model, PoseGMRGP) else model if isinstance(model, PoseGMR) else None
    pose_gmm = model if isinstance(model, PoseGMM) else gmr.gmm
    pose_gmm.check_fitted()
    gmm = pose_gmm.mixture_
    meta = {"kind": type(model).__name__, "n_inputs": pose_gmm.n_inputs, "orientation": pose_gmm.orientation}
    extra = {} if pose_gmm.orientations_ is None else {"orientations": pose_gmm.orientations_}
    if gmr is not None:
        meta.update(max_iter=gmr.max_iter, tol=gmr.tol)
    if isinstance(model, PoseGMRGP):
        meta.update(kernels=[k.spec() for k in model.kernels_], isotropic_noise=model.isotropic_noise,
                    block_diagonal=model.block_diagonal)
        extra["noise_variance"] = model.noise_variance_
        if model.x_via_ is not None:
            extra.update(x_via=model.x_via_, y_via=model.y_via_, noise_via=model.via_variance_)
    meta = {"format": "gmrgp", "version": FORMAT_VERSION, **meta, "reg": gmm.reg}
    arrays = {"weights": gmm.weights_, "means": gmm.means_, "covariances": gmm.covariances_, **extra}
    return meta, {k: np.asarray(v) for k, v in arrays.items()}


def _build_pose(meta: dict, data: dict, gmm: GaussianMixture, has_via: bool, where: str):
    """A pose model from its validated mixture and the rest of ``meta`` / ``data``."""
    kind, orientation = meta["kind"], meta.get("orientation")
    n_inputs = meta.get("n_inputs")
    if not isinstance(orientation, bool) or isinstance(n_inputs, bool) or not isinstance(n_inputs, int):
        raise ModelFileError(f"{where}: a {kind} needs a boolean 'orientation' and an integer 'n_inputs' in meta")
    if orientation != ("orientations" in data):
        raise ModelFileError(f"{where}: 'orientations' must be present exactly when meta's orientation is true")
    ori = _float_array(data, "orientations", 2, where) if orientation else None
    pose_gmm = PoseGMM.from_params(gmm, ori, n_inputs)
    if kind == "PoseGMM":
        return pose_gmm
    max_iter, tol = meta.get("max_iter", 30), meta.get("tol", 1e-13)
    gmr = PoseGMR(pose_gmm, max_iter=max_iter, tol=tol)
    if kind == "PoseGMR":
        return gmr
    specs = meta.get("kernels")
    if not isinstance(specs, list):
        raise ModelFileError(f"{where}: 'kernels' must be a JSON list of kernel specs, got {specs!r}")
    iso = meta.get("isotropic_noise")
    if not isinstance(iso, bool):
        raise ModelFileError(f"{where}: 'isotropic_noise' must be a boolean, got {iso!r}")
    block = meta.get("block_diagonal", False)  # files written before the option: the full Σ̂_ℓ
    if not isinstance(block, bool):
        raise ModelFileError(f"{where}: 'block_diagonal' must be a boolean, got {block!r}")
    noise = _float_array(data, "noise_variance", 1, where)
    model = PoseGMRGP(gmr, kernels=[_kernel_spec(s, where) for s in specs], isotropic_noise=iso,
                      noise_variance=noise, block_diagonal=block)
    if has_via:
        model = model.condition_residuals(*(_float_array(data, k, n, where) for k, n in zip(_VIA, (2, 2, 3))))
    return model


def _fsync_folder(folder: str) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:  # e.g. Windows cannot open a folder: the rename is durable enough there
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def save(model: object, path: str | os.PathLike) -> None:
    """Write a fitted GaussianMixture, GMR or GMRGP (prior or conditioned), a pose model or a task-parameterized
    model (:mod:`gmrgp.tp`) to ``path`` (.npz), atomically.

    The archive is written to a temporary file in the same folder, flushed to disk, and renamed over ``path``:
    if anything fails (disk full, interruption), ``path`` keeps its previous content and no temporary file stays.

    Raises
    ------
    TypeError
        ``model`` is not one of the three models, or ``path`` is not a path.
    NotFittedError
        The mixture is not fitted.
    ModelFileError
        The model could not be read back from what would be written (e.g. a kernel without a ``spec``).
    OSError
        The file could not be written.
    """
    if not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"path must be a str or os.PathLike, got {type(path).__name__}")
    path = os.fspath(path)
    try:
        meta, arrays = _model_state(model)
    except NotImplementedError as exc:
        raise ModelFileError(f"model cannot be saved: one of its kernels has no spec() ({exc})") from exc
    text = json.dumps(meta, allow_nan=False)
    _build(json.loads(text), arrays, "the model to save")  # a model that saves must load
    with atomic_write(path) as f:
        np.savez(f, meta=np.array(text), **arrays)


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, mode: str = "wb", encoding: str | None = None) -> Iterator[IO]:
    """Write ``path`` atomically: yield a new temporary file in the same folder; when the block ends without an
    error, fsync it, rename it over ``path`` (``os.replace``) and fsync the folder; on any error remove it.

    A failed write (disk full, an exception in the block) leaves the previous file at ``path`` as it was, and no
    temporary file behind. The file gets the permissions of a newly created file (the umask applies).

    Parameters
    ----------
    path : str or os.PathLike
    mode : {"wb", "w"}
    encoding : str, optional
        For ``mode="w"`` (default UTF-8).
    """
    if mode not in ("wb", "w"):
        raise ValueError(f"mode must be 'wb' or 'w', got {mode!r}")
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    tmp = os.path.join(folder, f".{os.path.basename(path)}.{uuid.uuid4().hex}.tmp")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0), 0o666)
    except OSError as exc:
        raise _named(path, exc) from None
    try:
        with os.fdopen(fd, mode, encoding=(encoding or "utf-8") if mode == "w" else None) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        if isinstance(exc, OSError):
            raise _named(path, exc) from None
        raise
    _fsync_folder(folder)


def _named(path: str, exc: OSError) -> OSError:
    """``exc`` (raised writing the temporary file of ``path``, or renaming it) as the same kind of OSError naming
    ``path``, the file the caller asked for, not the temporary file (an implementation detail)."""
    if exc.errno is None:
        return exc
    err = OSError(exc.errno, exc.strerror, path)  # the errno's subclass (FileNotFoundError, PermissionError, ...)
    return err if isinstance(err, type(exc)) else exc


# ---------------------------------------------------------------------------------------------------- file -> model
def _read_archive(path: str) -> dict[str, np.ndarray]:
    with open(path, "rb") as f:  # a missing or unreadable file is an OSError, as for open()
        raw = f.read()
    if raw[:6] == b"\x93NUMPY":
        raise ModelFileError(f"{path!r} is a single .npy array, not a gmrgp model file (.npz archive written by save)")
    if raw[:4] != b"PK\x03\x04":
        raise ModelFileError(f"{path!r} is not a readable gmrgp model file: not an .npz (zip) archive")
    try:
        with np.load(io.BytesIO(raw), allow_pickle=False) as archive:
            return {name: archive[name] for name in archive.files}
    except ValueError as exc:  # numpy refuses object (pickled) arrays when allow_pickle=False
        raise ModelFileError(f"{path!r} holds a pickled object array, which gmrgp never writes: {exc}") from exc
    except (OSError, EOFError, zipfile.BadZipFile, zlib.error, KeyError) as exc:
        raise ModelFileError(f"{path!r} is not a readable gmrgp model file (truncated or corrupt): {exc}") from exc


def _meta(data: dict, where: str) -> dict:
    if "meta" not in data:
        raise ModelFileError(f"{where} is corrupt or incomplete: it has no 'meta' entry (arrays {sorted(data)})")
    raw = data["meta"]
    if raw.ndim != 0 or raw.dtype.kind != "U":
        raise ModelFileError(f"{where}: 'meta' must be a JSON string, got an array of {raw.dtype} shape {raw.shape}")
    try:
        meta = json.loads(str(raw))
    except json.JSONDecodeError as exc:
        raise ModelFileError(f"{where}: 'meta' is not valid JSON ({exc})") from exc
    if not isinstance(meta, dict):
        raise ModelFileError(f"{where}: 'meta' must be a JSON object, got {type(meta).__name__}")
    if meta.get("format") != "gmrgp":
        raise ModelFileError(f"{where} is not a gmrgp model file (format {meta.get('format')!r})")
    version = meta.get("version")
    if isinstance(version, bool) or not isinstance(version, int):
        raise ModelFileError(f"{where}: model file version must be an integer, got {version!r}")
    if version != FORMAT_VERSION:
        newer = " (written by a newer gmrgp: upgrade gmrgp)" if version > FORMAT_VERSION else ""
        raise ModelFileError(
            f"{where}: model file version {version} is not supported{newer}; this gmrgp reads {FORMAT_VERSION}"
        )
    return meta


def _float_array(data: dict, name: str, ndim: int, where: str) -> np.ndarray:
    a = data[name]
    if a.dtype.kind != "f" or a.ndim != ndim:
        raise ModelFileError(f"{where}: {name!r} must be a {ndim}-D float array, got {a.dtype} shape {a.shape}")
    return a


def _kernel_spec(spec, where: str, depth: int = 0):
    """The spec's structure (JSON objects all the way down); the values are checked by the kernels' constructors."""
    if not isinstance(spec, dict):
        raise ModelFileError(f"{where}: a kernel spec must be a JSON object, got {type(spec).__name__} {spec!r}")
    if depth > 32:
        raise ModelFileError(f"{where}: kernel specs nest too deeply")
    if "lengthscale" in spec:
        ls = spec["lengthscale"]
        if isinstance(ls, bool) or not isinstance(ls, numbers.Real) or not (math.isfinite(ls) and ls > 0):
            raise ModelFileError(f"{where}: kernel lengthscale must be a positive finite number, got {ls!r}")
    if "kernels" in spec:
        parts = spec["kernels"]
        if not isinstance(parts, list) or len(parts) != 2:
            raise ModelFileError(f"{where}: a sum or product kernel spec must list 2 kernels, got {parts!r}")
        for part in parts:
            _kernel_spec(part, where, depth + 1)
    try:
        return kernel_from_spec(spec)
    except (KeyError, TypeError, ValueError) as exc:
        raise ModelFileError(f"{where}: invalid kernel spec {spec!r} ({exc})") from exc


def _build(meta: dict, data: dict, where: str) -> GaussianMixture | GMR | GMRGP:
    """The model described by ``meta`` and the arrays ``data``, every field validated."""
    kind = meta.get("kind")
    if not isinstance(kind, str) or kind not in _KINDS:
        raise ModelFileError(f"{where}: unknown model kind {kind!r} (expected one of {sorted(_KINDS)})")
    names = set(data) - {"meta"}
    has_via = bool(names & set(_VIA))
    expected = _KINDS[kind] | (set(_VIA) if kind in ("GMRGP", "PoseGMRGP") and has_via else set())
    if kind.startswith("Pose") and meta.get("orientation") is True:
        expected = expected | {"orientations"}
    if names != expected:
        missing, extra = sorted(expected - names), sorted(names - expected)
        raise ModelFileError(f"{where} is corrupt or incomplete for a {kind}: missing {missing}, unexpected {extra}")
    reg = meta.get("reg", 1e-8)  # files before the relative default hold a number
    if reg is not None and (isinstance(reg, bool) or not isinstance(reg, numbers.Real)
                            or not (math.isfinite(reg) and reg >= 0)):
        raise ModelFileError(f"{where}: reg must be null or a non-negative finite number, got {reg!r}")
    try:
        if kind.startswith("TaskParameterized"):
            return _build_tp(kind, meta, data, reg, where)
        gmm = GaussianMixture.from_params(
            _float_array(data, "weights", 1, where), _float_array(data, "means", 2, where),
            _float_array(data, "covariances", 3, where), reg=None if reg is None else float(reg),
        )
        if kind == "GaussianMixture":
            return gmm
        if kind.startswith("Pose"):
            return _build_pose(meta, data, gmm, has_via, where)
        in_dims = data["in_dims"]
        if in_dims.dtype.kind not in "iu" or in_dims.ndim != 1:
            raise ModelFileError(f"{where}: 'in_dims' must be a 1-D integer array, got {in_dims.dtype} {in_dims!r}")
        gmr = GMR(gmm, in_dims.tolist())
        if kind == "GMR":
            return gmr
        specs = meta.get("kernels")
        if not isinstance(specs, list):
            raise ModelFileError(f"{where}: 'kernels' must be a JSON list of kernel specs, got {specs!r}")
        kernels = [_kernel_spec(s, where) for s in specs]
        model = GMRGP(gmr, noise_variance=_float_array(data, "noise_variance", 1, where), kernels=kernels)
        if "fit_result" in meta:
            model.fit_result_ = _fit_result(meta["fit_result"], where)
        if has_via:
            model = model.condition(*(_float_array(data, k, n, where) for k, n in zip(_VIA, (2, 2, 3))))
        return model
    except (ValueError, TypeError) as exc:
        if isinstance(exc, ModelFileError):
            raise
        raise ModelFileError(f"{where} holds an invalid {kind}: {exc}") from exc


def load(path: str | os.PathLike) -> GaussianMixture | GMR | GMRGP:
    """Read a model written by :func:`save`.

    Raises
    ------
    TypeError
        ``path`` is not a path.
    OSError
        The file does not exist or cannot be read (``FileNotFoundError``, ``PermissionError``, ...).
    ModelFileError
        Anything in the file that :func:`save` would not have written: another file type (a ``.npy`` array, text),
        a truncated archive, a pickled object array, meta that is not a JSON object, another format, a future
        version, an unknown kind, missing or extra arrays, or a field its constructor rejects (a negative or NaN
        ``reg``, fractional ``in_dims``, a covariance that is not positive definite, a malformed kernel spec).
    """
    if not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"path must be a str or os.PathLike, got {type(path).__name__}")
    path = os.fspath(path)
    data = _read_archive(path)
    return _build(_meta(data, repr(path)), data, repr(path))

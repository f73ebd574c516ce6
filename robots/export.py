"""Plans as files for a real robot: a time-indexed, versioned reference with its stiffness and damping.

A Cartesian impedance controller on a real arm (franky's ``CartesianImpedanceTrackingMotion``, panda-python's
``CartesianImpedance``, the ROS Cartesian impedance controllers) takes, at its own rate, a reference pose and a
stiffness and damping. :class:`PlanFile` is that stream: times at a chosen rate, the reference (any number of pose
columns: 3 positions now, more when the orientation is planned too), and a k × k stiffness and damping per time
(3 × 3 for a position plan, 6 × 6 for a full pose; nothing here depends on k). Files:

- ``.npz``: arrays ``t`` (n,), ``pose`` (n, p), ``stiffness`` (n, k, k), ``damping`` (n, k, k), and ``meta``, a JSON
  string ``{"format": "gmrgp-plan", "version": 1, "pose_names": [...], "stiffness_unit": ..., ...}``;
- ``.csv``: comment lines ``# gmrgp-plan version 1`` and ``# {meta as JSON}``, a header ``t, <pose names>, K_ij...,
  D_ij...`` (row-major) and one row per time.

:func:`read_plan_file` validates what it reads (format, version, shapes, a uniform increasing time, finite values,
symmetric positive semi-definite stiffness and damping) and raises :class:`PlanFileError` naming the file and the
field. The LQR's stiffness K_p is not symmetric in general (a coupled precision); controllers take symmetric
matrices, so :func:`plan_file` exports the symmetric part and records the largest relative size of the part it
dropped (``meta["dropped_asymmetry"]``).

Units: the plan's gains are accelerations per metre (1/s²) and per m/s (1/s). A controller wants N/m and N s/m:
pass the task-space mass Λ (kg; a number, or the simulated ``log.task_inertia`` along the path) as ``inertia``.
The operational-space controller renders Λ K̄ (K̄ the symmetric part of the gain), which is not symmetric when Λ
and K̄ have different axes; the file holds the symmetric matrix with the same eigenvalues, Λ^{1/2} K̄ Λ^{1/2}
(congruent, so positive semi-definite with K̄; equal to Λ K̄ when they commute, e.g. a scalar mass).

The controllers smooth a new stiffness with a first-order filter of time constant τ (franky: 0.1 s by default;
franka_ros's example controller: the update x ← 0.005 x_target + 0.995 x every 1 ms, τ ≈ 0.2 s).
:func:`first_order_filter` applies that filter to the exported profile (exact for a profile held between samples)
and :func:`filter_deviation` reports the largest deviation it causes, relative to the profile's largest value.
"""

from __future__ import annotations

import io
import json
import os
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from ._checks import as_array, positive
from ._files import atomic_write
from .plan import CartesianPlan
from .rotations import quaternion_from_rotation

__all__ = ["PLAN_FORMAT_VERSION", "PlanFile", "PlanFileError", "filter_deviation", "first_order_filter",
           "plan_file", "read_plan_file", "write_plan_file"]

PLAN_FORMAT_VERSION = 1
_FORMAT = "gmrgp-plan"
_SYM_RTOL = 1e-9
_TIME_RTOL = 1e-6


class PlanFileError(ValueError):
    """A plan file is malformed, of another format or version, or holds invalid values."""


@dataclass(frozen=True, repr=False)
class PlanFile:
    """A plan sampled at a fixed rate, as a controller takes it (module notes).

    Attributes
    ----------
    t : ndarray, shape (n,)
        Times, s, uniformly spaced at ``1 / rate``.
    pose : ndarray, shape (n, p)
        Reference, one column per name of ``pose_names`` (m for positions).
    stiffness, damping : ndarray, shape (n, k, k)
        Symmetric positive semi-definite gains at each time.
    pose_names : tuple of str
    stiffness_unit, damping_unit : str
        "1/s^2" and "1/s" (acceleration gains), or "N/m" and "N s/m" after multiplying by a task inertia.
    meta : dict
        Everything else the file records (``rate``, ``frame``, ``dropped_asymmetry``, ...).
    """

    t: np.ndarray
    pose: np.ndarray
    stiffness: np.ndarray
    damping: np.ndarray
    pose_names: tuple[str, ...]
    stiffness_unit: str
    damping_unit: str
    meta: dict = field(default_factory=dict)

    @property
    def rate(self) -> float:
        """Samples per second."""
        return float(1.0 / np.mean(np.diff(self.t)))

    def __repr__(self) -> str:
        k = self.stiffness.shape[1]
        tr = np.trace(self.stiffness, axis1=1, axis2=2) / k
        return (f"PlanFile({self.t.size} samples at {self.rate:g} Hz, t = {self.t[0]:g}..{self.t[-1]:g} s, pose "
                f"{list(self.pose_names)}, {k}x{k} stiffness {tr.min():.3g}..{tr.max():.3g} {self.stiffness_unit})")


def _check_gains(K: np.ndarray, name: str, where: str) -> None:
    scale = max(float(np.abs(K).max(initial=0.0)), 1e-300)
    if not np.isfinite(K).all():
        raise PlanFileError(f"{where}: {name} holds non-finite values")
    if np.abs(K - np.swapaxes(K, 1, 2)).max(initial=0.0) > _SYM_RTOL * scale:
        raise PlanFileError(f"{where}: {name} is not symmetric")
    low = np.linalg.eigvalsh(K)[:, 0]
    if (low < -1e-9 * scale).any():
        i = int(np.argmin(low))
        raise PlanFileError(f"{where}: {name}[{i}] is not positive semi-definite (eigenvalue {low[i]:.3g})")


def _validated(t, pose, stiffness, damping, meta: dict, where: str) -> PlanFile:
    """The PlanFile of the arrays and meta, every field checked (PlanFileError naming ``where`` and the field)."""
    if meta.get("format") != _FORMAT:
        raise PlanFileError(f"{where} is not a gmrgp plan file (format {meta.get('format')!r})")
    version = meta.get("version")
    if isinstance(version, bool) or not isinstance(version, int):
        raise PlanFileError(f"{where}: version must be an integer, got {version!r}")
    if version != PLAN_FORMAT_VERSION:
        newer = " (written by a newer version: upgrade)" if version > PLAN_FORMAT_VERSION else ""
        raise PlanFileError(f"{where}: plan file version {version} is not supported{newer}; this reads "
                            f"{PLAN_FORMAT_VERSION}")
    names = meta.get("pose_names")
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise PlanFileError(f"{where}: pose_names must be a list of names, got {names!r}")
    t, pose, K, D = (np.asarray(a, dtype=float) for a in (t, pose, stiffness, damping))
    n = t.shape[0] if t.ndim == 1 else -1
    if n < 2:
        raise PlanFileError(f"{where}: t must be 1-D with at least 2 times, got shape {t.shape}")
    if pose.shape != (n, len(names)):
        raise PlanFileError(f"{where}: pose has shape {pose.shape}, expected ({n}, {len(names)}) (pose_names)")
    k = K.shape[1] if K.ndim == 3 else -1
    if K.shape != (n, k, k) or D.shape != (n, k, k):
        raise PlanFileError(f"{where}: stiffness and damping must be ({n}, k, k), got {K.shape} and {D.shape}")
    if not (np.isfinite(t).all() and np.isfinite(pose).all()):
        raise PlanFileError(f"{where}: t or pose holds non-finite values")
    steps = np.diff(t)
    dt = float(steps.mean())
    if not dt > 0 or np.abs(steps - dt).max() > _TIME_RTOL * dt:
        raise PlanFileError(f"{where}: t must increase with a uniform step (max deviation "
                            f"{np.abs(steps - dt).max():.3g} s from {dt:.6g} s)")
    _check_gains(K, "stiffness", where)
    _check_gains(D, "damping", where)
    units = (meta.get("stiffness_unit"), meta.get("damping_unit"))
    if units not in (("1/s^2", "1/s"), ("N/m", "N s/m")):
        raise PlanFileError(f"{where}: units must be ('1/s^2', '1/s') or ('N/m', 'N s/m'), got {units}")
    return PlanFile(t, pose, K, D, tuple(names), units[0], units[1], dict(meta))


def plan_file(plan: CartesianPlan, rate: float = 1000.0, *, inertia: float | ArrayLike | None = None,
              frame: str = "base", duration: float | None = None) -> PlanFile:
    """A CartesianPlan sampled at ``rate`` (Hz) as a :class:`PlanFile`.

    The reference is the plan's (its cubic interpolation between samples), the gains those held over each plan
    interval (:meth:`CartesianPlan.sample`), symmetrised (module notes). A pose plan (with ``rotation``) adds the
    reference orientation as a unit quaternion (``qw, qx, qy, qz``) and has 6 × 6 gains.

    Parameters
    ----------
    plan : CartesianPlan
    rate : float, default 1000
        Samples per second (a real Franka runs at 1 kHz).
    inertia : float or array-like of shape (k, k) or (n, k, k), optional
        Task-space mass (kg) multiplying the gains, e.g. the simulated ``log.task_inertia`` (one per sample at the
        same rate; k = 3, or 6 for a pose plan with a 6 × 6 task inertia): then the file is in N/m and N s/m.
        Without it, 1/s² and 1/s.
    frame : str, default "base"
        The frame of the reference, recorded in ``meta``.
    duration : float, optional
        Seconds to export (default: the plan's).

    Returns
    -------
    PlanFile
    """
    if not isinstance(plan, CartesianPlan):
        raise TypeError(f"plan must be a robots.CartesianPlan (use CartesianPlan.from_lqr), got {type(plan).__name__}")
    rate = positive(rate, "rate")
    if not isinstance(frame, str):
        raise TypeError(f"frame must be a str, got {type(frame).__name__}")
    duration = plan.duration if duration is None else positive(duration, "duration")
    n = int(np.floor(duration * rate + 1e-9)) + 1
    t = plan.times[0] + np.arange(n) / rate
    s = plan.sample(t)
    K, D = s.stiffness, s.damping
    k = K.shape[1]  # 3 for a position plan, 6 for a pose plan
    sym_K, sym_D = 0.5 * (K + np.swapaxes(K, 1, 2)), 0.5 * (D + np.swapaxes(D, 1, 2))
    dropped = max(float(np.abs(K - sym_K).max() / max(np.abs(K).max(), 1e-300)),
                  float(np.abs(D - sym_D).max() / max(np.abs(D).max(), 1e-300)))
    if inertia is not None:
        m = np.asarray(inertia, dtype=float)
        if m.ndim == 0:
            root = np.sqrt(positive(float(m), "inertia")) * np.eye(k)
        else:
            m = as_array(m, (k, k) if m.ndim == 2 else (n, k, k), "inertia", f"kg: one ({k}, {k}) or one per sample")
            vals, vecs = np.linalg.eigh(0.5 * (m + np.swapaxes(m, -1, -2)))
            if (vals <= 0).any():
                raise ValueError("inertia must be symmetric positive definite")
            root = (vecs * np.sqrt(vals)[..., None, :]) @ np.swapaxes(vecs, -1, -2)  # Λ^{1/2}
        sym_K, sym_D = root @ sym_K @ root, root @ sym_D @ root  # congruent: the spectrum of Λ K̄
    units = ("1/s^2", "1/s") if inertia is None else ("N/m", "N s/m")
    pose, names = s.position, ["x", "y", "z"]
    if s.rotation is not None:  # a pose plan: the reference rotation as a unit quaternion (w, x, y, z)
        pose, names = np.column_stack([pose, quaternion_from_rotation(s.rotation)]), names + ["qw", "qx", "qy", "qz"]
    meta = {"format": _FORMAT, "version": PLAN_FORMAT_VERSION, "pose_names": names, "rate": rate,
            "frame": frame, "stiffness_unit": units[0], "damping_unit": units[1], "dropped_asymmetry": dropped}
    return _validated(t, pose, sym_K, sym_D, meta, "the plan to export")


def _k_names(prefix: str, k: int) -> list[str]:
    return [f"{prefix}{i}{j}" for i in range(k) for j in range(k)]


def write_plan_file(plan: PlanFile, path: str | os.PathLike) -> None:
    """Write a :class:`PlanFile` to ``path`` (.npz or .csv, by the extension), atomically (module notes).

    Any :class:`PlanFile` can be written, whatever its number of pose columns and the size k of its gains (a
    6 × 6 pose plan as well as a 3 × 3 position plan); it is validated as :func:`read_plan_file` validates, so a
    file that is written reads back (PlanFileError otherwise).
    """
    if not isinstance(plan, PlanFile):
        raise TypeError(f"plan must be a robots.export.PlanFile (see plan_file), got {type(plan).__name__}")
    if not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"path must be a str or os.PathLike, got {type(path).__name__}")
    path = os.fspath(path)
    ext = os.path.splitext(path)[1].lower()
    meta = {**plan.meta, "format": _FORMAT, "version": PLAN_FORMAT_VERSION, "pose_names": list(plan.pose_names),
            "stiffness_unit": plan.stiffness_unit, "damping_unit": plan.damping_unit}
    plan = _validated(plan.t, plan.pose, plan.stiffness, plan.damping, meta, "the plan to write")  # writes what loads
    text = json.dumps(meta, allow_nan=False)
    if ext == ".npz":
        with atomic_write(path, "wb") as f:
            np.savez(f, meta=np.array(text), t=plan.t, pose=plan.pose, stiffness=plan.stiffness,
                     damping=plan.damping)
    elif ext == ".csv":
        k = plan.stiffness.shape[1]
        header = ["t", *plan.pose_names, *_k_names("K", k), *_k_names("D", k)]
        table = np.column_stack([plan.t, plan.pose, plan.stiffness.reshape(len(plan.t), -1),
                                 plan.damping.reshape(len(plan.t), -1)])
        buf = io.StringIO()
        np.savetxt(buf, table, delimiter=",", fmt="%.17g", header=",".join(header), comments="")
        with atomic_write(path, "w") as f:
            f.write(f"# {_FORMAT} version {PLAN_FORMAT_VERSION}\n# {text}\n")
            f.write(buf.getvalue())
    else:
        raise ValueError(f"path must end in .npz or .csv, got {path!r}")


def read_plan_file(path: str | os.PathLike) -> PlanFile:
    """Read and validate a plan file written by :func:`write_plan_file` (PlanFileError naming the file)."""
    if not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"path must be a str or os.PathLike, got {type(path).__name__}")
    path = os.fspath(path)
    where = repr(path)
    ext = os.path.splitext(path)[1].lower()
    try:
        if ext == ".npz":
            with np.load(path, allow_pickle=False) as f:
                data = {k: f[k] for k in f.files}
            missing = sorted({"meta", "t", "pose", "stiffness", "damping"} - set(data))
            if missing:
                raise PlanFileError(f"{where}: missing arrays {missing}")
            meta = json.loads(str(data["meta"]))
            arrays = data["t"], data["pose"], data["stiffness"], data["damping"]
        elif ext == ".csv":
            with open(path, encoding="utf-8") as f:
                first, second, header = f.readline(), f.readline(), f.readline()
                body = f.read()
            if not first.startswith(f"# {_FORMAT} version"):
                raise PlanFileError(f"{where} is not a gmrgp plan file (first line {first.strip()!r})")
            meta = json.loads(second[1:].strip())
            table = np.loadtxt(io.StringIO(body), delimiter=",", ndmin=2)
            names = meta.get("pose_names") if isinstance(meta, dict) else None
            p = len(names) if isinstance(names, list) else 0
            cols = header.strip().split(",")
            k = int(round(np.sqrt((len(cols) - 1 - p) / 2)))
            if len(cols) != 1 + p + 2 * k * k or table.shape[1] != len(cols):
                raise PlanFileError(f"{where}: {len(cols)} header columns and {table.shape[1]} data columns do not "
                                    f"make t, {p} pose columns and two k x k gains")
            n = table.shape[0]
            arrays = (table[:, 0], table[:, 1:1 + p], table[:, 1 + p:1 + p + k * k].reshape(n, k, k),
                      table[:, 1 + p + k * k:].reshape(n, k, k))
        else:
            raise ValueError(f"path must end in .npz or .csv, got {path!r}")
    except (json.JSONDecodeError, OSError, ValueError) as exc:
        if isinstance(exc, (PlanFileError, FileNotFoundError)) or type(exc) is ValueError and "must end" in str(exc):
            raise
        raise PlanFileError(f"{where} is not a readable plan file: {exc}") from exc
    if not isinstance(meta, dict):
        raise PlanFileError(f"{where}: meta must be a JSON object")
    return _validated(*arrays, meta, where)


def first_order_filter(values: ArrayLike, dt: float, time_constant: float, initial: ArrayLike | None = None
                       ) -> np.ndarray:
    """A profile low-passed as a controller does: τ ẏ = x − y, exactly for x held over each step.

    y_{i+1} = y_i + α (x_{i+1} − y_i), α = 1 − exp(−dt / τ) (the update x ← c x_target + (1 − c) x of the
    controllers, with c = α), starting at ``initial`` (default: the first value, as when the controller starts on
    the plan's first stiffness).

    Parameters
    ----------
    values : array-like, shape (n, ...)
        The profile, time first.
    dt, time_constant : float
        Sample step and τ, s.
    initial : array-like, shape (...), optional

    Returns
    -------
    ndarray, shape (n, ...)
    """
    x = np.asarray(values, dtype=float)
    dt, tau = positive(dt, "dt"), positive(time_constant, "time_constant")
    alpha = 1.0 - np.exp(-dt / tau)
    y = np.empty_like(x)
    y[0] = x[0] if initial is None else np.asarray(initial, dtype=float)
    for i in range(1, x.shape[0]):  # a recursion in time (scipy.signal.lfilter would do it; robots needs no scipy)
        y[i] = y[i - 1] + alpha * (x[i] - y[i - 1])
    return y


def filter_deviation(plan: PlanFile, time_constant: float) -> dict:
    """What a controller's first-order smoothing (τ = ``time_constant``) does to the exported stiffness.

    Returns
    -------
    dict
        ``max_deviation`` (the largest entry of |K_filtered − K| over time, in the file's unit),
        ``relative`` (that over the largest entry of |K|), ``t_s`` (when), and ``time_constant_s``.
    """
    dt = 1.0 / plan.rate
    filtered = first_order_filter(plan.stiffness, dt, time_constant)
    dev = np.abs(filtered - plan.stiffness).reshape(len(plan.t), -1).max(axis=1)
    i = int(np.argmax(dev))
    return {"max_deviation": float(dev[i]), "relative": float(dev[i] / np.abs(plan.stiffness).max()),
            "t_s": float(plan.t[i]), "time_constant_s": float(time_constant)}

"""Plans as files for a real robot: a time-indexed, versioned reference with its stiffness and damping.

A Cartesian impedance controller on a real arm (franky's ``CartesianImpedanceTrackingMotion``, panda-python's
``CartesianImpedance``, the ROS Cartesian impedance controllers) takes, at its own rate, a reference pose and a
stiffness and damping. :class:`PlanFile` is that stream: times at a chosen rate, the reference (any number of pose
columns: 3 positions now, more when the orientation is planned too), and a k × k stiffness and damping per time
(3 × 3 for a position plan, 6 × 6 for a full pose; nothing here depends on k). Files:

- ``.npz``: arrays ``t`` (n,), ``pose`` (n, p), ``stiffness`` (n, k, k), ``damping`` (n, k, k), and ``meta``, a JSON
  string ``{"format": "gmrgp-plan", "version": 2, "pose_names": [...], "stiffness_unit": ..., "n_samples": n,
  "sha256": ..., ...}``;
- ``.csv``: comment lines ``# gmrgp-plan`` and ``# {meta as JSON}``, a header ``t, <pose names>, K_ij...,
  D_ij...`` (row-major) and one row per time.

The version is the one field ``meta["version"]`` (version 1 CSV files also carried it on their first line,
``# gmrgp-plan version 1``: both must agree). Since version 2 ``meta`` records the number of samples
``n_samples`` and ``sha256``, the SHA-256 of the metadata without it (JSON, sorted keys) followed by the arrays as
little-endian float64 (t, pose, stiffness, damping): a file cut at a row boundary, or edited, no longer matches and
is refused (17 significant digits in the CSV give the same float64 back). Version 1 files read as before.

:func:`read_plan_file` validates what it reads (format, version, shapes, a uniform increasing time, finite values,
symmetric positive semi-definite stiffness and damping, then the row count and the checksum) and raises
:class:`PlanFileError` naming the file and the field. The LQR's stiffness K_p is not symmetric in general (a
coupled precision); controllers take symmetric matrices, so :func:`plan_file` exports the symmetric part and
records the largest relative size of the part it dropped (``meta["dropped_asymmetry"]``).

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

import hashlib
import io
import json
import os
import zipfile
import zlib
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from ._checks import as_array, positive
from ._files import atomic_write
from .plan import CartesianPlan
from .rotations import quaternion_from_rotation

__all__ = ["PLAN_FORMAT_VERSION", "PlanFile", "PlanFileError", "filter_deviation", "first_order_filter",
           "plan_file", "read_plan_file", "write_plan_file"]

PLAN_FORMAT_VERSION = 2
_READABLE_VERSIONS = (1, 2)  # version 1: no row count, no checksum
_FORMAT = "gmrgp-plan"
_SEALS = ("n_samples", "sha256")  # what the writer computes: never taken from a PlanFile's meta
_SYM_RTOL = 1e-9
_TIME_RTOL = 1e-6
_MAX_SAMPLES = 1e8  # a file of more samples than this (27 h at 1 kHz) is a wrong rate or duration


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
        eig = np.linalg.eigvalsh(self.stiffness)  # the range the controller renders, over every sample and axis
        return (f"PlanFile({self.t.size} samples at {self.rate:g} Hz, t = {self.t[0]:g}..{self.t[-1]:g} s, pose "
                f"{list(self.pose_names)}, {k}x{k} stiffness eigenvalues {eig.min():.3g}..{eig.max():.3g} "
                f"{self.stiffness_unit})")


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
    if version not in _READABLE_VERSIONS:
        newer = " (written by a newer version: upgrade)" if version > PLAN_FORMAT_VERSION else ""
        raise PlanFileError(f"{where}: plan file version {version} is not supported{newer}; this reads "
                            f"{', '.join(map(str, _READABLE_VERSIONS))}")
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
    if duration * rate > _MAX_SAMPLES:
        raise ValueError(f"rate={rate:g} Hz over duration={duration:g} s gives {duration * rate:.3g} samples, more "
                         f"than {_MAX_SAMPLES:.0e}: lower the rate or the duration")
    n = int(np.floor(duration * rate + 1e-9)) + 1
    t = plan.times[0] + np.arange(n) / rate
    s = plan.sample(t)
    K, D = s.stiffness, s.damping
    k = K.shape[1]  # 3 for a position plan, 6 for a pose plan
    sym_K, sym_D = 0.5 * (K + np.swapaxes(K, 1, 2)), 0.5 * (D + np.swapaxes(D, 1, 2))
    dropped = max(float(np.abs(K - sym_K).max() / max(np.abs(K).max(), 1e-300)),
                  float(np.abs(D - sym_D).max() / max(np.abs(D).max(), 1e-300)))
    if inertia is not None:
        if np.ndim(inertia) == 0:  # a number (a str or an object: TypeError naming inertia)
            root = np.sqrt(positive(inertia, "inertia")) * np.eye(k)
        else:
            m = as_array(inertia, (k, k) if np.ndim(inertia) == 2 else (n, k, k), "inertia",
                         f"kg: one ({k}, {k}) or one per sample")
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


def _checksum(meta: dict, arrays) -> str:
    """SHA-256 of ``meta`` without its checksum (JSON, sorted keys) and the arrays as little-endian float64."""
    h = hashlib.sha256(json.dumps({k: v for k, v in meta.items() if k != "sha256"}, sort_keys=True,
                                  allow_nan=False).encode())
    for a in arrays:
        h.update(np.ascontiguousarray(a, dtype="<f8").tobytes())
    return h.hexdigest()


def _check_seal(meta: dict, arrays, where: str) -> None:
    """The row count and checksum of a version-2 file (module notes); version 1 files have neither."""
    if meta["version"] < 2:
        return
    n, digest = meta.get("n_samples"), meta.get("sha256")
    if isinstance(n, bool) or not isinstance(n, int) or not isinstance(digest, str):
        raise PlanFileError(f"{where}: a version {meta['version']} plan file records n_samples (an integer) and "
                            f"sha256 (a string) in its metadata, got {n!r} and {digest!r}")
    rows = len(arrays[0])
    if rows != n:
        raise PlanFileError(f"{where}: holds {rows} samples but records n_samples={n}: the file is truncated or "
                            f"rows were added")
    if _checksum(meta, arrays) != digest:
        raise PlanFileError(f"{where}: the checksum (sha256) does not match the contents: the file was edited or "
                            "damaged after it was written (write edited plans with write_plan_file)")


def _check_field_types(plan: PlanFile) -> None:
    """TypeError naming the field of a PlanFile built by hand with a value of the wrong type."""
    for name in ("t", "pose", "stiffness", "damping"):
        value = getattr(plan, name)
        try:
            np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            raise TypeError(f"plan.{name} must be an array of numbers, got {type(value).__name__}") from None
    names = plan.pose_names
    if isinstance(names, str) or not isinstance(names, (tuple, list)) or not all(isinstance(n, str) for n in names):
        raise TypeError(f"plan.pose_names must be a tuple of str, got {names!r}")
    for name in ("stiffness_unit", "damping_unit"):
        if not isinstance(getattr(plan, name), str):
            raise TypeError(f"plan.{name} must be a str, got {type(getattr(plan, name)).__name__}")
    if not isinstance(plan.meta, dict):
        raise TypeError(f"plan.meta must be a dict, got {type(plan.meta).__name__}")


def write_plan_file(plan: PlanFile, path: str | os.PathLike) -> None:
    """Write a :class:`PlanFile` to ``path`` (.npz or .csv, by the extension), atomically (module notes).

    Any :class:`PlanFile` can be written, whatever its number of pose columns and the size k of its gains (a
    6 × 6 pose plan as well as a 3 × 3 position plan); it is validated as :func:`read_plan_file` validates, so a
    file that is written reads back (PlanFileError otherwise). The file records its number of samples and a
    checksum (module notes), computed here: those of ``plan.meta`` are replaced.
    """
    if not isinstance(plan, PlanFile):
        raise TypeError(f"plan must be a robots.export.PlanFile (see plan_file), got {type(plan).__name__}")
    if not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"path must be a str or os.PathLike, got {type(path).__name__}")
    path = os.fspath(path)
    ext = os.path.splitext(path)[1].lower()
    if ext not in (".npz", ".csv"):
        raise ValueError(f"path must end in .npz or .csv, got {path!r}")
    _check_field_types(plan)
    meta = {**{k: v for k, v in plan.meta.items() if k not in _SEALS}, "format": _FORMAT,
            "version": PLAN_FORMAT_VERSION, "pose_names": list(plan.pose_names),
            "stiffness_unit": plan.stiffness_unit, "damping_unit": plan.damping_unit}
    plan = _validated(plan.t, plan.pose, plan.stiffness, plan.damping, meta, "the plan to write")  # writes what loads
    arrays = (plan.t, plan.pose, plan.stiffness, plan.damping)
    meta["n_samples"] = int(plan.t.size)
    try:
        meta["sha256"] = _checksum(meta, arrays)
        text = json.dumps(meta, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"plan.meta must hold JSON values (str, finite numbers, lists, dicts): {exc}") from None
    if ext == ".npz":
        with atomic_write(path, "wb") as f:
            np.savez(f, meta=np.array(text), t=plan.t, pose=plan.pose, stiffness=plan.stiffness,
                     damping=plan.damping)
    else:
        k = plan.stiffness.shape[1]
        header = ["t", *plan.pose_names, *_k_names("K", k), *_k_names("D", k)]
        table = np.column_stack([plan.t, plan.pose, plan.stiffness.reshape(len(plan.t), -1),
                                 plan.damping.reshape(len(plan.t), -1)])
        buf = io.StringIO()
        np.savetxt(buf, table, delimiter=",", fmt="%.17g", header=",".join(header), comments="")
        with atomic_write(path, "w") as f:
            f.write(f"# {_FORMAT}\n# {text}\n")
            f.write(buf.getvalue())


def _read_npz(path: str, where: str) -> tuple[dict, tuple]:
    with open(path, "rb") as f:  # a missing or unreadable file is an OSError, as for open()
        raw = f.read()
    if raw[:4] != b"PK\x03\x04":
        raise PlanFileError(f"{where} is not a readable plan file: not an .npz (zip) archive")
    try:
        with np.load(io.BytesIO(raw), allow_pickle=False) as f:
            data = {k: f[k] for k in f.files}
    except ValueError as exc:  # object (pickled) arrays, refused with allow_pickle=False
        raise PlanFileError(f"{where} holds a pickled object array, which plan files never hold: {exc}") from None
    except (OSError, EOFError, zipfile.BadZipFile, zlib.error, KeyError) as exc:
        raise PlanFileError(f"{where} is not a readable plan file (truncated or corrupt): {exc}") from None
    missing = sorted({"meta", "t", "pose", "stiffness", "damping"} - set(data))
    if missing:
        raise PlanFileError(f"{where}: missing arrays {missing}")
    raw_meta = data["meta"]
    if raw_meta.ndim != 0 or raw_meta.dtype.kind != "U":
        raise PlanFileError(f"{where}: 'meta' must be a JSON string, got an array of {raw_meta.dtype} shape "
                            f"{raw_meta.shape}")
    for name in ("t", "pose", "stiffness", "damping"):
        if data[name].dtype.kind not in "biuf":
            raise PlanFileError(f"{where}: array {name!r} must be numeric, got {data[name].dtype}")
    return _json_meta(str(raw_meta), where), (data["t"], data["pose"], data["stiffness"], data["damping"])


def _json_meta(text: str, where: str) -> dict:
    try:
        meta = json.loads(text)
    except json.JSONDecodeError as exc:
        raise PlanFileError(f"{where}: the metadata is not valid JSON ({exc})") from None
    if not isinstance(meta, dict):
        raise PlanFileError(f"{where}: meta must be a JSON object, got {type(meta).__name__}")
    return meta


def _read_csv(path: str, where: str) -> tuple[dict, tuple]:
    try:
        with open(path, encoding="utf-8") as f:
            first, second, header = f.readline(), f.readline(), f.readline()
            body = f.read()
    except UnicodeDecodeError as exc:
        raise PlanFileError(f"{where} is not a readable plan file: not UTF-8 text ({exc})") from None
    magic = f"# {_FORMAT}"
    words = first.strip().split()
    if words[:2] != ["#", _FORMAT] or len(words) not in (2, 4) or (len(words) == 4 and words[2] != "version"):
        raise PlanFileError(f"{where} is not a gmrgp plan file (first line {first.strip()!r}, expected {magic!r})")
    if not second.startswith("#"):
        raise PlanFileError(f"{where}, line 2: expected the metadata as '# {{JSON}}', got {second.strip()[:40]!r}")
    meta = _json_meta(second[1:].strip(), where)
    if len(words) == 4:  # version 1 wrote the version twice: they must agree
        if words[3] != str(meta.get("version")):
            raise PlanFileError(f"{where}: the first line says version {words[3]} but the metadata version "
                                f"{meta.get('version')!r}: the two version fields disagree (the file was edited)")
    elif meta.get("version") == 1:
        raise PlanFileError(f"{where}: a version 1 plan file names its version on its first line ('{magic} version "
                            "1'); this one does not (the file was edited)")
    names = meta.get("pose_names")
    p = len(names) if isinstance(names, list) else 0
    cols = header.strip().split(",")
    k = int(round(np.sqrt(max(len(cols) - 1 - p, 0) / 2)))
    if len(cols) != 1 + p + 2 * k * k:
        raise PlanFileError(f"{where}, line 3: {len(cols)} header columns do not make t, {p} pose columns and two "
                            "k x k gains")
    lines = body.splitlines()
    while lines and not lines[-1].strip():
        lines.pop()
    for i, line in enumerate(lines):  # one row per line, each checked: a cut line is named, never misread
        if line.count(",") != len(cols) - 1:
            what = "an empty line" if not line.strip() else f"{line.count(',') + 1} fields"
            raise PlanFileError(f"{where}, line {i + 4}: {what}, the header has {len(cols)} fields (a cut or edited "
                                "row)")
    try:
        table = np.loadtxt(io.StringIO("\n".join(lines)), delimiter=",", ndmin=2).reshape(-1, len(cols))
    except ValueError:
        i, bad = next((i, c) for i, line in enumerate(lines) for c in line.split(",") if not _is_float(c))
        raise PlanFileError(f"{where}, line {i + 4}: {bad.strip()!r} is not a number") from None
    n = table.shape[0]
    return meta, (table[:, 0], table[:, 1:1 + p], table[:, 1 + p:1 + p + k * k].reshape(n, k, k),
                  table[:, 1 + p + k * k:].reshape(n, k, k))


def _is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def read_plan_file(path: str | os.PathLike) -> PlanFile:
    """Read and validate a plan file written by :func:`write_plan_file` (version 1 or 2; module notes).

    Raises
    ------
    TypeError
        ``path`` is not a str or os.PathLike.
    ValueError
        ``path`` does not end in .npz or .csv.
    OSError
        The file does not exist or cannot be read (``FileNotFoundError``, ...), as for ``open``.
    PlanFileError
        (a ValueError) Anything else, naming the file and the field (or the CSV line): not a plan file, a
        truncated or corrupt archive, invalid JSON metadata, another or a future version, version fields that
        disagree, wrong shapes, a non-uniform time, non-finite values, gains that are not symmetric positive
        semi-definite, a row count or checksum that does not match (a truncated or edited file).
    """
    if not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"path must be a str or os.PathLike, got {type(path).__name__}")
    path = os.fspath(path)
    where = repr(path)
    ext = os.path.splitext(path)[1].lower()
    if ext == ".npz":
        meta, arrays = _read_npz(path, where)
    elif ext == ".csv":
        meta, arrays = _read_csv(path, where)
    else:
        raise ValueError(f"path must end in .npz or .csv, got {path!r}")
    plan = _validated(*arrays, meta, where)
    _check_seal(meta, (plan.t, plan.pose, plan.stiffness, plan.damping), where)
    return plan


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

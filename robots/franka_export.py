"""A plan for the controllers people run on a Franka, field for field, and a file franky can be driven from alone.

:func:`controller_schedule` evaluates a plan at the control rate and gives each controller's fields:

- **franky** (``CartesianImpedanceTrackingMotion``): ``franky.CartesianReference(franky.Affine(position,
  quaternion_xyzw), franky.Twist(linear_velocity, angular_velocity))`` and ``franky.CartesianImpedanceGains`` with
  ``stiffness`` (6 × 6) and ``damping`` (6 × 6): the fields ``position``, ``quaternion_xyzw``, ``linear_velocity``,
  ``angular_velocity``, ``stiffness``, ``damping``, as :func:`robots.franka.run_plan` streams them (the same
  projection, :func:`robots.franka.project_gains`, and the feed-forward force folded into ``position``);
- **panda-py** (``panda_py.controllers.CartesianImpedance``): ``impedance`` is the full 6 × 6 stiffness, and the
  damping is given explicitly, ``panda_py_damping`` = ``2 ζ K^½`` with the matrix square root: panda-py's own
  ``damping_ratio`` takes ``2 ζ √K`` entry by entry, which is wrong off the diagonal (for a coupled K it is not
  even a damping: it can be indefinite); ``set_control(position, quaternion_xyzw)``;
- **a diagonal-stiffness ROS controller** (franka_ros' ``cartesian_impedance_example_controller`` and its ROS 2
  ports: an equilibrium pose and per-axis stiffness): ``ros_stiffness_diagonal`` (6,) and ``ros_damping_diagonal``
  (6,) per sample, the diagonal of the same matrices in the base frame, with ``ros_diagonal_loss`` the relative
  size of what the diagonal drops.

:func:`write_schedule` writes them to one ``.npz`` (atomic; ``meta`` JSON with the format, version, rate, units);
:func:`read_schedule` validates (raising :class:`robots.export.PlanFileError` with the path);
:func:`run_schedule` drives a robot from such a file alone, with franky and nothing of the project's model.
"""

from __future__ import annotations

import json
import os
import time

import numpy as np

from ._files import atomic_write
from .export import PlanFileError
from .fr3 import FR3, check_plan
from .franka import CONTROL_DT, ROTATIONAL_STIFFNESS, FrankaMotionError, connect, project_gains
from .plan import CartesianPlan

__all__ = ["controller_schedule", "write_schedule", "read_schedule", "run_schedule", "SCHEDULE_VERSION",
           "DAMPING_RATIO"]

SCHEDULE_VERSION = 1
_FORMAT = "gmrgp-franka-schedule"
#: ζ of panda-py's explicit damping 2 ζ K^½.
DAMPING_RATIO = 1.0
_FIELDS = ("t", "position", "quaternion_xyzw", "linear_velocity", "angular_velocity", "stiffness", "damping",
           "panda_py_damping", "ros_stiffness_diagonal", "ros_damping_diagonal", "ros_diagonal_loss")


def _sqrtm_psd(A: np.ndarray) -> np.ndarray:
    w, V = np.linalg.eigh(0.5 * (A + np.swapaxes(A, -1, -2)))
    return (V * np.sqrt(np.maximum(w, 0.0))[..., None, :]) @ np.swapaxes(V, -1, -2)


def controller_schedule(plan: CartesianPlan, robot: FR3 | None = None, rate: float = 1.0 / CONTROL_DT, *,
                        projection: str = "inertia", rotational_stiffness: float = ROTATIONAL_STIFFNESS) -> dict:
    """The plan at ``rate`` Hz as the three controllers' fields (see the module notes).

    Returns
    -------
    dict of numpy.ndarray
        ``t`` (n,), ``position`` (n, 3), ``quaternion_xyzw`` (n, 4), ``linear_velocity``, ``angular_velocity``
        (n, 3), ``stiffness``, ``damping``, ``panda_py_damping`` (n, 6, 6), ``ros_stiffness_diagonal``,
        ``ros_damping_diagonal`` (n, 6), ``ros_diagonal_loss`` (n,); and ``meta`` (dict).
    """
    import pinocchio as pin

    robot = FR3() if robot is None else robot
    if not isinstance(plan, CartesianPlan):
        raise TypeError(f"plan must be a robots.CartesianPlan, got {type(plan).__name__}")
    if not rate > 0:
        raise ValueError(f"rate must be positive, got {rate!r}")
    check = check_plan(robot, plan)
    proj = project_gains(robot, plan, check.q, projection, rotational_stiffness)
    dt = 1.0 / rate
    t = plan.times[0] + dt * np.arange(int(round(plan.duration / dt)) + 1)
    s = plan.sample(t)
    seg = s.segment
    lam = robot.translational_inertias(check.q[seg])
    K, D = proj.stiffness[seg], proj.damping[seg]
    lam_u = np.einsum("nij,nj->ni", lam, s.acceleration)
    position = s.position + np.linalg.solve(K[:, :3, :3] + 1e-9 * np.eye(3), lam_u[..., None])[..., 0]
    rotation = s.rotation if plan.has_orientation else np.broadcast_to(robot.vertical_rotation, (len(t), 3, 3))
    quat = np.array([(lambda q: [q.x, q.y, q.z, q.w])(pin.Quaternion(R)) for R in rotation])
    omega = s.angular_velocity if plan.has_orientation else np.zeros((len(t), 3))
    diag_k = np.diagonal(K, axis1=1, axis2=2).copy()
    diag_d = np.diagonal(D, axis1=1, axis2=2).copy()
    dropped = K - np.einsum("ni,ij->nij", diag_k, np.eye(6))
    loss = np.linalg.norm(dropped, 2, axis=(1, 2)) / np.linalg.norm(K, 2, axis=(1, 2))
    meta = {"format": _FORMAT, "version": SCHEDULE_VERSION, "rate_hz": float(rate), "projection": projection,
            "stiffness_unit": "N/m, N m/rad", "damping_unit": "N s/m, N m s/rad", "frame": "robot base",
            "end_effector": "peg tip (set_ee NE_T_EE)", "peg_length_m": robot.peg_length,
            "damping_ratio": DAMPING_RATIO, "max_projection_error": proj.max_relative_error}
    return {"t": t - t[0], "position": position, "quaternion_xyzw": quat, "linear_velocity": s.velocity,
            "angular_velocity": omega, "stiffness": K, "damping": D,
            "panda_py_damping": 2.0 * DAMPING_RATIO * _sqrtm_psd(K), "ros_stiffness_diagonal": diag_k,
            "ros_damping_diagonal": diag_d, "ros_diagonal_loss": loss, "meta": meta}


def write_schedule(schedule: dict, path: str | os.PathLike) -> None:
    """Write :func:`controller_schedule`'s output to ``path`` (.npz, atomically)."""
    missing = [k for k in (*_FIELDS, "meta") if k not in schedule]
    if missing:
        raise ValueError(f"schedule lacks {missing}")
    with atomic_write(path, "wb") as fh:
        np.savez(fh, meta=np.array(json.dumps(schedule["meta"])), **{k: schedule[k] for k in _FIELDS})


def read_schedule(path: str | os.PathLike) -> dict:
    """Read and validate a schedule file; :class:`robots.export.PlanFileError` names the file and the field."""
    path = os.fspath(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            out = {k: z[k] for k in z.files}
    except (OSError, ValueError) as exc:
        raise PlanFileError(f"{path}: not a readable schedule file ({exc})") from None
    try:
        meta = json.loads(str(out.pop("meta")))
    except (KeyError, ValueError):
        raise PlanFileError(f"{path}: no meta record") from None
    if meta.get("format") != _FORMAT or meta.get("version") != SCHEDULE_VERSION:
        raise PlanFileError(f"{path}: format {meta.get('format')!r} version {meta.get('version')!r}, expected "
                            f"{_FORMAT!r} version {SCHEDULE_VERSION}")
    n = len(out.get("t", ()))
    shapes = {"position": (n, 3), "quaternion_xyzw": (n, 4), "linear_velocity": (n, 3), "angular_velocity": (n, 3),
              "stiffness": (n, 6, 6), "damping": (n, 6, 6)}
    for key, shape in shapes.items():
        if key not in out or out[key].shape != shape or not np.all(np.isfinite(out[key])):
            raise PlanFileError(f"{path}: field {key!r} missing, not finite or not of shape {shape}")
    for key in ("stiffness", "damping"):
        A = out[key]
        if np.max(np.abs(A - np.swapaxes(A, 1, 2))) > 1e-9 * max(np.max(np.abs(A)), 1.0):
            raise PlanFileError(f"{path}: field {key!r} is not symmetric")
    out["meta"] = meta
    return out


def run_schedule(host: str, path: str | os.PathLike, *, gains_time_constant: float = 0.01,
                 connect_timeout: float = 10.0, peg_length: float | None = None) -> dict:
    """Drive the robot at ``host`` from a schedule file alone: franky's tracking motion, one sample per cycle.

    The robot must stand at the file's first pose (the caller's approach). Returns ``t`` (n,), ``tip`` (n, 3) (the
    robot's end effector) and ``reference`` (n, 3) (the file's position at the same cycle).
    """
    import franky

    sched = read_schedule(path)
    meta = sched["meta"]
    length = meta["peg_length_m"] if peg_length is None else peg_length
    r = connect(host, connect_timeout)
    T = np.eye(4)
    T[2, 3] = length
    r.set_ee(T.flatten(order="F").tolist())
    n = len(sched["t"])
    refs = [franky.CartesianReference(franky.Affine(sched["position"][k], sched["quaternion_xyzw"][k]),
                                      franky.Twist(sched["linear_velocity"][k], sched["angular_velocity"][k]))
            for k in range(n)]
    gains = []
    for k in range(n):
        g = franky.CartesianImpedanceGains()
        g.stiffness, g.damping = sched["stiffness"][k], sched["damping"][k]
        gains.append(g)
    motion = franky.CartesianImpedanceTrackingMotion(gains_time_constant=gains_time_constant)
    motion.set_gains(gains[0])
    motion.set_reference(refs[0])
    states, done = [], [False]

    def callback(state, step, rel, absolute, signal):
        k = int(round(rel.to_sec() / CONTROL_DT))
        states.append((k, np.asarray(state.O_T_EE.translation)))
        j = min(k + 1, n - 1)
        motion.set_reference(refs[j])
        if not np.array_equal(sched["stiffness"][j], sched["stiffness"][j - 1]):
            motion.set_gains(gains[j])
        if k >= n - 1:
            done[0] = True

    motion.register_callback(callback)
    r.move(motion, asynchronous=True)
    deadline = time.monotonic() + 5.0 + 10.0 * n * CONTROL_DT
    try:
        while not done[0]:
            time.sleep(0.005)
            r.poll_motion()
            if time.monotonic() > deadline:
                raise FrankaMotionError(f"the schedule did not finish within {deadline:.0f} s of wall time")
    finally:
        try:
            r.stop()
            r.join_motion(timeout=2.0)
        except Exception:  # the preempted motion's ControlException: the expected end
            pass
    ks = np.array([k for k, _ in states])
    return {"t": ks * CONTROL_DT, "tip": np.array([p for _, p in states]),
            "reference": sched["position"][np.minimum(ks, n - 1)]}

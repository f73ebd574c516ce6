"""franky-sim as a robot on the network: a simulated FR3 served over the libfranka protocol in its own process,
with the peg and the peg-in-hole scene in its MuJoCo world, and a side channel for what the protocol cannot carry.

The server (``python -m robots.franka_sim --world FILE``) builds franky-sim's ``MujocoSimulator`` and adds, through
its documented scene tree (``sim.worldbody``, before start):

- the peg: a cylinder on the Hand from its fingertip centre to the tip, ``peg_length`` long (the Hand's fingers are
  closed on it: initial width ``2 peg_radius``), with the mass the client declares with ``set_load``;
- static boxes: the table, the box, the pedestal and the bore of the contact plant, whose geometry comes from
  :func:`robots.physics.bore_boxes` and the scene (:func:`world_boxes`), never a copy of it.

The peg collides with the scene only, the arm and Hand with the scene (``contype``/``conaffinity`` bits). The
protocol's external wrench is zero in franky-sim, so the contacts are read from the simulator's own MuJoCo data after
every step (a post-step callback of the simulator) into :class:`robots.contact.ContactRecorder` rows, one per 1 ms
step, and handed to the client on request. The side channel is a line-based JSON socket on the same loopback
address: ``record`` (start a contact log), ``fetch`` (stop it and write it to a file), ``push`` (a force at the peg
tip for a duration, the "external push" of the tests), ``reset`` (the arm at rest at a configuration, between
motions: the next run starts where its plan does, without driving the peg out of the bore), ``tip`` (the
simulator's own peg-tip position), ``ping``.

:class:`FrankySimServer` starts that process from the client, waits for it to listen (bounded), and talks to it.
The server binds loopback addresses only (``127.x.y.z``).
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass

import numpy as np

from .contact import ContactRecorder
from .fr3 import fr3_urdf_path
from .physics import Bore, ContactModel, bore_boxes
from .scene import PegInHoleScene

__all__ = ["simulated_friction", "FrankySimServer", "FrankySimError", "world_boxes", "SimWorld", "READY_TIMEOUT_S",
           "PACINGS", "LOCKSTEP_TIMEOUT_S"]

#: Seconds the client waits for a server process to listen before it gives up.
READY_TIMEOUT_S = 60.0
#: The server loop's pacings: franky-sim's wall clock, or a step per answered state while a client is in motion.
PACINGS = ("realtime", "lockstep")
#: Seconds a lockstep server waits for a moving client's answer before it steps on with the last command.
LOCKSTEP_TIMEOUT_S = 0.5
_READY = "ROBOTS_FRANKY_SIM_READY"


class FrankySimError(RuntimeError):
    """The franky-sim server process could not be started, or its side channel failed."""


def world_boxes(scene: PegInHoleScene | None, bore: Bore, peg_radius: float) -> list[dict]:
    """The static boxes of a scene as ``{"label", "pos", "half", "quat"}`` (lists, JSON-ready).

    The table is franky-sim's ground plane when the scene's table is at z = 0 (else a box top at ``table_height``);
    the box and pedestal are the scene's; the bore's boxes are :func:`robots.physics.bore_boxes` at the scene's
    cylinder with radius ``peg_radius + bore.clearance``.
    """
    boxes = []
    if scene is None:
        return boxes
    if scene.table_height != 0.0:
        boxes.append({"label": "table", "pos": [0.5, 0.0, scene.table_height - 0.025], "half": [0.5, 0.8, 0.025],
                      "quat": [1.0, 0.0, 0.0, 0.0]})
    for label, part in (("box", scene.obstacle), ("pedestal", scene.pedestal)):
        if part is not None:
            boxes.append({"label": label, "pos": np.asarray(part.center, float).tolist(),
                          "half": (0.5 * np.asarray(part.size, float)).tolist(), "quat": [1.0, 0.0, 0.0, 0.0]})
    c = scene.cylinder
    for b in bore_boxes(c.base_center[:2], float(c.base_center[2]), c.height, peg_radius + bore.clearance, bore):
        boxes.append({"label": b["label"], "pos": b["pos"].tolist(), "half": b["half"].tolist(),
                      "quat": b["quat"].tolist()})
    return boxes


def simulated_friction() -> tuple[np.ndarray, np.ndarray]:
    """The joint friction of franky-sim's MuJoCo FR3, ``(frictionloss N m, damping N m s/rad)`` per joint, read from
    the model it installs (``franky_sim/assets/fr3.xml``): what an identification of the simulated robot finds."""
    import xml.etree.ElementTree as ET

    root = ET.parse(os.path.join(os.path.dirname(fr3_urdf_path()), "fr3.xml")).getroot()
    default = {}
    for d in root.iter("default"):
        joint = d.find("joint")
        if d.get("class") == "fr3" and joint is not None:
            default = joint.attrib
    coulomb, viscous = np.zeros(7), np.zeros(7)
    for joint in root.iter("joint"):
        name = joint.get("name", "")
        if name.startswith("fr3_joint"):
            j = int(name[-1]) - 1
            coulomb[j] = float(joint.get("frictionloss", default.get("frictionloss", 0.0)))
            viscous[j] = float(joint.get("damping", default.get("damping", 0.0)))
    return coulomb, viscous


@dataclass(frozen=True)
class SimWorld:
    """What the server process builds: the peg, the initial posture and the static boxes.

    Parameters
    ----------
    peg_length, peg_radius, peg_mass : float
        m, m, kg.
    q0 : tuple of float, length 7
        Initial joint configuration of the simulated arm.
    boxes : tuple of dict
        :func:`world_boxes`.
    friction : float, default 0.3
        Sliding friction of the peg and the scene (the contact plant's).
    timestep : float, default ContactModel().timestep (0.5 ms)
        MuJoCo's step, s: each 1 ms cycle of the protocol is ``1 ms / timestep`` steps under the cycle's torque. At
        franky-sim's own 1 ms a fast peg enters the bore's boxes 2 mm before its first contact step and the solver
        launches the arm (:class:`robots.physics.ContactModel`).
    solref, solimp : tuple
        The peg's and the scene's contact parameters (:class:`robots.physics.ContactModel`'s).
    iterations : int
        Solver iterations per step.
    """

    peg_length: float = 0.12
    peg_radius: float = 0.008
    peg_mass: float = 0.0
    q0: tuple = (0.0, -0.3467, 0.0, -2.2, 0.0, 1.8533, 0.7854)
    boxes: tuple = ()
    friction: float = 0.3
    timestep: float = ContactModel().timestep
    solref: tuple = ContactModel().solref
    solimp: tuple = ContactModel().solimp
    iterations: int = ContactModel().iterations

    def __post_init__(self):
        substeps = 1e-3 / self.timestep
        if not (self.timestep > 0 and abs(substeps - round(substeps)) < 1e-9):
            raise ValueError(f"timestep must divide the 1 ms control period, got {self.timestep!r}")

    @property
    def substeps(self) -> int:
        """MuJoCo steps per 1 ms control cycle."""
        return int(round(1e-3 / self.timestep))

    @classmethod
    def from_dict(cls, raw: dict) -> SimWorld:
        """The world of :meth:`to_dict`'s record."""
        keys = ("peg_length", "peg_radius", "peg_mass", "friction", "timestep", "iterations")
        out = {k: raw[k] for k in keys if k in raw}
        out.update({k: tuple(raw[k]) for k in ("q0", "boxes", "solref", "solimp") if k in raw})
        return cls(**out)

    def to_dict(self) -> dict:
        return {"peg_length": self.peg_length, "peg_radius": self.peg_radius, "peg_mass": self.peg_mass,
                "q0": list(map(float, self.q0)), "boxes": list(self.boxes), "friction": self.friction,
                "timestep": self.timestep, "solref": list(self.solref), "solimp": list(self.solimp),
                "iterations": self.iterations}


# ---------------------------------------------------------------------------------------------------- server side
class _Labels:
    """The part each geom of franky-sim's model belongs to, for :class:`robots.contact.ContactRecorder`."""

    def __init__(self, model, labels_by_name: dict):
        import mujoco

        self.model = model
        names = []
        for i in range(model.ngeom):
            name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, i) or ""
            body = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, int(model.geom_bodyid[i])) or ""
            names.append(labels_by_name.get(name, body.replace("robot0_", "")))
        self.geom_labels = np.array(names, dtype=object)


class _World:
    """The server's state shared by the simulation loop and the side channel (guarded by ``lock``)."""

    def __init__(self, sim, spec: SimWorld):
        import mujoco

        self.mujoco, self.sim, self.spec = mujoco, sim, spec
        self.lock = threading.Lock()
        self.recorder = None
        self.rows = 0
        self.times: list = []
        self.joints: list = []
        self.pushes: list = []
        self.push_force = np.zeros(3)
        self.push_until = -1.0
        self.push_from = np.inf
        self.robot_servers: list = []
        self.pending_reset = None

    def attach(self, labels_by_name: dict) -> None:
        model = self.sim.model
        self.labels = _Labels(model, labels_by_name)
        self.hand = self.mujoco.mj_name2id(model, self.mujoco.mjtObj.mjOBJ_BODY, "robot0_hand")
        self.tip_site = self.mujoco.mj_name2id(model, self.mujoco.mjtObj.mjOBJ_SITE, "peg_tip")
        ids = [self.mujoco.mj_name2id(model, self.mujoco.mjtObj.mjOBJ_JOINT, f"robot0_fr3_joint{j}") for j in
               range(1, 8)]
        self.qpos_addr = np.array([model.jnt_qposadr[j] for j in ids])

    def tip(self) -> np.ndarray:
        return np.array(self.sim.data.site_xpos[self.tip_site])

    def _reset(self, data, q) -> None:
        """The arm at rest at ``q``, the Hand closed on the peg, the robot servers idle holding it (the loop's thread,
        between steps: the robot servers are never changed under the loop)."""
        data.qpos[self.qpos_addr] = q
        data.qvel[:] = 0.0
        data.xfrc_applied[:] = 0.0
        self.push_until = -1.0
        self.mujoco.mj_forward(self.sim.model, data)
        for rs in self.robot_servers:
            rs.hold_current()

    def post_step(self, sim) -> None:
        data = sim.data
        with self.lock:
            if self.pending_reset is not None:
                q, done = self.pending_reset
                self.pending_reset = None
                self._reset(data, q)
                done.set()
                return
            t = float(data.time)
            pushing = self.push_from <= t < self.push_until
            if pushing:
                f = self.push_force
                arm = data.site_xpos[self.tip_site] - data.xipos[self.hand]
                data.xfrc_applied[self.hand, :3] = f
                data.xfrc_applied[self.hand, 3:] = np.cross(arm, f)
            else:
                data.xfrc_applied[self.hand] = 0.0
            if self.recorder is not None and self.rows < self.recorder_rows:
                self.recorder.record(self.rows, data)
                self.times.append(t)
                self.joints.append(data.qpos[self.qpos_addr])
                self.pushes.append(self.push_force.copy() if pushing else np.zeros(3))
                self.rows += 1

    def command(self, request: dict) -> dict:
        op = request.get("op")
        data = self.sim.data
        with self.lock:
            if op == "ping":
                return {"ok": True, "time": float(data.time)}
            if op == "reset":  # between motions: the arm at rest at q, applied by the loop's thread between steps
                done = threading.Event()
                self.pending_reset = (np.asarray(request["q"], float), done)
        if op == "reset":
            if not done.wait(10.0):
                return {"ok": False, "error": "the simulation loop did not apply the reset within 10 s"}
            return {"ok": True, "time": float(data.time)}
        with self.lock:
            if op == "tip":
                return {"ok": True, "tip": self.tip().tolist(), "time": float(data.time)}
            if op == "record":
                self.recorder_rows = int(request.get("rows", 600_000))
                self.recorder = ContactRecorder(self.labels, self.recorder_rows)
                self.rows, self.times, self.joints, self.pushes = 0, [], [], []
                return {"ok": True, "time": float(data.time)}
            if op == "fetch":
                if self.recorder is None:
                    return {"ok": False, "error": "no contact log is being recorded"}
                log = self.recorder.log(np.zeros(self.recorder_rows))
                recorder, n, times = self.recorder, self.rows, np.array(self.times)
                joints = np.array(self.joints).reshape(-1, 7)
                pushes = np.array(self.pushes).reshape(-1, 3)
                self.recorder = None
            elif op == "push":
                self.push_force = np.asarray(request["force"], float)
                start = float(request.get("start", data.time))
                self.push_from, self.push_until = start, start + float(request["duration"])
                return {"ok": True, "time": float(data.time)}
            else:
                return {"ok": False, "error": f"unknown op {op!r}"}
        del recorder
        arrays = {"times": times, "q": joints, "push": pushes, "penetration": log.penetration[:n],
                  "n_contacts": log.n_contacts[:n]}
        pairs = []
        for i, (pair, force) in enumerate(log.forces.items()):
            pairs.append(list(pair))
            arrays[f"force_{i}"] = force[:n]
            arrays[f"point_{i}"] = log.points[pair][:n]
        fd, path = tempfile.mkstemp(suffix=".npz", prefix="franky_sim_contacts_")
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, pairs=np.array(json.dumps(pairs)), **arrays)
        return {"ok": True, "path": path, "rows": n}


def _build(spec: SimWorld, hostname: str):
    import xml.etree.ElementTree as ET

    import franky_sim
    import mujoco
    from franky_sim.mujoco_simulator import MujocoSimulator

    class Substepped(MujocoSimulator):
        """franky-sim's simulator, each 1 ms step in ``spec.substeps`` MuJoCo steps under the cycle's torque."""

        def _step(self) -> None:
            for _ in range(spec.substeps):
                mujoco.mj_step(self.model, self.data)

    sim = Substepped()
    sim.__enter__()
    robot = sim.add_robot(initial_q=tuple(spec.q0), initial_hand_width=max(2.0 * spec.peg_radius, 1e-3))
    hand = next(b for b in sim.worldbody.iter("body") if b.get("name") == "robot0_hand")
    L, r, tcp = spec.peg_length, spec.peg_radius, 0.1034
    fr = f"{spec.friction} 0.005 0.0001"
    solver = {"solref": " ".join(map(str, spec.solref)), "solimp": " ".join(map(str, spec.solimp))}
    peg = {"name": "peg", "type": "cylinder", "size": f"{r} {0.5 * L}", "pos": f"0 0 {tcp + 0.5 * L}",
           "contype": "2", "conaffinity": "2", "friction": fr, "rgba": "0.85 0.65 0.13 1", "group": "1", **solver}
    if spec.peg_mass > 0:
        peg["mass"] = f"{spec.peg_mass}"
    else:
        peg["mass"] = "0"
    ET.SubElement(hand, "geom", peg)
    ET.SubElement(hand, "site", name="peg_tip", pos=f"0 0 {tcp + L}")
    labels = {"peg": "peg", "ground": "table"}
    for i, b in enumerate(spec.boxes):
        name = f"scene_{i}"
        ET.SubElement(sim.worldbody, "geom", name=name, type="box", pos=" ".join(map(str, b["pos"])),
                      size=" ".join(map(str, b["half"])), quat=" ".join(map(str, b["quat"])), contype="3",
                      conaffinity="3", friction=fr, rgba="0.2 0.45 0.75 1", **solver)
        labels[name] = b["label"]
    world = _World(sim, spec)
    sim.register_post_step_callback(world.post_step)
    server = _simulation_server(franky_sim)(sim, hostname_candidates=[hostname])
    server.init()
    sim.model.opt.timestep = spec.timestep  # after start: franky-sim sets its 1 ms there
    sim.model.opt.iterations = spec.iterations
    world.robot_servers = server.robot_servers
    world.attach(labels)
    return sim, server, world, robot


def _simulation_server(franky_sim):
    """franky-sim's ``SimulationServer`` whose robot servers can go idle holding the current configuration
    (``hold_current``: franky-sim 1.0.4's own reset of a robot server's state, through its subclass hooks), and
    whose loop runs in one of the :data:`PACINGS` (:meth:`run`)."""
    import select

    class RobotServer(franky_sim.FrankaRobotServer):
        answered = False
        kept = False

        def hold_current(self) -> None:
            self._reset_state()

        def _handle_udp_command(self, command_data: bytes):
            self.answered = True
            super()._handle_udp_command(command_data)

        def _pre_process_commands(self):
            if self.kept:  # a command read while waiting for it (wait_answer) is this step's new command
                self.kept = False
                return
            super()._pre_process_commands()

        def wait_answer(self, deadline: float) -> bool:
            """Wait until the client answered the state just sent (a UDP command), or ``deadline``
            (``time.monotonic``)."""
            sock = getattr(self, "_FrankaServer__udp_socket", None)  # franky-sim 1.0.4's socket, else polling
            while not self.answered:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                if sock is not None:
                    select.select([sock], [], [], left)
                else:
                    time.sleep(min(left, 5e-5))
                self._process_udp_commands()
            self.kept = True
            return True

    class Server(franky_sim.SimulationServer):
        def init(self) -> None:  # SimulationServer.init with the robot servers above
            for robot in self.sim.robots:
                rs = RobotServer(robot, self._remaining_hostname_candidates)
                rs.init()
                self.robot_servers.append(rs)
            self.sim.start()

        def run(self, pacing: str) -> None:
            """The 1 kHz loop: process commands, step, send the state. ``"realtime"``: franky-sim's own pacing
            (each step at most one per ms of wall clock); ``"lockstep"``: while a client is in motion, each step
            waits for the client's answer to the last state (at most :data:`LOCKSTEP_TIMEOUT_S`), so every cycle
            the client computes acts on the next step, as on a robot whose control loop is never late, and the
            simulation runs as fast as both processes allow; idle, it keeps the wall clock."""
            if pacing == "realtime":
                self.run_forever()
            else:
                _run_lockstep(self)

    return Server


def _run_lockstep(server) -> None:
    """The lockstep loop of a :func:`_simulation_server` (see its ``run``)."""
    server.running = True
    due = time.monotonic()
    while server.running:
        for rs in server.robot_servers:
            rs.answered = False
            rs.process_commands()
        server.sim.step()
        for rs in server.robot_servers:
            rs.answered = False
            rs.send_state()
        moving = [rs for rs in server.robot_servers if rs.current_motion_id > 0]
        if moving:  # a step per answered state
            deadline = time.monotonic() + LOCKSTEP_TIMEOUT_S
            for rs in moving:
                rs.wait_answer(deadline)
            due = time.monotonic()
            continue
        due += 1e-3  # idle: the wall clock
        now = time.monotonic()
        if due > now:
            time.sleep(due - now)
        else:
            due = now


def _side_channel(world: _World, listener: socket.socket) -> None:
    def serve(conn):
        with conn, conn.makefile("rw") as fh:
            for line in fh:
                try:
                    reply = world.command(json.loads(line))
                except Exception as exc:  # the reply carries the error to the client
                    reply = {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
                fh.write(json.dumps(reply) + "\n")
                fh.flush()

    while True:
        conn, _ = listener.accept()
        threading.Thread(target=serve, args=(conn,), daemon=True).start()


def main(argv: list[str] | None = None) -> int:
    """The server process: ``python -m robots.franka_sim --world FILE [--hostname 127.0.0.1]``."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m robots.franka_sim", description=__doc__.split("\n")[0])
    parser.add_argument("--world", required=True, help="JSON file of a SimWorld")
    parser.add_argument("--hostname", default="127.0.0.1", help="loopback address to serve on (127.x.y.z)")
    parser.add_argument("--pacing", choices=PACINGS, default="realtime",
                        help="realtime: franky-sim's wall clock (default); lockstep: a step per answered state")
    args = parser.parse_args(argv)
    if not args.hostname.startswith("127."):
        parser.error(f"--hostname must be a loopback address (127.x.y.z), got {args.hostname!r}")
    with open(args.world) as fh:
        raw = json.load(fh)
    spec = SimWorld.from_dict(raw)
    sim, server, world, robot = _build(spec, args.hostname)
    listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    listener.bind((args.hostname, 0))
    listener.listen(4)
    threading.Thread(target=_side_channel, args=(world, listener), daemon=True).start()
    print(f"{_READY} {robot.hostname} {listener.getsockname()[1]}", flush=True)
    try:
        server.run(args.pacing)
    except KeyboardInterrupt:
        pass
    finally:
        server.cleanup()
    return 0


# ---------------------------------------------------------------------------------------------------- client side
class FrankySimServer:
    """A franky-sim server in its own process on a loopback address, as a robot on the network.

    Use as a context manager; :meth:`kill` ends the process at once (a robot that disappears).

    Parameters
    ----------
    world : SimWorld, default SimWorld()
    hostname : str, default "127.0.0.1"
        Loopback address to serve on (libfranka's port 1337 is fixed, so two servers need two addresses).
    ready_timeout : float, default READY_TIMEOUT_S
        Seconds to wait for the server to listen.
    pacing : {"realtime", "lockstep"}, default "realtime"
        ``"realtime"``: franky-sim's own loop, paced to the wall clock (a late client misses cycles, as on a robot
        whose workstation is pre-empted); ``"lockstep"``: while a client is in motion the server steps once per
        answered state (:data:`LOCKSTEP_TIMEOUT_S` at most), so the physics does not depend on the machine's load
        and runs as fast as the two processes allow.
    """

    def __init__(self, world: SimWorld | None = None, hostname: str = "127.0.0.1",
                 ready_timeout: float = READY_TIMEOUT_S, pacing: str = "realtime"):
        if not isinstance(hostname, str) or not hostname.startswith("127."):
            raise ValueError(f"hostname must be a loopback address (127.x.y.z), got {hostname!r}")
        if pacing not in PACINGS:
            raise ValueError(f"pacing must be one of {PACINGS}, got {pacing!r}")
        self.pacing = pacing
        self.world = SimWorld() if world is None else world
        if not isinstance(self.world, SimWorld):
            raise TypeError(f"world must be a robots.franka_sim.SimWorld, got {type(self.world).__name__}")
        self.hostname, self.ready_timeout = hostname, float(ready_timeout)
        self.process: subprocess.Popen | None = None
        self.port: int | None = None
        self._channel = None
        self._lock = threading.Lock()

    @property
    def host(self) -> str:
        """The address a franky client connects to."""
        return self.hostname

    def start(self) -> FrankySimServer:
        """Start the process and wait until it listens (:class:`FrankySimError` after ``ready_timeout``)."""
        fd, self._world_path = tempfile.mkstemp(suffix=".json", prefix="franky_sim_world_")
        with os.fdopen(fd, "w") as fh:
            json.dump(self.world.to_dict(), fh)
        self._stderr = tempfile.TemporaryFile(mode="w+")
        self.process = subprocess.Popen(
            [sys.executable, "-m", "robots.franka_sim", "--world", self._world_path, "--hostname", self.hostname,
             "--pacing", self.pacing],
            stdout=subprocess.PIPE, stderr=self._stderr, text=True)
        lines: list = []
        reader = threading.Thread(target=lambda: lines.extend(iter(self.process.stdout.readline, "")), daemon=True)
        reader.start()
        deadline = time.monotonic() + self.ready_timeout
        while time.monotonic() < deadline:
            ready = [ln for ln in lines if ln.startswith(_READY)]
            if ready:
                _, host, port = ready[0].split()
                self.hostname, self.port = host, int(port)
                return self
            if self.process.poll() is not None:
                self._stderr.seek(0)
                err = self._stderr.read()[-2000:]
                self.close()
                raise FrankySimError(f"the franky-sim server exited with code {self.process.returncode} before "
                                     f"listening: {err.strip()}")
            time.sleep(0.05)
        self.close()
        raise FrankySimError(f"the franky-sim server did not listen within {self.ready_timeout:g} s")

    def __enter__(self) -> FrankySimServer:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    def alive(self) -> bool:
        return self.process is not None and self.process.poll() is None

    def request(self, op: str, timeout: float = 10.0, **fields) -> dict:
        """One side-channel request; :class:`FrankySimError` when the server does not answer within ``timeout``."""
        with self._lock:
            try:
                if self._channel is None:
                    sock = socket.create_connection((self.hostname, self.port), timeout=timeout)
                    self._channel = (sock, sock.makefile("rw"))
                sock, fh = self._channel
                sock.settimeout(timeout)
                fh.write(json.dumps({"op": op, **fields}) + "\n")
                fh.flush()
                line = fh.readline()
            except OSError as exc:
                self._drop_channel()
                raise FrankySimError(f"the franky-sim side channel failed ({op}): {exc}") from exc
            if not line:
                self._drop_channel()
                raise FrankySimError(f"the franky-sim side channel closed ({op})")
        reply = json.loads(line)
        if not reply.get("ok"):
            raise FrankySimError(f"franky-sim refused {op}: {reply.get('error')}")
        return reply

    def _drop_channel(self):
        if self._channel is not None:
            try:
                self._channel[1].close()
                self._channel[0].close()
            except OSError:
                pass
        self._channel = None

    def push(self, force, duration: float, start: float | None = None) -> dict:
        """Apply ``force`` (N, world axes) at the peg tip for ``duration`` s from simulator time ``start`` (now)."""
        fields = {"force": np.asarray(force, float).tolist(), "duration": float(duration)}
        if start is not None:
            fields["start"] = float(start)
        return self.request("push", **fields)

    def record(self, rows: int = 600_000) -> float:
        """Start a contact log of up to ``rows`` 1 ms steps; returns the simulator time it starts after."""
        return float(self.request("record", rows=int(rows))["time"])

    def fetch(self) -> dict:
        """Stop the contact log and return it: ``times`` (n,), ``q`` (n, 7) (the arm after each step, which the
        protocol's state of that step carries: the key that aligns the rows with a client's log), ``push`` (n, 3),
        ``forces`` {(robot part, scene part): (n, 3)},
        ``points``, ``penetration``, ``n_contacts``."""
        reply = self.request("fetch", timeout=30.0)
        try:
            with np.load(reply["path"]) as z:
                pairs = [tuple(p) for p in json.loads(str(z["pairs"]))]
                out = {"times": z["times"], "q": z["q"], "push": z["push"],
                       "penetration": z["penetration"], "n_contacts": z["n_contacts"],
                       "forces": {p: z[f"force_{i}"] for i, p in enumerate(pairs)},
                       "points": {p: z[f"point_{i}"] for i, p in enumerate(pairs)}}
        finally:
            try:
                os.unlink(reply["path"])
            except OSError:
                pass
        return out

    def reset(self, q) -> None:
        """Put the simulated arm at rest at ``q`` (7,) between motions (no client may be in motion)."""
        self.request("reset", q=np.asarray(q, float).tolist())

    def tip(self) -> np.ndarray:
        """The simulator's own peg-tip position, m."""
        return np.asarray(self.request("tip")["tip"], float)

    def kill(self) -> None:
        """End the server process at once (SIGKILL): a robot that disappears mid-motion."""
        if self.alive():
            self.process.kill()
            self.process.wait(timeout=10)
        self._drop_channel()

    def close(self) -> None:
        """Stop the server process (terminate, then kill after 5 s) and remove its files."""
        self._drop_channel()
        if self.process is not None:
            if self.process.poll() is None:
                self.process.terminate()
                try:
                    self.process.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    self.process.kill()
                    self.process.wait(timeout=5)
            if self.process.stdout is not None:
                self.process.stdout.close()
            self._stderr.close()
        path = getattr(self, "_world_path", None)
        if path and os.path.exists(path):
            os.unlink(path)


if __name__ == "__main__":
    sys.exit(main())

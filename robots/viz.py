"""meshcat scenes of the Panda, the peg-in-hole scene, trajectories, covariance tubes and animations.

meshcat is imported lazily (``import robots`` does not need it). A :class:`SceneViewer` records every
meshcat command offline (no server, no port): :meth:`SceneViewer.save_html` writes meshcat's self-contained
static page (``Visualizer.static_html``: three.js viewer and all meshes/animations embedded; it opens from
``file://`` with no server), and :meth:`SceneViewer.serve` starts meshcat's live server on 127.0.0.1 and
replays the scene into it.

Example
-------
>>> viewer = SceneViewer(panda, scene)                         # doctest: +SKIP
>>> viewer.add_demos(demos); viewer.add_trajectory("gmr-gp", mean, (0.1, 0.4, 0.9))
>>> viewer.add_covariance_tube("gmr-gp", mean, cov, (0.1, 0.4, 0.9)); viewer.animate(log)
>>> viewer.save_html("peg_in_hole.html")
"""

from __future__ import annotations

import base64
import contextlib
import html
import io
import logging
import os
import warnings
from collections.abc import Callable, Mapping

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike

from ._checks import as_array, positive
from ._files import atomic_write
from .panda import Panda
from .physics import bore_boxes
from .rotations import rotation_from_quaternion
from .scene import PegInHoleScene

__all__ = ["SceneViewer", "rgb_to_hex", "METHOD_COLORS"]

log = logging.getLogger(__name__)

#: Default colours for reference lines, one per method (r, g, b in [0, 1]).
METHOD_COLORS = [
    (0.12, 0.47, 0.71),
    (1.00, 0.50, 0.05),
    (0.17, 0.63, 0.17),
    (0.84, 0.15, 0.16),
    (0.58, 0.40, 0.74),
    (0.55, 0.34, 0.29),
]
_DEMO_GRAY = (0.55, 0.55, 0.55)
_ROBOT_COLOR = (0.92, 0.92, 0.92)


def _import_meshcat():
    try:
        with warnings.catch_warnings():  # meshcat's server imports a deprecated pyzmq module: not the user's concern
            warnings.filterwarnings("ignore", message=r"zmq\.eventloop\.ioloop is deprecated",
                                    category=DeprecationWarning)
            import meshcat
            import meshcat.animation
            import meshcat.geometry
            import meshcat.transformations
    except ImportError as exc:  # meshcat, or one of its own imports (umsgpack, zmq, IPython, PIL), missing
        raise ImportError(
            f"robots.viz needs meshcat >= 0.3.2 (pip install 'gmrgp[robots]' or pip install meshcat): {exc}"
        ) from exc
    return meshcat


def rgb_to_hex(color: ArrayLike | int | str) -> int:
    """``(r, g, b)`` in [0, 1] (or an int 0xRRGGBB) -> int 0xRRGGBB."""
    if isinstance(color, (int, np.integer)):
        if not 0 <= int(color) <= 0xFFFFFF:
            raise ValueError(f"color {color!r} is not a 24-bit 0xRRGGBB integer")
        return int(color)
    c = as_array(color, (3,), "color", "(r, g, b) in [0, 1]")
    if np.any(c < 0) or np.any(c > 1):
        raise ValueError(f"color components must be in [0, 1], got {tuple(c)}")
    r, g, b = (int(round(255 * v)) for v in c)
    return (r << 16) | (g << 8) | b


class _RecordingWindow:
    """Stands in for meshcat's ``ViewerWindow``: keeps the scene tree like meshcat's server does.

    ``get_scene`` returns the same self-contained page as the server's ``get_scene`` command (the viewer's
    ``main.min.js`` inlined, one base64 msgpack blob per scene-tree entry), so
    ``meshcat.Visualizer(window=_RecordingWindow()).static_html()`` works without a server.
    """

    def __init__(self):
        from meshcat.servers.tree import SceneTree

        self.tree = SceneTree()
        self.commands = []  # every command in order, for replay into a live server

    def send(self, command: object) -> None:
        import umsgpack
        from meshcat.servers.tree import SceneTree, find_node

        data = command.lower()
        kind = data["type"]
        path = [p for p in data["path"].split("/") if p]
        blob = umsgpack.packb(data)
        self.commands.append(command)
        if kind == "delete":
            if path:
                parent = find_node(self.tree, path[:-1])
                parent.pop(path[-1], None)
            else:
                self.tree = SceneTree()
            return
        node = find_node(self.tree, path)
        if kind == "set_transform":
            node.transform = blob
        elif kind == "set_object":
            node.object = blob
            node.properties = []
        elif kind == "set_property":
            node.properties.append(blob)
        elif kind == "set_animation":
            node.animation = blob

    def get_scene(self) -> str:
        import meshcat
        from meshcat.servers.tree import walk

        blobs = []
        for node in walk(self.tree):
            if node.object is not None:
                blobs.append(node.object)
            blobs.extend(node.properties)
            if node.transform is not None:
                blobs.append(node.transform)
            if node.animation is not None:
                blobs.append(node.animation)
        commands = "".join(
            'fetch("data:application/octet-binary;base64,{}")\n'
            "    .then(res => res.arrayBuffer())\n"
            "    .then(buffer => viewer.handle_command_bytearray(new Uint8Array(buffer)));\n".format(
                base64.b64encode(b).decode("ascii")
            )
            for b in blobs
        )
        js_path = os.path.join(os.path.dirname(meshcat.__file__), "viewer", "dist", "main.min.js")
        with open(js_path, encoding="utf-8") as f:
            js = f.read()
        return (
            "<!DOCTYPE html>\n<html>\n<head><meta charset=utf-8><title>MeshCat</title></head>\n<body>\n"
            '<div id="meshcat-pane"></div>\n<script>\n' + js + "\n</script>\n<script>\n"
            'var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));\n'
            + commands
            + "</script>\n<style>body {margin: 0; } #meshcat-pane {width: 100vw; height: 100vh; overflow: hidden;}"
            "</style>\n</body>\n</html>\n"
        )


class SceneViewer:
    """A meshcat scene of the Panda holding its peg, and of a :class:`robots.PegInHoleScene`.

    Parameters
    ----------
    panda : Panda
    scene : PegInHoleScene, optional
        Table, obstacle, pedestal and hollow cylinder to draw.
    q : array-like, shape (7,), optional
        Initial posture; defaults to ``panda.q_home``.
    robot_color : (r, g, b) or int, optional
        Colour of the robot links (meshcat applies one material per mesh); light gray by default.
    meshes : {"visual", "collision"}, default "visual"
        The detailed COLLADA meshes (~15 MB page) or the light STL collision meshes and finger boxes
        (~1 MB page).
    camera_position, camera_target : array-like, shape (3,)
        Where the camera is and what it looks at, world frame, m.

    Raises
    ------
    ImportError
        When meshcat is not installed (the message says how to install it).
    """

    def __init__(
        self,
        panda: Panda,
        scene: PegInHoleScene | None = None,
        q: ArrayLike | None = None,
        robot_color: ArrayLike = None,
        meshes: str = "visual",
        camera_position: ArrayLike = (1.25, -0.95, 0.75),
        camera_target: ArrayLike = (0.35, 0.0, 0.2),
    ):
        self._mc = _import_meshcat()
        if not isinstance(panda, Panda):
            raise TypeError(f"panda must be a robots.Panda, got {type(panda).__name__}")
        if scene is not None and not isinstance(scene, PegInHoleScene):
            raise TypeError(f"scene must be a robots.PegInHoleScene or None, got {type(scene).__name__}")
        if meshes not in ("visual", "collision"):
            raise ValueError(f"meshes must be 'visual' or 'collision', got {meshes!r}")
        self.panda, self.scene = panda, scene
        self.robot_color = rgb_to_hex(_ROBOT_COLOR if robot_color is None else robot_color)
        self._window = _RecordingWindow()
        self.vis = self._mc.Visualizer(window=self._window)
        self._server = None
        self._n_methods = 0
        self._data = panda.model.createData()
        self._meshes = meshes
        self._robots: dict[str, list] = {}  # root path -> [(relative path, offset)] of its links and peg
        self._scene_roots: dict[str, str] = {"robot": "scene"}  # robot root -> the tree entry of its scene
        self._sides: dict[str, str] = {}  # robot root -> "side_<name>/", the entry of what is drawn beside it
        self._legend: list[tuple[str, int]] = []  # (label, colour) rows of the page's legend
        self._animation = None  # one meshcat Animation holds every track (robots and moving objects)
        self._load_robot(meshes, "robot", self.robot_color)
        self._setup_view(camera_position, camera_target)
        if scene is not None:
            self._draw_scene(scene)
        else:
            self._draw_floor()
        self.show(panda.q_home if q is None else panda.check_configuration(q, "q"))

    # ------------------------------------------------------------------ robot
    def _load_robot(self, meshes: str, root: str, color: int):
        g = self._mc.geometry
        p = self.panda
        geom = p.geometry_model(meshes)
        self._geom = geom  # the same kinematic tree for every robot on the page
        self._geom_data = pin.GeometryData(geom)
        material = g.MeshLambertMaterial(color=color)
        self._link_paths = []
        self._link_offsets = []
        z_to_y = np.eye(4)
        z_to_y[:3, :3] = pin.utils.rotate("x", np.pi / 2)  # meshcat cylinders run along y, hpp-fcl's along z
        for obj in geom.geometryObjects:
            path, shape = obj.meshPath, obj.geometry
            kind_name = type(shape).__name__
            offset = None
            if path.endswith(".dae"):
                mesh = g.DaeMeshGeometry.from_file(path)
            elif path.endswith(".stl"):
                mesh = g.StlMeshGeometry.from_file(path)
            elif path.endswith(".obj"):
                mesh = g.ObjMeshGeometry.from_file(path)
            elif kind_name == "Box":
                mesh = g.Box((2.0 * np.asarray(shape.halfSide)).tolist())
            elif kind_name == "Sphere":
                mesh = g.Sphere(float(shape.radius))
            elif kind_name in ("Cylinder", "Capsule"):
                length = 2.0 * float(shape.halfLength) + (2.0 * float(shape.radius) if kind_name == "Capsule" else 0.0)
                mesh, offset = g.Cylinder(length, float(shape.radius)), z_to_y
            else:
                log.warning("skipping robot geometry %s (%s is not supported)", obj.name, kind_name)
                self._link_paths.append(None)
                self._link_offsets.append(None)
                continue
            name = f"{root}/{obj.name}"
            self.vis[name].set_object(mesh, material)
            self._link_paths.append(name)
            self._link_offsets.append(offset)
        # the peg: meshcat cylinders run along their local y axis; the peg runs from the tip up -z_tool,
        # drawn with an extra 3 cm inside the fingers
        L = p.peg_length + 0.03
        self.vis[f"{root}/peg"].set_object(
            g.Cylinder(L, p.peg_radius), g.MeshLambertMaterial(color=rgb_to_hex((0.85, 0.65, 0.13)))
        )
        self._peg_offset = pin.SE3(pin.utils.rotate("x", np.pi / 2), np.array([0.0, 0.0, -L / 2])).homogeneous
        self._robots[root] = [None if path is None else path[len(root) + 1:] for path in self._link_paths]

    def add_robot(self, name: str, color: ArrayLike | int | None = None, q: ArrayLike | None = None,
                  offset: ArrayLike | None = None) -> str:
        """A further Panda on the page (e.g. one per method), under the tree entry ``robot_<name>``.

        Each robot is its own entry of the meshcat controls (tick it to show or hide it); :meth:`animate` and
        :meth:`show` take ``robot=name``. Uses the first robot's meshes. Returns the entry's path.

        ``offset`` (3,), m, world frame, puts this robot beside the first one instead of in its place (two robots
        in one place z-fight: their surfaces coincide wherever their motions agree). The robot's base moves by
        ``offset``, and so does everything drawn for it: with a scene, a copy of the scene (``side_<name>/scene``,
        moved by ``animate(..., robot=name, scene_at=...)``), and the paths given to ``add_trajectory(...,
        robot=name)``. Its joint motion is unchanged: it inserts into its own copy of the hole.
        """
        root = f"robot_{_clean(name)}"
        if root in self._robots:
            raise ValueError(f"a robot named {name!r} is already on the page")
        self._load_robot(self._meshes, root, rgb_to_hex(_ROBOT_COLOR if color is None else color))
        if offset is not None:
            shift = self._mc.transformations.translation_matrix(as_array(offset, (3,), "offset", "m, world frame"))
            self.vis[root].set_transform(shift)
            side = f"side_{_clean(name)}"
            self.vis[side].set_transform(shift)
            self._sides[root] = f"{side}/"
            if self.scene is not None:
                self._draw_scene(self.scene, f"{side}/scene")
                self._scene_roots[root] = f"{side}/scene"
        self.show(self.panda.q_home if q is None else q, robot=name)
        return root

    def add_legend(self, entries: Mapping[str, ArrayLike | int]) -> None:
        """A legend on the page: one row per ``label: colour`` (e.g. each method and its robot's colour), in the
        top left corner of the static page, above the scene. Further calls add rows."""
        if not isinstance(entries, Mapping) or not entries:
            raise TypeError("entries must be a non-empty mapping label -> colour")
        self._legend += [(str(label), rgb_to_hex(color)) for label, color in entries.items()]

    def _root(self, robot: str | None) -> str:
        root = "robot" if robot is None else f"robot_{_clean(robot)}"
        if root not in self._robots:
            names = [r[len("robot_"):] for r in self._robots if r != "robot"]
            raise ValueError(f"no robot named {robot!r} on the page (added: {names}; None is the first one)")
        return root

    def _link_transforms(self, q, root: str = "robot"):
        model, data = self.panda.model, self._data
        pin.forwardKinematics(model, data, q)
        pin.updateGeometryPlacements(model, data, self._geom, self._geom_data)
        out = {}
        for i, (path, offset) in enumerate(zip(self._robots[root], self._link_offsets)):
            if path is not None:
                T = self._geom_data.oMg[i].homogeneous
                out[f"{root}/{path}"] = T if offset is None else T @ offset
        oMt = pin.updateFramePlacement(model, data, self.panda.tool_frame_id).homogeneous
        out[f"{root}/peg"] = oMt @ self._peg_offset
        return out

    def show(self, q: ArrayLike, robot: str | None = None) -> None:
        """Put a robot (the first one, or the one :meth:`add_robot` named ``robot``) in configuration ``q`` (7,)."""
        q = self.panda.check_configuration(q, "q")
        for path, T in self._link_transforms(q, self._root(robot)).items():
            self.vis[path].set_transform(T)

    def set_visible(self, path: str, visible: bool) -> None:
        """Show or hide a tree entry (e.g. ``"robot_MOGP"``, ``"trajectories"``), as its tick box in the controls."""
        self.vis[str(path)].set_property("visible", bool(visible))

    # ------------------------------------------------------------------ scene
    def _setup_view(self, camera_position, camera_target):
        cam = as_array(camera_position, (3,), "camera_position", "m, world frame")
        target = as_array(camera_target, (3,), "camera_target", "m, world frame")
        self.vis["/Grid"].set_property("visible", False)
        self.vis["/Axes"].set_property("visible", False)
        # meshcat's orbit controls look at the world origin, whatever the camera's frames: the scene's root
        # (/meshcat, under which everything of this page is drawn) is moved by -target, so the camera looks at
        # camera_target; the camera sits at camera_position - camera_target in a y-up frame
        self.vis.set_transform(self._mc.transformations.translation_matrix(-target))
        rel = cam - target
        self.vis["/Cameras/default/rotated/<object>"].set_property("position", [rel[0], rel[2], -rel[1]])

    def _draw_floor(self):
        """A light floor under the robot (z = 0, the base's plane) when there is no scene with its table."""
        g, tf = self._mc.geometry, self._mc.transformations
        self.vis["floor"].set_object(g.Box([1.6, 1.6, 0.01]),
                                     g.MeshLambertMaterial(color=rgb_to_hex((0.80, 0.80, 0.78))))
        self.vis["floor"].set_transform(tf.translation_matrix([0.3, 0.0, -0.005]))

    def _draw_scene(self, scene: PegInHoleScene, prefix: str = "scene"):
        g = self._mc.geometry
        tf = self._mc.transformations
        top = scene.table_height
        self.vis[f"{prefix}/table"].set_object(
            g.Box([1.4, 1.4, 0.03]), g.MeshLambertMaterial(color=rgb_to_hex((0.62, 0.47, 0.33)))
        )
        self.vis[f"{prefix}/table"].set_transform(tf.translation_matrix([0.3, 0.0, top - 0.015]))
        for name, box, color, opacity in (
            ("obstacle", scene.obstacle, (0.80, 0.20, 0.20), 0.85),
            ("pedestal", scene.pedestal, (0.45, 0.45, 0.50), 1.0),
        ):
            if box is None:
                continue
            material = g.MeshLambertMaterial(color=rgb_to_hex(color), opacity=opacity, transparent=opacity < 1)
            self.vis[f"{prefix}/{name}"].set_object(g.Box(box.size.tolist()), material)
            self.vis[f"{prefix}/{name}"].set_transform(tf.translation_matrix(box.center))
        c = scene.cylinder
        vertices, faces = _tube_mesh(c.inner_radius, c.outer_radius, c.height)
        self.vis[f"{prefix}/cylinder"].set_object(
            g.TriangularMeshGeometry(vertices, faces),
            g.MeshLambertMaterial(color=rgb_to_hex((0.20, 0.45, 0.75)), side=2),
        )
        self.vis[f"{prefix}/cylinder"].set_transform(tf.translation_matrix(c.base_center))

    # ------------------------------------------------------------------ overlays
    def add_trajectory(self, name: str, points: ArrayLike, color: ArrayLike | None = None,
                       linewidth: float = 3.0, robot: str | None = None) -> None:
        """A polyline through ``points`` (T, 3), e.g. one method's reference; colours cycle if omitted. With
        ``robot``, drawn beside that robot (moved by its ``offset``, see :meth:`add_robot`)."""
        pts = as_array(points, (-1, 3), "points", "positions, m")
        if len(pts) < 2:
            raise ValueError(f"points has {len(pts)} rows, a trajectory needs at least 2")
        if color is None:
            color = METHOD_COLORS[self._n_methods % len(METHOD_COLORS)]
            self._n_methods += 1
        g = self._mc.geometry
        material = g.LineBasicMaterial(color=rgb_to_hex(color), linewidth=linewidth)
        line = g.Line(g.PointsGeometry(pts.T.astype(np.float32)), material)
        side = self._sides.get(self._root(robot), "") if robot is not None else ""
        self.vis[f"{side}trajectories/{_clean(name)}"].set_object(line)

    def add_demos(self, demos: list[ArrayLike], color: ArrayLike = _DEMO_GRAY) -> None:
        """Demonstrated trajectories, a list of (T_i, 3) arrays, as thin gray lines."""
        if len(demos) == 0:
            raise ValueError("demos is empty")
        g = self._mc.geometry
        for i, demo in enumerate(demos):
            pts = as_array(demo, (-1, 3), f"demos[{i}]", "positions, m")
            self.vis[f"demos/{i}"].set_object(
                g.Line(g.PointsGeometry(pts.T.astype(np.float32)), g.LineBasicMaterial(color=rgb_to_hex(color)))
            )

    def add_covariance_tube(
        self, name: str, mean: ArrayLike, cov: ArrayLike, color: ArrayLike = None, every: int = 5,
        n_std: float = 1.0, opacity: float = 0.25
    ) -> None:
        """Ellipsoids of ``n_std`` standard deviations of ``cov`` (T, 3, 3) around ``mean`` (T, 3), every
        ``every``-th sample."""
        mean = as_array(mean, (-1, 3), "mean", "positions, m")
        cov = as_array(cov, (len(mean), 3, 3), "cov", "one 3x3 covariance per mean row")
        every = int(every)
        if every < 1:
            raise ValueError(f"every must be >= 1, got {every}")
        n_std = positive(n_std, "n_std")
        w, V = np.linalg.eigh(0.5 * (cov + np.swapaxes(cov, 1, 2)))
        if np.any(w < -1e-12 * np.maximum(1.0, np.abs(w).max())):
            raise ValueError("cov must be positive semi-definite")
        V = V * np.where(np.linalg.det(V) < 0, -1.0, 1.0)[:, None, None]  # proper rotations
        radii = n_std * np.sqrt(np.clip(w, 1e-12, None))
        g = self._mc.geometry
        if color is None:
            color = METHOD_COLORS[(self._n_methods - 1) % len(METHOD_COLORS)] if self._n_methods else METHOD_COLORS[0]
        material = g.MeshLambertMaterial(color=rgb_to_hex(color), opacity=opacity, transparent=True)
        base = f"tubes/{_clean(name)}"
        for j, t in enumerate(range(0, len(mean), every)):
            T = np.eye(4)
            T[:3, :3] = V[t]
            T[:3, 3] = mean[t]
            self.vis[f"{base}/{j}"].set_object(g.Ellipsoid(radii[t].tolist()), material)
            self.vis[f"{base}/{j}"].set_transform(T)

    def add_tilted_bore(self, name: str, rim: ArrayLike, axis: ArrayLike, inner_radius: float, depth: float,
                 wall_thickness: float = 0.01, color: ArrayLike = (0.20, 0.45, 0.75)) -> None:
        """A straight bore of any orientation (e.g. :class:`robots.tilted_hole.TiltedBore`): a hollow cylinder
        whose top opening is centred at ``rim`` (3,) and whose axis points out of it along ``axis`` (3,)."""
        rim = as_array(rim, (3,), "rim", "centre of the opening, m")
        axis = as_array(axis, (3,), "axis", "unit vector out of the bore")
        n = np.linalg.norm(axis)
        if not n > 0:
            raise ValueError("axis must be non-zero")
        axis = axis / n
        tilt = np.cross([0.0, 0.0, 1.0], axis)
        angle = float(np.arctan2(np.linalg.norm(tilt), axis[2]))
        rot = pin.exp3(np.zeros(3) if angle == 0.0 else tilt / np.linalg.norm(tilt) * angle)
        depth = positive(depth, "depth")
        r_in = positive(inner_radius, "inner_radius")
        vertices, faces = _tube_mesh(r_in, r_in + positive(wall_thickness, "wall_thickness"), depth)
        g = self._mc.geometry
        T = np.eye(4)
        T[:3, :3] = rot
        T[:3, 3] = rim - depth * axis  # the mesh's base at z = 0 of its frame
        path = f"scene/{_clean(name)}"
        self.vis[path].set_object(g.TriangularMeshGeometry(vertices, faces),
                                  g.MeshLambertMaterial(color=rgb_to_hex(color), side=2))
        self.vis[path].set_transform(T)

    def add_via_points(self, points: ArrayLike, color: ArrayLike = (0.95, 0.80, 0.10), radius: float = 0.012,
                       name: str = "via") -> None:
        """Spheres at the via-points (N, 3)."""
        pts = as_array(np.atleast_2d(points), (-1, 3), "points", "via-point positions, m")
        g = self._mc.geometry
        tf = self._mc.transformations
        material = g.MeshLambertMaterial(color=rgb_to_hex(color))
        for i, p in enumerate(pts):
            self.vis[f"{_clean(name)}/{i}"].set_object(g.Sphere(positive(radius, "radius")), material)
            self.vis[f"{_clean(name)}/{i}"].set_transform(tf.translation_matrix(p))

    def animate(self, motion: object, fps: float = 30.0, times: ArrayLike | None = None, repetitions: int = 1,
                robot: str | None = None, scene_at: Callable[[float], PegInHoleScene] | None = None) -> int:
        """Animate a robot along a simulation log or a joint trajectory (part of the static page too).

        Every call adds its tracks to the page's one animation (the robots and objects play together, from
        frame 0 = the motion's first time).

        Parameters
        ----------
        motion : SimulationLog or array-like, shape (T, 7)
        fps : float
            Frames per second of the animation (the motion is resampled to it); the same in every call.
        times : array-like, shape (T,), optional
            Sample times of a joint trajectory; defaults to ``arange(T) / fps``.
        repetitions : int, default 1
        robot : str, optional
            Which robot (a name given to :meth:`add_robot`); the first one by default.
        scene_at : callable, t -> PegInHoleScene, optional
            The scene at time t: its box, pedestal and cylinder move with it (translations of the scene drawn
            at construction; a moving scene, e.g. perceived or changed during the motion).

        Returns
        -------
        int
            Number of animation frames.
        """
        fps = positive(fps, "fps")
        if hasattr(motion, "q") and hasattr(motion, "t"):
            q, t = np.asarray(motion.q, dtype=float), np.asarray(motion.t, dtype=float)
        else:
            q = as_array(motion, (-1, 7), "motion", "joint trajectory, one configuration per row")
            t = np.arange(len(q)) / fps if times is None else as_array(times, (len(q),), "times")
        if len(q) == 0:
            raise ValueError("motion is empty")
        root = self._root(robot)
        if scene_at is not None and (self.scene is None or not callable(scene_at)):
            raise TypeError("scene_at must be a callable t -> PegInHoleScene, on a viewer made with a scene")
        if self._animation is None:
            self._animation = self._mc.animation.Animation(default_framerate=fps)
        elif self._animation.default_framerate != fps:
            raise ValueError(f"fps is {fps}, but the page's animation runs at {self._animation.default_framerate}")
        frames, idx = _frames(t, fps)
        anim, tf = self._animation, self._mc.transformations
        for f, (i, t_frame) in enumerate(zip(idx, frames)):
            transforms = self._link_transforms(q[i], root)
            if scene_at is not None:
                transforms.update(self._scene_transforms(scene_at(float(t_frame)), tf, self._scene_roots[root]))
            with anim.at_frame(self.vis, f) as frame:
                for path, T in transforms.items():
                    frame[path].set_transform(T)
        self.vis.set_animation(anim, play=True, repetitions=repetitions)
        return len(idx)

    def _scene_transforms(self, scene: PegInHoleScene, tf, prefix: str = "scene") -> dict[str, np.ndarray]:
        if not isinstance(scene, PegInHoleScene):
            raise TypeError(f"scene_at returned a {type(scene).__name__}, expected a robots.PegInHoleScene")
        out = {f"{prefix}/cylinder": tf.translation_matrix(scene.cylinder.base_center)}
        for name, box in (("obstacle", scene.obstacle), ("pedestal", scene.pedestal)):
            drawn = getattr(self.scene, name)
            if (box is None) != (drawn is None):
                raise ValueError(f"scene_at gives a scene {'with' if box is not None else 'without'} a {name}, "
                                 f"unlike the one drawn")
            if box is not None:
                out[f"{prefix}/{name}"] = tf.translation_matrix(box.center)
        return out

    # ------------------------------------------------------------------ contact (a MuJoCo run)
    def add_bore(self, plant: object, opacity: float = 0.3, color: ArrayLike = (0.20, 0.45, 0.75)) -> None:
        """Draw the physical bore of ``plant`` (a ``robots.physics.MujocoPlant``: its boxes, chamfer included)
        transparent, in place of the scene's kinematic cylinder (hidden), so the peg shows inside the hole."""
        if self.scene is None or getattr(plant, "scene", None) is None:
            raise ValueError("add_bore needs a viewer made with a scene and a plant with one")
        g, c = self._mc.geometry, plant.scene.cylinder
        material = g.MeshLambertMaterial(color=rgb_to_hex(color), opacity=positive(opacity, "opacity"),
                                         transparent=True, depthWrite=False)
        self.set_visible("scene/cylinder", False)
        boxes = bore_boxes(c.base_center[:2], float(c.base_center[2]), c.height, plant.bore_radius, plant.bore)
        for i, b in enumerate(boxes):
            path = f"scene/bore/{i}"
            self.vis[path].set_object(g.Box((2.0 * b["half"]).tolist()), material)
            T = pin.SE3(rotation_from_quaternion(b["quat"]), np.asarray(b["pos"], float)).homogeneous
            self.vis[path].set_transform(T)

    def add_contact_forces(self, log: object, fps: float = 30.0, newtons_per_metre: float = 2000.0,
                           max_length: float = 0.2, color: ArrayLike = (0.90, 0.10, 0.10)) -> int:
        """Animate the contact forces of a MuJoCo run as arrows, one per pair of bodies, with the robot.

        Each arrow starts at the pair's contact point (force-weighted mean) and points along the force on the robot
        part, ``|F| / newtons_per_metre`` long (2000 N/m: 20 N is 1 cm), at most ``max_length``; it vanishes
        without contact. Call it with the ``fps`` of :meth:`animate` (the frames are the same).

        Parameters
        ----------
        log : SimulationLog
            With ``contacts`` (a run of ``robots.simulate(..., plant=...)``).

        Returns
        -------
        int
            Number of arrows (pairs).
        """
        contacts = getattr(log, "contacts", None)
        if contacts is None:
            raise ValueError("log has no contacts: simulate with plant='mujoco' or a MujocoPlant")
        fps, k = positive(fps, "fps"), 1.0 / positive(newtons_per_metre, "newtons_per_metre")
        max_length = positive(max_length, "max_length")
        if self._animation is None:
            self._animation = self._mc.animation.Animation(default_framerate=fps)
        elif self._animation.default_framerate != fps:
            raise ValueError(f"fps is {fps}, but the page's animation runs at {self._animation.default_framerate}")
        g, tf = self._mc.geometry, self._mc.transformations
        material = g.MeshLambertMaterial(color=rgb_to_hex(color))
        _, idx = _frames(np.asarray(log.t, float), fps)
        anim = self._animation
        for pair in sorted(contacts.forces):
            base = f"contacts/{_clean(pair[0])}-{_clean(pair[1])}".replace(" ", "_")
            self.vis[f"{base}/shaft"].set_object(g.Cylinder(0.8, 0.0025), material)  # along y, unit length
            self.vis[f"{base}/shaft"].set_transform(tf.translation_matrix([0.0, 0.4, 0.0]))
            self.vis[f"{base}/head"].set_object(g.Cylinder(0.2, 0.0, radiusTop=0.0, radiusBottom=0.007), material)
            self.vis[f"{base}/head"].set_transform(tf.translation_matrix([0.0, 0.9, 0.0]))
            force, point = contacts.forces[pair], contacts.points[pair]
            for f, i in enumerate(idx):
                F = force[i]
                size = float(np.linalg.norm(F))
                length = min(size * k, max_length)
                with anim.at_frame(self.vis, f) as frame:
                    if size == 0.0 or not np.all(np.isfinite(point[i])):
                        frame[base].set_property("scale", "vector3", [1e-6, 1e-6, 1e-6])
                        continue
                    frame[base].set_transform(pin.SE3(_y_to(F / size), point[i]).homogeneous)
                    frame[base].set_property("scale", "vector3", [1.0, length, 1.0])
        self.vis.set_animation(anim, play=True)
        return len(contacts.forces)

    # ------------------------------------------------------------------ output
    def static_html(self) -> str:
        """The self-contained page (meshcat ``Visualizer.static_html``), with the legend of :meth:`add_legend`."""
        page = self.vis.static_html()
        if not self._legend:
            return page
        rows = "".join(f'<div><span style="display:inline-block;width:14px;height:14px;margin-right:6px;'
                       f'vertical-align:middle;background:#{color:06x};border:1px solid #555"></span>'
                       f'{html.escape(label)}</div>' for label, color in self._legend)
        legend = (f'<div id="legend" style="position:absolute;top:10px;left:10px;z-index:10;padding:6px 10px;'
                  f'background:rgba(255,255,255,0.85);font:14px sans-serif;line-height:1.6;border-radius:4px">'
                  f'{rows}</div>')
        at = page.rfind("</body>")
        return page[:at] + legend + page[at:] if at >= 0 else page + legend

    def save_html(self, path: str | os.PathLike) -> str:
        """Write the self-contained static page to ``path`` and return the path."""
        path = os.fspath(path)
        _write_atomically(path, self.static_html())
        return path

    def serve(self, zmq_url: str | None = None) -> str:
        """Start meshcat's live server on 127.0.0.1 (or connect to ``zmq_url``), replay the scene; return the URL."""
        if self._server is None:
            with contextlib.redirect_stdout(io.StringIO()):  # meshcat prints the URL; libraries do not print
                self._server = self._mc.Visualizer(zmq_url=zmq_url)
            for command in self._window.commands:
                self._server.window.send(command)
            log.info("meshcat server at %s", self._server.url())
        return self._server.url()

    def close(self) -> None:
        """Stop the live server if :meth:`serve` started one."""
        if self._server is not None:
            proc = getattr(self._server.window, "server_proc", None)
            if proc is not None:
                proc.kill()
                proc.wait()
            self._server = None


def _frames(t: np.ndarray, fps: float) -> tuple[np.ndarray, np.ndarray]:
    """Animation frame times at ``fps`` over ``t``'s span and the sample shown at each (the first at or after)."""
    frames = np.arange(t[0], t[-1] + 0.5 / fps, 1.0 / fps)
    return frames, np.clip(np.searchsorted(t, frames), 0, len(t) - 1)


def _y_to(direction: np.ndarray) -> np.ndarray:
    """A rotation taking the y axis to the unit vector ``direction`` (3, 3)."""
    return pin.Quaternion.FromTwoVectors(np.array([0.0, 1.0, 0.0]), np.asarray(direction, float)).toRotationMatrix()


def _clean(name: str) -> str:
    name = str(name).strip().replace("/", "_")
    if not name:
        raise ValueError("name must not be empty")
    return name


def _tube_mesh(r_in: float, r_out: float, height: float, n: int = 48):
    """Vertices (V, 3) and triangles (F, 3) of a hollow cylinder with its base at z = 0."""
    a = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    ring = np.stack([np.cos(a), np.sin(a)], axis=1)
    corners = ((r_out, 0.0), (r_out, height), (r_in, height), (r_in, 0.0))
    rings = [np.column_stack([r * ring, np.full(n, z)]) for r, z in corners]
    vertices = np.vstack(rings).astype(np.float32)
    i = np.arange(n)
    j = (i + 1) % n
    faces = []
    for k in range(4):  # outer wall, top annulus, inner wall, bottom annulus: ring k to ring k+1
        a0, b0 = k * n, ((k + 1) % 4) * n
        faces.append(np.column_stack([a0 + i, a0 + j, b0 + j]))
        faces.append(np.column_stack([a0 + i, b0 + j, b0 + i]))
    return vertices, np.vstack(faces).astype(np.uint32)


def _write_atomically(path: str, text: str) -> None:
    """``text`` to ``path`` by the layer's atomic writer (:func:`robots._files.atomic_write`): a failed write
    leaves the previous page."""
    with atomic_write(path, "w") as f:
        f.write(text)

"""robots.viz: the meshcat scene, its self-contained static page, and a headless-Chromium render of it."""

import base64
import os
import re
import sys

import numpy as np
import pytest
from conftest import set_object_paths

import robots
import robots.peg.task

pytest.importorskip("meshcat")
from robots.viz import SceneViewer  # noqa: E402

MAGENTA = (1.0, 0.0, 1.0)


@pytest.fixture(scope="module")
def panda():
    return robots.Panda()


def _decoded_commands(html):
    import umsgpack

    blobs = re.findall(r'fetch\("data:application/octet-binary;base64,([A-Za-z0-9+/=]+)"\)', html)
    return [umsgpack.unpackb(base64.b64decode(b)) for b in blobs]


def _populated_viewer(panda, scene, **kwargs):
    viewer = SceneViewer(panda, scene, **kwargs)
    s = np.linspace(0, 1, 40)[:, None]
    start, above, inside = robots.peg.task.START_POSITION, scene.approach_point(0.05), scene.insertion_target(0.04)
    mean = np.vstack([start + s * (above - start), above + s * (inside - above)])
    viewer.add_demos([mean + [0.0, 0.0, 0.2 - 0.2 * s[0, 0]] + 0.01 * i for i in range(3)])
    viewer.add_trajectory("gmr_gp", mean)
    viewer.add_trajectory("baseline", mean + [0.0, 0.03, 0.0])
    viewer.add_covariance_tube("gmr_gp", mean, np.tile(np.diag([1e-4, 4e-4, 2e-4]), (len(mean), 1, 1)), every=8)
    viewer.add_via_points([above, inside])
    plan = robots.CartesianPlan.minimum_jerk(start, above, 0.5, stiffness=400.0)
    n_frames = viewer.animate(robots.simulate(panda, plan), fps=20)
    return viewer, n_frames


def test_static_page_is_self_contained_and_holds_the_scene(panda, tmp_path):
    viewer, n_frames = _populated_viewer(panda, robots.peg.task.new_situation_scene(), meshes="collision")
    path = viewer.save_html(tmp_path / "scene.html")
    html = open(path, encoding="utf-8").read()
    assert not re.search(r"<(script|link|img)[^>]+(src|href)=", html)  # no external assets: opens offline
    commands = _decoded_commands(html)
    paths = {c.get("path", "") for c in commands if c["type"] == "set_object"}
    for expected in (
        "robot/panda_link0_0",
        "robot/peg",
        "scene/table",
        "scene/obstacle",
        "scene/cylinder",
        "trajectories/gmr_gp",
        "trajectories/baseline",
        "demos/2",
        "tubes/gmr_gp/0",
        "via/1",
    ):
        assert any(p.endswith(expected) for p in paths), expected
    animations = [c for c in commands if c["type"] == "set_animation"]
    assert len(animations) == 1 and n_frames == 11  # 0.5 s at 20 fps
    tracks = {a["path"] for a in animations[0]["animations"]}
    assert any(p.endswith("robot/panda_link7_0") for p in tracks) and any(p.endswith("robot/peg") for p in tracks)


def test_meshcat_missing_gives_a_clear_error(panda, monkeypatch):
    for name in [m for m in sys.modules if m == "meshcat" or m.startswith("meshcat.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "meshcat", None)
    with pytest.raises(ImportError, match=r"robots.viz needs meshcat .*pip install"):
        SceneViewer(panda)


def test_bad_viewer_input(panda):
    viewer = SceneViewer(panda, meshes="collision")
    with pytest.raises(ValueError, match=r"points has shape \(5, 2\)"):
        viewer.add_trajectory("x", np.zeros((5, 2)))
    with pytest.raises(ValueError, match=r"cov has shape \(4, 3\)"):
        viewer.add_covariance_tube("x", np.zeros((4, 3)), np.zeros((4, 3)))
    with pytest.raises(ValueError, match=r"color components must be in \[0, 1\]"):
        viewer.add_trajectory("x", np.zeros((5, 3)), color=(2.0, 0.0, 0.0))
    with pytest.raises(ValueError, match=r"motion has shape \(3, 6\)"):
        viewer.animate(np.zeros((3, 6)))
    with pytest.raises(ValueError, match="meshes must be"):
        SceneViewer(panda, meshes="fancy")


@pytest.mark.slow  # meshcat starts its server (meshcat-server) as a subprocess
def test_live_server_on_localhost(panda):
    pytest.importorskip("zmq")
    viewer = SceneViewer(panda, robots.peg.task.demonstration_scene(), meshes="collision")
    try:
        url = viewer.serve()
        assert url.startswith("http://127.0.0.1:")
    finally:
        viewer.close()


def _magenta(img):
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return (r > 0.35) & (b > 0.35) & (g < 0.5 * np.minimum(r, b))


@pytest.mark.slow  # headless Chromium as a subprocess
@pytest.mark.browser
def test_static_page_renders_in_headless_chromium(panda, tmp_path, screenshot):
    """The saved page opens from file:// with no server: the scene renders and the robot is visible."""
    scene = robots.peg.task.new_situation_scene()
    viewer, _ = _populated_viewer(panda, scene, robot_color=MAGENTA)
    img = screenshot(viewer.save_html(tmp_path / "robot.html"), tmp_path / "robot.png", tmp_path / "p1")
    assert img.shape[:2] == (600, 800)
    assert img.std() > 0.05 and len(np.unique((img * 255).astype(np.uint8).reshape(-1, 3), axis=0)) > 200
    robot_pixels = _magenta(img).mean()
    assert robot_pixels > 0.01, f"only {robot_pixels:.4f} of the pixels show the (magenta) robot"
    table = (img[..., 0] > img[..., 1]) & (img[..., 1] > img[..., 2] + 0.05) & (img[..., 0] > 0.4)
    assert table.mean() > 0.05  # the brown table top
    # the same scene with a gray robot has no magenta: those pixels are the robot's
    gray, _ = _populated_viewer(panda, scene, meshes="collision")
    ref = screenshot(gray.save_html(tmp_path / "gray.html"), tmp_path / "gray.png", tmp_path / "p2")
    assert _magenta(ref).mean() < 1e-3


CYAN = (0.0, 1.0, 1.0)


def _cyan(img):
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return (g > 0.35) & (b > 0.35) & (r < 0.5 * np.minimum(g, b))


def _moving_scene(scene):
    """The box slides 0.1 m along y over the first 0.4 s; the cylinder moves 3 cm along x after 0.2 s."""
    def at(t):
        return robots.peg.task.moved_scene(scene, obstacle_by=(0.0, 0.25 * min(t, 0.4), 0.0),
                                              hole_by=(0.03 if t >= 0.2 else 0.0, 0.0, 0.0))
    return at


def _two_robot_viewer(panda, scene, first_color=MAGENTA, second_color=CYAN):
    viewer = SceneViewer(panda, scene, meshes="collision", robot_color=first_color)
    assert viewer.add_robot("MOGP", color=second_color) == "robot_MOGP"
    start = robots.peg.task.START_POSITION
    a = robots.simulate(panda, robots.CartesianPlan.minimum_jerk(start, start + [0.1, 0.1, 0.0], 0.5, stiffness=400.0))
    b = robots.simulate(panda, robots.CartesianPlan.minimum_jerk(start, start + [0.0, 0.2, -0.1], 0.5,
                                                                 stiffness=400.0))
    n_a = viewer.animate(a, fps=20, scene_at=_moving_scene(scene))
    n_b = viewer.animate(b, fps=20, robot="MOGP")
    return viewer, (a, b), (n_a, n_b)


def _track(animations, suffix, prop):
    clip = next(a["clip"] for a in animations if a["path"].endswith(suffix))
    keys = next(t["keys"] for t in clip["tracks"] if t["name"] == "." + prop)
    return np.array([k["time"] for k in keys]), np.array([k["value"] for k in keys])


def test_two_robots_and_moving_objects_in_one_animation(panda, tmp_path):
    """Each robot is its own tree entry; one animation holds both robots and the moving box and cylinder, at the
    positions of the scene at each frame and the tool positions of each log."""
    scene = robots.peg.task.new_situation_scene()
    viewer, logs, frames = _two_robot_viewer(panda, scene)
    html = open(viewer.save_html(tmp_path / "two.html"), encoding="utf-8").read()
    commands = _decoded_commands(html)
    paths = {c.get("path", "") for c in commands if c["type"] == "set_object"}
    for expected in ("robot/panda_link0_0", "robot/peg", "robot_MOGP/panda_link0_0", "robot_MOGP/peg"):
        assert any(p.endswith(expected) for p in paths), expected
    animations = [c for c in commands if c["type"] == "set_animation"]
    assert len(animations) == 1 and frames == (11, 11)
    tracks = animations[0]["animations"]
    at = _moving_scene(scene)
    t, box = _track(tracks, "scene/obstacle", "position")
    np.testing.assert_allclose(box, [at(f / 20).obstacle.center for f in t], atol=1e-6)  # frames at 20 fps
    assert np.ptp(box[:, 1]) == pytest.approx(0.1, abs=1e-6)
    _, cyl = _track(tracks, "scene/cylinder", "position")
    np.testing.assert_allclose(cyl, [at(f / 20).cylinder.base_center for f in t], atol=1e-6)
    # each peg follows its own robot's log (the peg's frame origin is L/2 above the tip along the vertical tool)
    for suffix, log in (("robot/peg", logs[0]), ("robot_MOGP/peg", logs[1])):
        t_peg, peg = _track(tracks, suffix, "position")
        tip = log.tool_position[np.clip(np.searchsorted(log.t, t_peg / 20), 0, len(log.t) - 1)]
        np.testing.assert_allclose(peg[:, :2], tip[:, :2], atol=2e-3)
    with pytest.raises(ValueError, match="no robot named 'GMR'"):
        viewer.animate(logs[0], fps=20, robot="GMR")
    with pytest.raises(ValueError, match="fps is 30"):
        viewer.animate(logs[0], fps=30)
    with pytest.raises(ValueError, match="already on the page"):
        viewer.add_robot("MOGP")


@pytest.mark.slow  # headless Chromium as a subprocess
@pytest.mark.browser
def test_each_robot_of_a_two_robot_page_renders(panda, tmp_path, screenshot):
    """Both robots render, and hiding one in the controls' tree (its visible property) leaves only the other."""
    scene = robots.peg.task.new_situation_scene()
    pixels = {}
    for hidden in (None, "robot", "robot_MOGP"):
        viewer, _, _ = _two_robot_viewer(panda, scene)
        if hidden:
            viewer.set_visible(hidden, False)
        name = hidden or "both"
        img = screenshot(viewer.save_html(tmp_path / f"{name}.html"), tmp_path / f"{name}.png", tmp_path / name)
        pixels[hidden] = (_magenta(img).mean(), _cyan(img).mean())
    assert pixels[None][0] > 0.005 and pixels[None][1] > 0.005, pixels  # both visible
    assert pixels["robot"][0] < 1e-3 and pixels["robot"][1] > 0.005, pixels  # only the second (cyan)
    assert pixels["robot_MOGP"][1] < 1e-3 and pixels["robot_MOGP"][0] > 0.005, pixels  # only the first (magenta)


def test_save_html_is_atomic(panda, tmp_path, monkeypatch):
    viewer = SceneViewer(panda, robots.peg.task.demonstration_scene(), meshes="collision")
    page = viewer.save_html(tmp_path / "page.html")
    before = open(page, encoding="utf-8").read()
    viewer.add_trajectory("path", np.array([[0.3, 0.0, 0.3], [0.4, 0.1, 0.3]]))  # the new page would differ

    def disk_full(fd):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "fsync", disk_full)  # the write of the new page fails after its data went out
    with pytest.raises(OSError, match="No space"):
        viewer.save_html(page)
    monkeypatch.undo()
    assert open(page, encoding="utf-8").read() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["page.html"]  # no temporary file left behind


@pytest.mark.slow
def test_meshcat_import_is_quiet_and_the_page_has_a_floor(tmp_path):
    import subprocess
    import sys

    code = "import robots.viz as v; v._import_meshcat()"
    run = subprocess.run([sys.executable, "-W", "error::DeprecationWarning", "-c", code], capture_output=True,
                         text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    import robots
    from robots.viz import SceneViewer

    bare = set_object_paths(SceneViewer(robots.Panda(), meshes="collision").static_html())
    viewer = SceneViewer(robots.Panda(), robots.peg.task.demonstration_scene(), meshes="collision")
    scene = set_object_paths(viewer.static_html())
    assert any(p.endswith("/floor") for p in bare) and not any(p.endswith("/floor") for p in scene)
    assert any(p.endswith("/table") for p in scene)



def _set_transforms(commands):
    return {c["path"]: np.array(c["matrix"], dtype=float).reshape(4, 4, order="F") for c in commands
            if c["type"] == "set_transform"}


def test_a_second_robot_beside_the_first_in_its_own_scene_with_a_legend(panda, tmp_path):
    """With an offset the second robot and its copy of the scene stand beside the first (no coinciding surfaces),
    its path is drawn beside it, the tool of its animation is where the log says plus the offset, and the legend
    lists every entry with its colour."""
    scene = robots.peg.task.new_situation_scene()
    offset = np.array([0.0, 1.4, 0.0])
    viewer = SceneViewer(panda, scene, meshes="collision", robot_color=MAGENTA, camera_position=(1.5, 0.7, 1.0),
                         camera_target=(0.45, 0.7, 0.1))
    viewer.add_robot("MOGP", color=CYAN, offset=offset)
    start = robots.peg.task.START_POSITION
    log = robots.simulate(panda, robots.CartesianPlan.minimum_jerk(start, start + [0.1, 0.0, 0.0], 0.3,
                                                                   stiffness=400.0))
    viewer.add_trajectory("MOGP", log.tool_position, robot="MOGP")
    viewer.animate(log, fps=20)
    viewer.animate(log, fps=20, robot="MOGP")
    viewer.add_legend({"left: GMR-based GP": MAGENTA, "right: MOGP": CYAN})
    html = open(viewer.save_html(tmp_path / "side.html"), encoding="utf-8").read()
    commands = _decoded_commands(html)
    objects = {c["path"] for c in commands if c["type"] == "set_object"}
    assert any(p.endswith("side_MOGP/scene/cylinder") for p in objects)
    assert any(p.endswith("side_MOGP/trajectories/MOGP") for p in objects)
    transforms = _set_transforms(commands)
    for root in ("/meshcat/robot_MOGP", "/meshcat/side_MOGP"):
        np.testing.assert_allclose(transforms[root][:3, 3], offset)
    # the page's root is moved so that the camera (which looks at the world origin) looks at camera_target
    np.testing.assert_allclose(transforms["/meshcat"][:3, 3], [-0.45, -0.7, -0.1])
    # both pegs play the same log; the second one's world position is its track plus the offset of its root
    tracks = next(c for c in commands if c["type"] == "set_animation")["animations"]
    _, first = _track(tracks, "/robot/peg", "position")
    _, second = _track(tracks, "robot_MOGP/peg", "position")
    np.testing.assert_allclose(second, first, atol=1e-9)
    for label, color in (("left: GMR-based GP", "#ff00ff"), ("right: MOGP", "#00ffff")):
        assert label in html and f"background:{color}" in html
    with pytest.raises(TypeError, match="entries"):
        viewer.add_legend({})

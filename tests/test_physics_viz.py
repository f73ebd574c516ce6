"""The meshcat page of a physical (MuJoCo) run: contact forces as arrows, the bore transparent so the peg shows
inside the hole; rendered by headless Chromium and checked pixel by pixel."""

import numpy as np
import pytest

pytest.importorskip("mujoco")
pytest.importorskip("meshcat")

import robots  # noqa: E402
import robots.peg.task
from robots.physics import MujocoPlant  # noqa: E402
from robots.viz import SceneViewer  # noqa: E402

GREEN = (0.0, 1.0, 0.0)


@pytest.fixture(scope="module")
def pressed():
    """The peg 3 cm down the bore, pushed 3 mm sideways into the wall by the impedance (0.4 s)."""
    panda = robots.Panda()
    scene = robots.peg.task.new_situation_scene(obstacle_xy=None)
    plant = MujocoPlant(panda, scene)
    inside = scene.insertion_target(0.03)
    q0 = panda.inverse_kinematics(inside, panda.vertical_rotation, panda.q_home)
    plan = robots.CartesianPlan.hold(inside + [0.003, 0.0, 0.0], 0.4, stiffness=400.0)
    log = robots.simulate(panda, plan, q0=q0, dq0=np.zeros(7), plant=plant)
    return panda, scene, plant, log


def _page(panda, scene, plant, log, tmp_path, name, arrows=True, opacity=0.3):
    target = scene.insertion_target(0.03)
    # meshcat's static page looks at the world origin: the camera sits beyond the hole on the line from the base
    camera = np.r_[1.35 * target[:2], target[2] + 0.1]
    viewer = SceneViewer(panda, scene, meshes="collision", camera_position=camera, camera_target=target)
    viewer.add_bore(plant, opacity=opacity)
    viewer.animate(log, fps=10)
    if arrows:
        assert viewer.add_contact_forces(log, fps=10, newtons_per_metre=20.0, color=GREEN) >= 1
    return viewer.save_html(tmp_path / f"{name}.html")


def _green(img):
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return (g > 0.4) & (r < 0.4 * g) & (b < 0.4 * g)


def _gold(img):
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return (r > g) & (g > b) & (r - b > 0.45)


def test_the_wall_force_is_logged_where_the_peg_presses(pressed):
    _, scene, _, log = pressed
    f = log.contacts.force("peg", ("bore wall", "bore chamfer"))[-1]
    assert f[0] < -1.0  # the wall pushes back against the +x push
    point = log.contacts.points[next(p for p in log.contacts.forces if p[1] == "bore wall")][-1]
    assert np.hypot(*(point[:2] - scene.cylinder.base_center[:2])) == pytest.approx(0.0085, abs=5e-4)


@pytest.mark.slow
@pytest.mark.browser
def test_physical_page_shows_force_arrows_and_the_peg_in_the_bore(pressed, tmp_path, screenshot):
    panda, scene, plant, log = pressed
    img = screenshot(_page(panda, scene, plant, log, tmp_path, "arrows"), tmp_path / "arrows.png", tmp_path / "p1")
    bare = screenshot(_page(panda, scene, plant, log, tmp_path, "bare", arrows=False), tmp_path / "bare.png",
                      tmp_path / "p2")
    opaque = screenshot(_page(panda, scene, plant, log, tmp_path, "opaque", arrows=False, opacity=1.0),
                        tmp_path / "opaque.png", tmp_path / "p3")
    assert _green(img).mean() > 2e-4, "no force arrow on the page"
    assert _green(bare).mean() < 1e-5  # the green pixels are the arrows'
    # the peg inside the hole shows through the transparent bore: against the opaque bore, the changed pixels (the
    # bore's area, below the visible part of the peg) turn towards the peg's gold (redder, less blue)
    changed = np.abs(bare - opaque).max(axis=-1) > 0.05
    assert changed.sum() > 1000
    shift = (bare - opaque)[changed].mean(axis=0)
    assert shift[0] > 0.02 and shift[2] < -0.02
    rows = np.flatnonzero(changed.any(axis=1))
    peg_rows = np.flatnonzero(_gold(bare).any(axis=1))
    assert rows.mean() > peg_rows.mean()  # below the peg's visible (gold) part: inside the hole

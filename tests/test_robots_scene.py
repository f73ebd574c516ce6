"""Peg-in-hole scene geometry: clearances against brute-force sampling, insertion rules, defaults."""

import numpy as np
import pytest

import robots
import robots.peg.task


@pytest.fixture(scope="module")
def scene():
    return robots.peg.task.new_situation_scene()


def _peg_surface(tip, radius, length, n_ring=72, n_len=41):
    """Points on the surface of a vertical flat-ended peg (sides and both discs)."""
    a = np.linspace(0, 2 * np.pi, n_ring, endpoint=False)
    z = np.linspace(0, length, n_len)
    side = np.stack(np.broadcast_arrays(radius * np.cos(a)[None], radius * np.sin(a)[None], z[:, None]), -1)
    rr = np.linspace(0, radius, 9)
    disc = np.stack(np.broadcast_arrays(rr[:, None] * np.cos(a), rr[:, None] * np.sin(a), 0.0 * rr[:, None]), -1)
    top = disc + [0, 0, length]
    return tip + np.concatenate([side.reshape(-1, 3), disc.reshape(-1, 3), top.reshape(-1, 3)])


def test_obstacle_clearance_matches_brute_force(scene):
    rng = np.random.default_rng(0)
    box = scene.obstacle
    tips = box.center + rng.uniform(-0.15, 0.15, (30, 3))
    exact = scene.obstacle_clearance(tips)
    assert (exact > 0).sum() >= 5 and (exact < 0).sum() >= 5  # both regimes exercised
    for tip, d in zip(tips, exact):
        sampled = box.signed_distance(_peg_surface(tip, scene.peg_radius, scene.peg_length)).min()
        if sampled > 0:  # separated: the closest surface points are sampled to ~1 mm
            assert d == pytest.approx(sampled, abs=1.5e-3)
        else:
            assert d <= 1e-9


def test_wall_clearance_matches_brute_force(scene):
    rng = np.random.default_rng(1)
    c = scene.cylinder
    tips = c.base_center + np.column_stack([rng.uniform(-0.06, 0.06, (40, 2)), rng.uniform(-0.05, 0.15, 40)])
    exact = scene.wall_clearance(tips)
    assert (exact > 0).sum() >= 5 and (exact < 0).sum() >= 5

    def solid_sdf(p):  # annular wall and floor as 2-D rectangles in the (ρ, z) half-plane
        rho, z = c.radial_distance(p), p[:, 2]

        def rect(x0, x1, y0, y1):
            dx, dy = np.maximum(x0 - rho, rho - x1), np.maximum(y0 - z, z - y1)
            return np.hypot(np.maximum(dx, 0), np.maximum(dy, 0)) + np.minimum(np.maximum(dx, dy), 0)

        zb = c.base_center[2]
        wall = rect(c.inner_radius, c.outer_radius, zb, c.rim_height)
        return np.minimum(wall, rect(-1, c.outer_radius, zb - c.wall_thickness, zb))

    for tip, d in zip(tips, exact):
        sampled = solid_sdf(_peg_surface(tip, scene.peg_radius, scene.peg_length)).min()
        if sampled > 0:
            assert d == pytest.approx(sampled, abs=1.5e-3)
        else:
            assert d <= 1e-9


def test_centred_peg_clearance_and_tilted_capsule(scene):
    inside = scene.insertion_target(0.04)
    c = scene.cylinder
    assert scene.wall_clearance(inside)[0] == pytest.approx(c.inner_radius - scene.peg_radius)
    assert not scene.wall_contact(inside[None])
    # a tilted axis uses the capsule model: never less conservative, off by at most the peg radius
    path = np.vstack([scene.approach_point(0.05), inside])
    tilted = scene.wall_clearance(path, peg_axis=[1e-3, 0.0, 1.0])
    vertical = scene.wall_clearance(path)
    assert np.all(tilted <= vertical + 1e-4) and np.all(tilted >= vertical - scene.peg_radius - 1e-4)


def test_the_box_blocks_both_the_straight_line_and_the_demonstrated_route():
    new, demo = robots.peg.task.new_situation_scene(), robots.peg.task.demonstration_scene()
    s = np.linspace(0, 1, 200)[:, None]
    straight = robots.peg.task.START_POSITION + s * (new.approach_point() - robots.peg.task.START_POSITION)
    assert new.collides_with_obstacle(straight)
    assert new.min_clearance(straight) < 0
    demo_route = robots.peg.task.START_POSITION + s * (demo.approach_point() - robots.peg.task.START_POSITION)
    assert not demo.collides_with_obstacle(demo_route)
    assert np.isinf(demo.obstacle_clearance(demo_route)).all()
    # the box is taller than the demonstrated route (start 0.40 m, above the old rim 0.33 m): it must be avoided
    assert new.obstacle.upper[2] > demo_route[:, 2].max()
    assert new.collides_with_obstacle(demo_route)


def _insertion(scene, depth=0.04, n=60):
    s = np.linspace(0, 1, n)[:, None]
    above, target = scene.approach_point(0.05), scene.insertion_target(depth)
    start = robots.peg.task.START_POSITION
    return np.vstack([start + s * (above - start), above + s * (target - above)])


def test_insertion_through_the_top_succeeds(scene):
    result = scene.insertion_success(_insertion(scene), min_depth=0.02)
    assert result and result.success and result.reasons == ()
    assert result.depth == pytest.approx(0.04) and result.radial_offset == pytest.approx(0.0, abs=1e-12)


def test_entry_through_the_wall_fails(scene):
    c = scene.cylinder
    side = c.base_center + np.array([[0.08, 0, 0.04], [0.05, 0, 0.04], [0.025, 0, 0.04], [0.0, 0, 0.04]])
    result = scene.insertion_success(side)
    assert not result and result.ended_inside and not result.entered_from_top
    assert result.first_violation == 2
    assert "did not enter through the top opening" in result.reasons[0]
    assert scene.wall_contact(side)


def test_ending_above_the_rim_or_off_axis_fails(scene):
    path = _insertion(scene, depth=-0.01)
    result = scene.insertion_success(path)
    assert not result.below_rim and not result
    assert "relative to the rim" in " ".join(result.reasons)
    off = _insertion(scene)
    off[-1, 0] += 0.015  # inside the radius but not leaving room for the peg
    result = scene.insertion_success(off)
    assert not result.ended_inside and "beyond inner_radius - peg_radius" in result.reasons[0]
    deep = _insertion(scene, depth=scene.cylinder.height + 0.01)  # through the floor
    assert not scene.insertion_success(deep).above_floor
    assert scene.wall_contact(deep)


def test_default_geometry():
    demo, new = robots.peg.task.demonstration_scene(), robots.peg.task.new_situation_scene()
    np.testing.assert_allclose(demo.cylinder.base_center, [0.55, 0.25, 0.20])
    np.testing.assert_allclose(new.cylinder.base_center, [0.55, 0.25, 0.0])
    assert demo.obstacle is None and demo.pedestal is not None and new.obstacle is not None
    assert demo.pedestal.upper[2] == pytest.approx(demo.cylinder.base_center[2])
    c = new.cylinder
    assert (c.inner_radius, c.wall_thickness, c.height) == (0.02, 0.01, 0.08)
    assert new.table_height == 0.0 and new.peg_radius == 0.008


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: robots.Box([0, 0, 0], [0.1, -0.1, 0.1]), "Box size must be positive"),
        (lambda: robots.HollowCylinder([0, 0], 0.02), r"base_center has shape \(2,\)"),
        (lambda: robots.HollowCylinder([0, 0, 0], inner_radius=0.0), "inner_radius must be finite and > 0"),
        (lambda: robots.PegInHoleScene(peg_radius=0.03), "does not fit"),
        (lambda: robots.peg.task.new_situation_scene().obstacle_clearance(np.zeros((4, 2))),
         r"tip_path has shape \(4, 2\)"),
        (lambda: robots.peg.task.new_situation_scene().wall_clearance(np.zeros((2, 3)), peg_axis=[0, 0, 0]),
         "non-zero"),
    ],
)
def test_bad_geometry_input(make, match):
    with pytest.raises(ValueError, match=match):
        make()

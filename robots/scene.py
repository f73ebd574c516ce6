"""The peg-in-hole scene: table, box obstacle, an upright hollow cylinder, and analytic checks along a path.

The peg is a solid cylinder of radius ``peg_radius`` along the segment from its tip up the peg axis over
``peg_length`` (for a vertical peg the axis is world +z from the tip). All checks take the tip path
``(T, 3)`` and are vectorised over it.

Distances (positive = clearance, negative = penetration depth):

* **Vertical peg** (``peg_axis=None`` or +z): exact. Every solid here, and the peg, is a product of a planar
  set and a z interval (box = rectangle × interval, wall = annulus × interval, floor = disc × interval), so
  ``d² = d_xy² + d_z²`` with the planar distance between the peg disc and the section, and the gap between
  the z intervals; when both overlap the signed distance is ``max(sd_xy, sd_z)``.
* **Tilted peg** (``peg_axis`` given): the peg is treated as a capsule sampled at ``n_samples`` points of
  its axis (the point distance to the rotationally symmetric wall is the 2-D distance in the (ρ, z)
  half-plane); conservative by at most the peg radius at the ends.

The cylinder is closed at the bottom by what it stands on: a floor disc of the wall's thickness below
``base_center`` is part of the cylinder solid, so a peg resting on the bottom has zero wall clearance.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from ._checks import as_array, positive

__all__ = [
    "Box",
    "HollowCylinder",
    "Clearances",
    "InsertionResult",
    "PegInHoleScene",
]

#: Where a scene's cylinder stands when none is given: its axis at (x, y) on the table, m.
DEFAULT_CYLINDER_XY = (0.55, 0.25)


@dataclass(frozen=True)
class Box:
    """Axis-aligned box.

    Parameters
    ----------
    center : array-like, shape (3,)
        Centre, m.
    size : array-like, shape (3,)
        Full edge lengths along x, y, z, m.
    """

    center: np.ndarray
    size: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, "center", as_array(self.center, (3,), "Box center"))
        size = as_array(self.size, (3,), "Box size", "edge lengths, m")
        if np.any(size <= 0):
            raise ValueError(f"Box size must be positive, got {size}")
        object.__setattr__(self, "size", size)

    @property
    def lower(self) -> np.ndarray:
        return self.center - 0.5 * self.size

    @property
    def upper(self) -> np.ndarray:
        return self.center + 0.5 * self.size

    def signed_distance(self, points: ArrayLike) -> np.ndarray:
        """Exact signed distance of points ``(..., 3)`` to the box (negative inside)."""
        d = np.abs(np.asarray(points, dtype=float) - self.center) - 0.5 * self.size
        outside = np.linalg.norm(np.maximum(d, 0.0), axis=-1)
        return outside + np.minimum(d.max(axis=-1), 0.0)


@dataclass(frozen=True)
class HollowCylinder:
    """Upright hollow cylinder (axis along world z).

    Parameters
    ----------
    base_center : array-like, shape (3,)
        Centre of the bottom face, m.
    inner_radius : float, default 0.02
    wall_thickness : float, default 0.01
    height : float, default 0.08
    """

    base_center: np.ndarray
    inner_radius: float = 0.02
    wall_thickness: float = 0.01
    height: float = 0.08

    def __post_init__(self):
        object.__setattr__(self, "base_center", as_array(self.base_center, (3,), "base_center", "bottom centre, m"))
        object.__setattr__(self, "inner_radius", positive(self.inner_radius, "inner_radius"))
        object.__setattr__(self, "wall_thickness", positive(self.wall_thickness, "wall_thickness"))
        object.__setattr__(self, "height", positive(self.height, "height"))

    @property
    def outer_radius(self) -> float:
        return self.inner_radius + self.wall_thickness

    @property
    def rim_height(self) -> float:
        """z of the top opening, m."""
        return float(self.base_center[2] + self.height)

    def radial_distance(self, points: ArrayLike) -> np.ndarray:
        """Distance of points ``(..., 3)`` from the cylinder axis."""
        p = np.asarray(points, dtype=float)
        return np.hypot(p[..., 0] - self.base_center[0], p[..., 1] - self.base_center[1])


@dataclass(frozen=True)
class Clearances:
    """Per-sample clearances (T,), m; ``inf`` where the object is absent. Negative = penetration.

    Attributes
    ----------
    obstacle, pedestal, wall, table : numpy.ndarray, shape (T,)
        ``wall`` covers the cylinder wall and its floor.
    """

    obstacle: np.ndarray
    pedestal: np.ndarray
    wall: np.ndarray
    table: np.ndarray

    @property
    def minimum(self) -> np.ndarray:
        """Smallest clearance per sample, (T,)."""
        return np.minimum.reduce([self.obstacle, self.pedestal, self.wall, self.table])

    def min(self) -> float:
        return float(self.minimum.min())


@dataclass(frozen=True)
class InsertionResult:
    """Outcome of :meth:`PegInHoleScene.insertion_success`; truthy when the insertion succeeded.

    Attributes
    ----------
    success : bool
    reasons : tuple of str
        Why it failed (empty on success).
    ended_inside : bool
        Final tip within ``inner_radius - peg_radius`` of the axis.
    below_rim : bool
        Final tip more than ``min_depth`` below the rim.
    above_floor : bool
        Final tip not below the cylinder's bottom.
    entered_from_top : bool
        No sample below the rim lies in the radial band ``inner_radius - peg_radius < ρ < outer_radius +
        peg_radius`` (the peg never crossed or touched the wall from the side).
    depth : float
        Rim height minus final tip height, m.
    radial_offset : float
        Final distance of the tip from the axis, m.
    first_violation : int or None
        Index of the first sample violating the entry rule.
    """

    success: bool
    reasons: tuple
    ended_inside: bool
    below_rim: bool
    above_floor: bool
    entered_from_top: bool
    depth: float
    radial_offset: float
    first_violation: int | None

    def __bool__(self) -> bool:
        return self.success


def _default_cylinder() -> HollowCylinder:
    return HollowCylinder(base_center=np.array([*DEFAULT_CYLINDER_XY, 0.0]))


@dataclass(frozen=True)
class PegInHoleScene:
    """Table, optional box obstacle and pedestal, and the hollow cylinder; geometric checks of a peg path.

    Parameters
    ----------
    table_height : float, default 0.0
        z of the table top (the Panda base stands on it at the world origin).
    obstacle : Box, optional
    cylinder : HollowCylinder, default on the table at ``DEFAULT_CYLINDER_XY``
    peg_radius : float, default 0.008
    peg_length : float, default 0.12
        Length of the peg above its tip that is checked (the part protruding from the fingers).
    pedestal : Box, optional
        Support under the cylinder (the demonstration situation).
    """

    table_height: float = 0.0
    obstacle: Box | None = None
    cylinder: HollowCylinder = field(default_factory=_default_cylinder)
    peg_radius: float = 0.008
    peg_length: float = 0.12
    pedestal: Box | None = None

    def __post_init__(self):
        object.__setattr__(self, "table_height", float(as_array(self.table_height, (), "table_height")))
        object.__setattr__(self, "peg_radius", positive(self.peg_radius, "peg_radius"))
        object.__setattr__(self, "peg_length", positive(self.peg_length, "peg_length"))
        for name, kind in (("obstacle", Box), ("pedestal", Box)):
            value = getattr(self, name)
            if value is not None and not isinstance(value, kind):
                raise TypeError(f"{name} must be a robots.Box or None, got {type(value).__name__}")
        if not isinstance(self.cylinder, HollowCylinder):
            raise TypeError(f"cylinder must be a robots.HollowCylinder, got {type(self.cylinder).__name__}")
        if self.peg_radius >= self.cylinder.inner_radius:
            raise ValueError(
                f"peg_radius={self.peg_radius} m does not fit the cylinder's inner radius "
                f"{self.cylinder.inner_radius} m"
            )

    # ------------------------------------------------------------------ convenience points
    def insertion_target(self, depth: float = 0.04) -> np.ndarray:
        """Tip position on the cylinder axis ``depth`` below the rim, (3,)."""
        c = self.cylinder
        return np.array([c.base_center[0], c.base_center[1], c.rim_height - depth])

    def approach_point(self, height: float = 0.05) -> np.ndarray:
        """Tip position on the cylinder axis ``height`` above the rim, (3,)."""
        return self.insertion_target(-height)

    # ------------------------------------------------------------------ checks
    def _path(self, tip_path) -> np.ndarray:
        tip = as_array(np.atleast_2d(tip_path), (-1, 3), "tip_path", "peg-tip positions, m")
        if len(tip) == 0:
            raise ValueError("tip_path is empty, expected at least one peg-tip position (T, 3)")
        return tip

    def _axis(self, peg_axis, n: int):
        if peg_axis is None:
            return None
        a = np.asarray(peg_axis, dtype=float)
        a = np.broadcast_to(a, (n, 3)) if a.shape == (3,) else as_array(a, (n, 3), "peg_axis", "unit vector per sample")
        norm = np.linalg.norm(a, axis=1, keepdims=True)
        if not np.all(np.isfinite(a)) or np.any(norm < 1e-9):
            raise ValueError("peg_axis must be finite and non-zero")
        a = a / norm
        if np.allclose(a, [0.0, 0.0, 1.0], atol=1e-9):
            return None  # vertical: exact product formulas
        return a

    def _axis_points(self, tip, axis, n_samples):
        s = np.linspace(0.0, self.peg_length, n_samples)
        return tip[:, None, :] + s[None, :, None] * axis[:, None, :]  # (T, n, 3)

    def obstacle_clearance(self, tip_path: ArrayLike, peg_axis: ArrayLike | None = None,
                           n_samples: int = 17) -> np.ndarray:
        """Clearance between the peg and the obstacle box per sample, (T,), m (``inf`` without obstacle)."""
        return self._box_clearance(self.obstacle, tip_path, peg_axis, n_samples)

    def pedestal_clearance(self, tip_path: ArrayLike, peg_axis: ArrayLike | None = None,
                           n_samples: int = 17) -> np.ndarray:
        """Clearance between the peg and the pedestal per sample, (T,), m (``inf`` without pedestal)."""
        return self._box_clearance(self.pedestal, tip_path, peg_axis, n_samples)

    def _box_clearance(self, box, tip_path, peg_axis, n_samples):
        tip = self._path(tip_path)
        if box is None:
            return np.full(len(tip), np.inf)
        axis = self._axis(peg_axis, len(tip))
        r = self.peg_radius
        if axis is None:
            half = 0.5 * box.size
            d = np.abs(tip[:, :2] - box.center[:2]) - half[:2]  # rectangle SDF at the peg centre
            sd_xy = np.linalg.norm(np.maximum(d, 0.0), axis=1) + np.minimum(d.max(axis=1), 0.0) - r
            sd_z = np.maximum(box.lower[2] - (tip[:, 2] + self.peg_length), tip[:, 2] - box.upper[2])
            return _product_distance(sd_xy, sd_z)
        pts = self._axis_points(tip, axis, n_samples)
        return box.signed_distance(pts).min(axis=1) - r

    def wall_clearance(self, tip_path: ArrayLike, peg_axis: ArrayLike | None = None, n_samples: int = 17) -> np.ndarray:
        """Clearance between the peg and the cylinder (wall and floor) per sample, (T,), m."""
        tip = self._path(tip_path)
        axis = self._axis(peg_axis, len(tip))
        c, r = self.cylinder, self.peg_radius
        zb, zt, ri, ro = c.base_center[2], c.rim_height, c.inner_radius, c.outer_radius
        floor_lo = zb - c.wall_thickness
        if axis is None:
            rho = c.radial_distance(tip)
            z0, z1 = tip[:, 2], tip[:, 2] + self.peg_length
            # wall: annulus [ri, ro] x [zb, zt]; the peg disc covers radii [rho - r, rho + r]
            wall = _product_distance(np.maximum(ri - (rho + r), (rho - r) - ro), np.maximum(zb - z1, z0 - zt))
            floor = _product_distance((rho - r) - ro, np.maximum(floor_lo - z1, z0 - zb))
            return np.minimum(wall, floor)
        pts = self._axis_points(tip, axis, n_samples)
        rho = c.radial_distance(pts)
        z = pts[..., 2]
        wall = _rect_sdf(rho, z, ri, ro, zb, zt)
        floor = _rect_sdf(rho, z, -ro, ro, floor_lo, zb)  # disc: |ρ| <= ro
        return np.minimum(wall, floor).min(axis=1) - r

    def table_clearance(self, tip_path: ArrayLike, peg_axis: ArrayLike | None = None) -> np.ndarray:
        """Height of the lowest point of the (flat-ended) peg above the table, (T,), m."""
        tip = self._path(tip_path)
        axis = self._axis(peg_axis, len(tip))
        if axis is None:
            return tip[:, 2] - self.table_height
        low_end = np.minimum(tip[:, 2], tip[:, 2] + self.peg_length * axis[:, 2])
        return low_end - self.peg_radius * np.sqrt(np.clip(1.0 - axis[:, 2] ** 2, 0.0, 1.0)) - self.table_height

    def clearances(self, tip_path: ArrayLike, peg_axis: ArrayLike | None = None, n_samples: int = 17) -> Clearances:
        """All clearances along the path (see :class:`Clearances`)."""
        return Clearances(
            obstacle=self.obstacle_clearance(tip_path, peg_axis, n_samples),
            pedestal=self.pedestal_clearance(tip_path, peg_axis, n_samples),
            wall=self.wall_clearance(tip_path, peg_axis, n_samples),
            table=self.table_clearance(tip_path, peg_axis),
        )

    def collides_with_obstacle(self, tip_path: ArrayLike, peg_axis: ArrayLike | None = None, tol: float = 0.0) -> bool:
        """True when the peg penetrates the obstacle (clearance < -tol) anywhere along the path."""
        return bool(np.any(self.obstacle_clearance(tip_path, peg_axis) < -tol))

    def wall_contact(self, tip_path: ArrayLike, peg_axis: ArrayLike | None = None, tol: float = 0.0) -> bool:
        """True when the peg touches or penetrates the cylinder wall (clearance < -tol) along the path.

        Resting on the cylinder floor counts as contact only when penetrating it.
        """
        return bool(np.any(self.wall_clearance(tip_path, peg_axis) < -tol))

    def min_clearance(self, tip_path: ArrayLike, peg_axis: ArrayLike | None = None) -> float:
        """Smallest clearance to any object (obstacle, pedestal, cylinder, table) along the path, m."""
        return self.clearances(tip_path, peg_axis).min()

    def insertion_success(self, tip_path: ArrayLike, min_depth: float = 0.0) -> InsertionResult:
        """Did the peg end inside the cylinder, below the rim, having entered through the top opening?

        Rule, with ρ the tip's distance from the axis, ``r`` the peg radius and the rim at
        ``z_rim = base_z + height``:

        * ended inside: ``ρ_T <= inner_radius - r``;
        * below the rim: ``z_T < z_rim - min_depth``; above the floor: ``z_T >= base_z - 1e-9``;
        * entered through the top: every sample with ``z_t < z_rim`` and ``ρ_t < outer_radius + r`` (the
          peg's footprint overlaps the cylinder's) has ``ρ_t <= inner_radius - r``, i.e. the peg never
          crossed or grazed the wall below the rim. This needs samples spaced closer than
          ``wall_thickness + 2 r`` (so that a crossing lands a sample in the band).

        Parameters
        ----------
        tip_path : array-like, shape (T, 3)
        min_depth : float, default 0
            Required depth of the final tip below the rim, m.

        Returns
        -------
        InsertionResult
        """
        tip = self._path(tip_path)
        min_depth = positive(min_depth, "min_depth", allow_zero=True)
        c, r = self.cylinder, self.peg_radius
        rho = c.radial_distance(tip)
        z_rim, zb = c.rim_height, c.base_center[2]
        fit = c.inner_radius - r
        band = (tip[:, 2] < z_rim) & (rho < c.outer_radius + r) & (rho > fit + 1e-12)
        bad = np.flatnonzero(band)
        first = int(bad[0]) if len(bad) else None
        ended_inside = bool(rho[-1] <= fit + 1e-12)
        depth = float(z_rim - tip[-1, 2])
        below_rim = depth > min_depth
        above_floor = bool(tip[-1, 2] >= zb - 1e-9)
        reasons = []
        if not ended_inside:
            reasons.append(
                f"the tip ends {rho[-1]:.4f} m from the cylinder axis, beyond inner_radius - peg_radius = {fit:.4f} m"
            )
        if not below_rim:
            reasons.append(f"the tip ends {-depth:+.4f} m relative to the rim (needs at least {min_depth:.4f} m below)")
        if not above_floor:
            reasons.append(f"the tip ends {zb - tip[-1, 2]:.4f} m below the cylinder's bottom")
        if first is not None:
            reasons.append(
                f"sample {first} is below the rim at {rho[first]:.4f} m from the axis, in the wall band "
                f"({fit:.4f}, {c.outer_radius + r:.4f}) m: the peg did not enter through the top opening"
            )
        success = ended_inside and below_rim and above_floor and first is None
        return InsertionResult(
            success=success,
            reasons=tuple(reasons),
            ended_inside=ended_inside,
            below_rim=below_rim,
            above_floor=above_floor,
            entered_from_top=first is None,
            depth=depth,
            radial_offset=float(rho[-1]),
            first_violation=first,
        )


def _product_distance(sd_a: np.ndarray, sd_b: np.ndarray) -> np.ndarray:
    """Signed distance between products of sets from the signed distances of the two factors."""
    outside = np.hypot(np.maximum(sd_a, 0.0), np.maximum(sd_b, 0.0))
    return np.where((sd_a > 0) | (sd_b > 0), outside, np.maximum(sd_a, sd_b))


def _rect_sdf(x, y, x0, x1, y0, y1):
    dx = np.maximum(x0 - x, x - x1)
    dy = np.maximum(y0 - y, y - y1)
    return np.hypot(np.maximum(dx, 0.0), np.maximum(dy, 0.0)) + np.minimum(np.maximum(dx, dy), 0.0)



def __getattr__(name: str):
    if name in ("START_POSITION", "CYLINDER_XY"):  # the peg task's constants, here before robots.peg (warns)
        return _moved_to_task(name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _moved_to_task(name: str):
    import importlib
    import warnings

    warnings.warn(f"robots.scene.{name} is deprecated and will be removed in the next release: use "
                  f"robots.peg.task.{name}", DeprecationWarning, stacklevel=3)
    return getattr(importlib.import_module("robots.peg.task"), name)

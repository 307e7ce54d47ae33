"""Scene Perception's domain core: object poses, with their uncertainty, from one RGB-D frame.

Boxes (the Habitat lab's samples and containers) are found from their top face: its outline
gives the heading, its edges and the known size the centre (from the far edge when
something in front hides the near one).

The catalogue says *what* to look for (ids, categories, shapes); where things are comes only
from the frame: segmentation + depth -> 3-D points -> a fit of the known shape. Rings (Hanoi
disks) are fitted as circles of known radius to their outer-wall points, because the plain
centroid of what is visible is pulled towards the camera and towards the uncovered part of
a partly hidden disk (8-80 mm off; the fit is within 0.2 mm on the simulator's frames). Rods
are fitted the same way to their visible surface. Each detection's ``position_sigma_m`` comes
from its own fit: the residuals over the point count, plus how much a circle of free radius
disagrees with the known one, so a thin, partly hidden band of a disk says it is less certain
than a fully visible one.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from collections.abc import Set as AbstractSet
from dataclasses import dataclass

import msgspec
import numpy as np
import numpy.typing as npt

from eaog.protocol.messages import (
    BoxShape,
    CylinderShape,
    Detection,
    Detections,
    ObjectState,
    Pose,
    Quat,
    RingShape,
    Stamp,
    Vec3,
)
from eaog.services.pr2.camera import CameraFrame

Points = npt.NDArray[np.float64]

#: Fewer wall points than this and the fit is not attempted: the object counts as unseen.
MIN_WALL_POINTS = 8
#: Points this far below the highest (top-face) level belong to a side wall (m).
WALL_BELOW_TOP_M = 0.003
#: Half-width of the band of heights taken as the top face (m).
TOP_BAND_M = 0.004
#: A box's top face measured within this of its known size is taken as wholly seen (m),
#: and one of which less than this fraction is seen counts as unseen.
BOX_EDGE_M = 0.006
MIN_BOX_FACE = 0.25
#: Angular bins for how much of the wall's circumference was seen.
_COVERAGE_BINS = 36
#: The most of a wall's circumference one camera sees (a little under half): confidence 1.
_VISIBLE_FRACTION = 0.5
_GN_ITERATIONS = 30


def deproject(frame: CameraFrame, mask: npt.NDArray[np.bool_]) -> Points:
    """World points (N, 3) of the pixels in ``mask``, from metric depth and the intrinsics
    in the projection matrix (OpenGL camera: looks along -z, y up)."""
    v, u = np.nonzero(mask)
    d = frame.depth[v, u].astype(np.float64)
    proj = frame.projection
    du, dv = frame.sample_offset
    x_ndc = 2.0 * (u + du) / frame.width - 1.0
    y_ndc = 1.0 - 2.0 * (v + dv) / frame.height
    camera = np.stack([(x_ndc + proj[0, 2]) * d / proj[0, 0],
                       (y_ndc + proj[1, 2]) * d / proj[1, 1], -d, np.ones_like(d)])
    world = np.linalg.inv(frame.view) @ camera
    return np.asarray(world[:3].T, dtype=np.float64)


def decodable(detection: Detection) -> bool:
    """Whether ``detection`` is within the wire type's bounds. A fit that places an object
    nowhere (a degenerate circle on a sliver of wall, whose free radius runs off: an
    uncertainty of kilometres) is not: sent, the KB's decoder refused the whole message and
    every good detection in it (seen in Hanoi missions), so it is left out instead."""
    try:
        msgspec.convert(msgspec.to_builtins(detection), Detection)
    except msgspec.ValidationError:
        return False
    return True


@dataclass(frozen=True)
class CircleFit:
    """A known-radius circle fitted in the horizontal plane."""

    center: npt.NDArray[np.float64]
    #: Covariance of ``center`` from the residuals: s^2 (J^T J)^-1.
    covariance: npt.NDArray[np.float64]
    #: Points that took part: wall points kept, plus the ``inside`` points.
    points: int
    #: Fraction of the circumference the wall points cover.
    coverage: float
    cost: float
    #: Radius of the best circle of free radius through the same points (m).
    free_radius: float


def fit_circle(wall: Points, radius: float, init: npt.ArrayLike,
               outer_only_beyond: float | None = None,
               inside: Points | None = None, inside_bounds: tuple[float, float] = (0.0, math.inf)
               ) -> CircleFit | None:
    """Gauss-Newton fit of a circle of ``radius`` to the xy of ``wall`` points.

    ``outer_only_beyond``: use only wall points farther than this from the current centre (a
    ring's inner wall, seen through its hole, is not its outer wall). ``inside``: points
    that must lie between ``inside_bounds`` radii (a ring's top face): they push the centre
    only when they would fall outside, which keeps the fit from sliding along a short arc.
    """
    c = np.asarray(init, dtype=np.float64)[:2].copy()
    wall_xy = wall[:, :2]
    inside_xy = inside[:, :2] if inside is not None else np.empty((0, 2))
    low, high = inside_bounds
    used = np.zeros(len(wall_xy), dtype=bool)
    jac = np.empty((0, 2))
    res = np.empty(0)
    for _ in range(_GN_ITERATIONS):
        dv = wall_xy - c
        rr = np.linalg.norm(dv, axis=1) + 1e-12
        used = rr > outer_only_beyond if outer_only_beyond is not None else np.ones_like(rr, bool)
        jac = -dv[used] / rr[used, None]
        res = rr[used] - radius
        if len(res) < MIN_WALL_POINTS:
            return None
        di = inside_xy - c
        ri = np.linalg.norm(di, axis=1) + 1e-12
        viol = np.where(ri > high, ri - high, np.where(ri < low, ri - low, 0.0))
        sel = viol != 0.0
        j_all = np.vstack([jac, -di[sel] / ri[sel, None]])
        e_all = np.concatenate([res, viol[sel]])
        step = np.linalg.lstsq(j_all, e_all, rcond=None)[0]
        c -= step
        if float(np.linalg.norm(step)) < 1e-7:
            break
    n = len(res)
    dof = max(n - 2, 1)
    s2 = float(res @ res) / dof
    jtj = jac.T @ jac
    cov = np.asarray(s2 * np.linalg.pinv(jtj), dtype=np.float64)
    angles = np.arctan2(*(wall_xy[used] - c).T[::-1])
    bins = np.unique(np.floor((angles + math.pi) / (2 * math.pi) * _COVERAGE_BINS))
    di = inside_xy - c
    ri = np.linalg.norm(di, axis=1)
    viol = np.where(ri > high, ri - high, np.where(ri < low, ri - low, 0.0))
    return CircleFit(center=c, covariance=cov, points=n + len(inside_xy),
                     coverage=len(bins) / _COVERAGE_BINS,
                     cost=float(res @ res + viol @ viol) / n,
                     free_radius=_free_radius(wall_xy[used], c, radius))


def _free_radius(xy: Points, center: npt.NDArray[np.float64], radius: float) -> float:
    """Gauss-Newton on centre and radius: how far the points are from fitting ``radius``."""
    c, r = center.copy(), radius
    for _ in range(_GN_ITERATIONS):
        dv = xy - c
        rr = np.linalg.norm(dv, axis=1) + 1e-12
        jac = np.column_stack([-dv / rr[:, None], -np.ones(len(rr))])
        step = np.linalg.lstsq(jac, rr - r, rcond=None)[0]
        c, r = c - step[:2], r - float(step[2])
        if float(np.linalg.norm(step)) < 1e-7:
            break
    return r


def _top_level(points: Points) -> float:
    """Height of the highest horizontal face seen (robust to a few stray edge pixels)."""
    z = points[:, 2]
    top = np.percentile(z, 95)
    return float(np.median(z[np.abs(z - top) < TOP_BAND_M]))


def _narrowest_heading(xy: Points) -> float:
    """The heading in [0, pi/2) of the smallest-area rectangle around ``xy`` (coarse 1 degree
    steps, then refined to 0.05 degrees): a box's top face, seen from above, is that."""
    def area(angle: float) -> float:
        c, s = math.cos(angle), math.sin(angle)
        u = xy @ np.array([c, s])
        v = xy @ np.array([-s, c])
        return float(np.ptp(u) * np.ptp(v))

    coarse = min((math.radians(a) for a in range(90)), key=area)
    return min((coarse + math.radians(d / 20) for d in range(-20, 21)), key=area) % (math.pi / 2)


class Perception:
    """Finds the catalogue's rings, cylinders (rods, glassware) and boxes in camera frames;
    poses in the catalogue are never read, so the detections are measurements, not echoes
    of the world model. Of the ``fixed`` categories (the scene's fixtures) only posts are
    looked for, measured for the figures against the map: a fixture's box (a table, a
    device's walls, a shelf) is no object to find."""

    def __init__(self, catalogue: Sequence[ObjectState], fixed: AbstractSet[str]) -> None:
        looked_for = [o for o in catalogue
                      if o.category not in fixed or isinstance(o.shape, CylinderShape)]
        self._rods = [o for o in looked_for if isinstance(o.shape, CylinderShape)]
        self._rings = [o for o in looked_for if isinstance(o.shape, RingShape)]
        self._boxes = [o for o in looked_for if isinstance(o.shape, BoxShape)]
        self.catalogued = len(self._rods) + len(self._rings) + len(self._boxes)

    def detect(self, frame: CameraFrame, stamp: Stamp) -> Detections:
        """Detections of every catalogued object visible in ``frame``."""
        body_of = {oid: body for body, oid in frame.labels.items()}
        eye = frame.camera_pose.position
        camera_xy = np.array([eye.x, eye.y])
        found: list[Detection] = []
        for obj in self._rods:
            points = self._points(frame, body_of.get(obj.object_id))
            if points is not None:
                det = self._rod(obj, points, camera_xy)
                if det is not None:
                    found.append(det)
        axes = [np.array([d.pose.position.x, d.pose.position.y]) for d in found]
        for obj in self._rings:
            points = self._points(frame, body_of.get(obj.object_id))
            if points is not None:
                det = self._ring(obj, points, axes)
                if det is not None:
                    found.append(det)
        for obj in self._boxes:
            points = self._points(frame, body_of.get(obj.object_id))
            if points is not None:
                det = self._box(obj, points, camera_xy)
                if det is not None:
                    found.append(det)
        return Detections(stamp=stamp, camera=frame.camera,
                          detections=[d for d in found if decodable(d)])

    @staticmethod
    def _points(frame: CameraFrame, body: int | None) -> Points | None:
        if body is None:
            return None
        mask = frame.segmentation == body
        if int(mask.sum()) < MIN_WALL_POINTS:
            return None
        return deproject(frame, mask)

    def _rod(self, obj: ObjectState, points: Points,
             camera_xy: npt.NDArray[np.float64]) -> Detection | None:
        shape = obj.shape
        assert isinstance(shape, CylinderShape)
        z_top = float(np.median(points[points[:, 2] > points[:, 2].max() - TOP_BAND_M, 2]))
        wall = points[points[:, 2] < z_top - WALL_BELOW_TOP_M]
        cap = points[points[:, 2] >= z_top - WALL_BELOW_TOP_M]
        if len(wall) < MIN_WALL_POINTS:
            return None
        centroid = wall[:, :2].mean(axis=0)
        away = centroid - camera_xy
        init = centroid + shape.radius * away / np.linalg.norm(away)  # the far side is hidden
        fit = fit_circle(wall, shape.radius, init, inside=cap,
                         inside_bounds=(0.0, shape.radius))
        if fit is None:
            return None
        z = z_top - shape.height / 2
        sigma_z = float(np.std(cap[:, 2])) / math.sqrt(max(len(cap), 1))
        return self._detection(obj, fit, shape.radius, z, sigma_z)

    def _box(self, obj: ObjectState, points: Points,
             camera_xy: npt.NDArray[np.float64]) -> Detection | None:
        """An upright box from its top face: the heading from the face's outline (the
        narrowest bounding rectangle), the centre from its edges and the known size. A face
        cut short by something in front of it is measured from its far edge, which the
        camera sees past the occluder."""
        shape = obj.shape
        assert isinstance(shape, BoxShape)
        he = shape.half_extents
        z_top = _top_level(points)
        top = points[np.abs(points[:, 2] - z_top) < TOP_BAND_M]
        if len(top) < MIN_WALL_POINTS:
            return None
        xy = top[:, :2]
        heading = _narrowest_heading(xy)
        full = (2 * he.x, 2 * he.y)
        best: tuple[float, float, tuple[float, float]] | None = None
        for turn in (0.0, math.pi / 2):  # which side of the face is the box's x side
            yaw = heading + turn
            u = np.array([math.cos(yaw), math.sin(yaw)])
            v = np.array([-math.sin(yaw), math.cos(yaw)])
            extent = (float(np.ptp(xy @ u)), float(np.ptp(xy @ v)))
            misfit = sum(max(e - f, 0.0) for e, f in zip(extent, full, strict=True))
            if best is None or misfit < best[0]:
                best = (misfit, yaw, extent)
        assert best is not None
        _, yaw, _ = best
        center = np.zeros(2)
        seen = 1.0
        cut = 0.0
        for axis, size in ((np.array([math.cos(yaw), math.sin(yaw)]), full[0]),
                           (np.array([-math.sin(yaw), math.cos(yaw)]), full[1])):
            along = xy @ axis
            lo, hi = float(along.min()), float(along.max())
            if hi - lo >= size - BOX_EDGE_M:
                mid = 0.5 * (lo + hi)
            else:  # cut short: the edge farther from the camera is the true one
                cut = max(cut, size - (hi - lo))
                mid = hi - size / 2 if float(camera_xy @ axis) < lo else lo + size / 2
            seen *= min(1.0, (hi - lo) / size)
            center += mid * axis
        if seen < MIN_BOX_FACE:
            return None  # a sliver of the face: too little to place the box by
        z = z_top - he.z
        # Edges are found to about a point spacing (the visible face's area over its points);
        # a centre taken from one edge and the known size is off by up to that spacing more.
        spacing = math.sqrt(max(seen, 0.05) * full[0] * full[1] / len(top))
        sigma = spacing * (1.0 if cut else 0.5)
        yaw = math.remainder(yaw, math.pi / 2 if math.isclose(he.x, he.y, rel_tol=1e-6)
                             else math.pi)
        return Detection(
            object_id=obj.object_id, category=obj.category,
            pose=Pose(Vec3(float(center[0]), float(center[1]), z),
                      Quat(0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))),
            size=obj.size, position_sigma_m=sigma, confidence=seen, points=len(top))

    def _ring(self, obj: ObjectState, points: Points,
              axes: Sequence[npt.NDArray[np.float64]]) -> Detection | None:
        ring = obj.shape
        assert isinstance(ring, RingShape)
        z_top = _top_level(points)
        top = points[np.abs(points[:, 2] - z_top) < TOP_BAND_M]
        wall = points[points[:, 2] < z_top - WALL_BELOW_TOP_M]
        # The wall is a regular polygon with its flats at the outer radius: the mean distance
        # of its points from the centre is larger by this factor.
        half = math.pi / ring.segments
        radius = ring.outer_radius * math.log(math.tan(math.pi / 4 + half / 2)) / half
        corner = ring.outer_radius / math.cos(half)
        split = 0.5 * (ring.inner_radius + ring.outer_radius)
        centroid = top[:, :2].mean(axis=0)
        # Start from the top face's centroid and from any rod axis the ring may be threaded on
        # (a lower disk shows only a thin front band, whose centroid is far off).
        starts = [centroid, *(a for a in axes if np.linalg.norm(a - centroid) < corner)]
        fits = [f for s in starts
                if (f := fit_circle(wall, radius, s, outer_only_beyond=split, inside=top,
                                    inside_bounds=(ring.inner_radius, corner))) is not None]
        if not fits:
            return None
        fit = min(fits, key=lambda f: f.cost)
        z = z_top - ring.thickness / 2
        sigma_z = float(np.std(top[:, 2])) / math.sqrt(len(top))
        return self._detection(obj, fit, radius, z, sigma_z)

    @staticmethod
    def _detection(obj: ObjectState, fit: CircleFit, radius: float, z: float,
                   sigma_z: float) -> Detection:
        # Statistical part from the residuals, plus the shape mismatch: if a free circle wants
        # another radius, the known-radius centre is off by about that much along the view.
        mismatch = fit.free_radius - radius
        sigma = math.sqrt(float(np.trace(fit.covariance)) + mismatch**2 + sigma_z**2)
        return Detection(
            object_id=obj.object_id, category=obj.category,
            pose=Pose(Vec3(float(fit.center[0]), float(fit.center[1]), z)),
            size=obj.size, position_sigma_m=sigma,
            confidence=min(1.0, fit.coverage / _VISIBLE_FRACTION), points=fit.points)

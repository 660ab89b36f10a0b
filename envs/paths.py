"""Planar paths parametrised by arc length, for the path-following task (Remark 3).

A :class:`Path` is a dense polyline with its cumulative arc length, so that
``point(s)`` and ``tangent(s)`` cost one binary search and a linear
interpolation.  Built-in shapes (``line``, ``circle``, ``figure_eight``) and
a Catmull-Rom spline through user way-points are provided; every path starts
at the origin heading along ``+x`` in its own frame and is placed in the
world by :meth:`Path.placed`.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence

import numpy as np

from mobman.envs.robot import check_flag, check_number, format_value

SHAPES = ("line", "circle", "figure_eight")

#: Polyline samples per path (tangent error ~ curvature x length / SAMPLES).
SAMPLES = 2000


def _as_points(value, label: str) -> np.ndarray:
    """``value`` as a float array; ``ValueError`` naming ``label`` when it is not numbers (or beyond float range)."""
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"{label} must be numbers of shape (m, 2), got {format_value(value)}") from None


class Path:
    """A polyline ``points`` of shape ``(m, 2)`` [m] with arc-length lookup.

    Parameters
    ----------
    points:
        At least two distinct points, shape ``(m, 2)``.
    name:
        Label for reports.
    closed:
        Whether the path returns to its start.
    """

    def __init__(self, points: np.ndarray, name: str = "custom", closed: bool = False) -> None:
        closed = check_flag("closed", closed)
        points = _as_points(points, "path points")
        if points.ndim != 2 or points.shape[1] != 2 or points.shape[0] < 2:
            raise ValueError(f"path points must have shape (m >= 2, 2), got {points.shape}")
        if not np.all(np.isfinite(points)):
            raise ValueError("path points must be finite")
        segments = np.linalg.norm(np.diff(points, axis=0), axis=1)
        keep = np.concatenate(([True], segments > 1e-12))
        points = points[keep]
        if points.shape[0] < 2:
            raise ValueError("path points must not all coincide")
        segments = np.linalg.norm(np.diff(points, axis=0), axis=1)
        self.points = points
        self.name = name
        self.closed = closed
        self._cumulative = np.concatenate(([0.0], np.cumsum(segments))).tolist()
        self._xy = points.tolist()
        self.length = float(self._cumulative[-1])

    def _locate(self, s: float) -> tuple[int, float]:
        s = min(max(s, 0.0), self.length)
        index = min(bisect.bisect_right(self._cumulative, s) - 1, len(self._xy) - 2)
        start, end = self._cumulative[index], self._cumulative[index + 1]
        return index, (s - start) / (end - start)

    def point(self, s: float) -> tuple[float, float]:
        """Point at arc length ``s`` (clamped to ``[0, length]``) [m]."""
        index, fraction = self._locate(s)
        (ax, ay), (bx, by) = self._xy[index], self._xy[index + 1]
        return ax + fraction * (bx - ax), ay + fraction * (by - ay)

    def tangent(self, s: float) -> tuple[float, float]:
        """Unit tangent at arc length ``s``."""
        index, _ = self._locate(s)
        (ax, ay), (bx, by) = self._xy[index], self._xy[index + 1]
        norm = math.hypot(bx - ax, by - ay)
        return (bx - ax) / norm, (by - ay) / norm

    def point_batch(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`point` at every entry of ``s`` at once: ``(x, y)`` arrays of ``s``'s shape [m]."""
        index, fraction = self._locate_batch(s)
        xy = self.points
        a, b = xy[index], xy[index + 1]
        return a[..., 0] + fraction * (b[..., 0] - a[..., 0]), a[..., 1] + fraction * (b[..., 1] - a[..., 1])

    def tangent_batch(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`tangent` at every entry of ``s`` at once: ``(x, y)`` arrays of ``s``'s shape."""
        index, _ = self._locate_batch(s)
        xy = self.points
        dx, dy = xy[index + 1, 0] - xy[index, 0], xy[index + 1, 1] - xy[index, 1]
        norm = np.hypot(dx, dy)
        return dx / norm, dy / norm

    def _locate_batch(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        cumulative = np.asarray(self._cumulative)
        s = np.clip(np.asarray(s, dtype=float), 0.0, self.length)
        index = np.minimum(np.searchsorted(cumulative, s, side="right") - 1, len(self._xy) - 2)
        start, end = cumulative[index], cumulative[index + 1]
        return index, (s - start) / (end - start)

    def placed(self, origin: Sequence[float], angle: float) -> Path:
        """This path rotated by ``angle`` [rad] and moved to start at ``origin`` [m]."""
        c, s = math.cos(angle), math.sin(angle)
        rotation = np.array(((c, -s), (s, c)))
        return Path(self.points @ rotation.T + np.asarray(origin, dtype=float), self.name, self.closed)


def place(px, py, ox, oy, c, s):
    """A path's own point ``(px, py)`` in the world: rotated by ``(c, s) = (cos, sin)`` of the angle, moved by ``o``.

    Numbers or arrays alike (the vector env places a batch of paths with it).
    """
    return ox + c * px - s * py, oy + s * px + c * py


class PlacedPath:
    """A :class:`Path` rotated by ``angle`` [rad] and moved to start at ``origin`` [m], without copying it.

    ``point``, ``tangent`` and ``length`` are the shape's, placed with :func:`place`.
    """

    def __init__(self, shape: Path, origin: Sequence[float], angle: float) -> None:
        self.shape = shape
        self.origin = (float(origin[0]), float(origin[1]))
        self.angle = float(angle)
        self.cos, self.sin = math.cos(self.angle), math.sin(self.angle)
        self.length = shape.length
        self.name, self.closed = shape.name, shape.closed

    def point(self, s: float) -> tuple[float, float]:
        """Point at arc length ``s`` (clamped to ``[0, length]``) [m]."""
        px, py = self.shape.point(s)
        return place(px, py, self.origin[0], self.origin[1], self.cos, self.sin)

    def tangent(self, s: float) -> tuple[float, float]:
        """Unit tangent at arc length ``s``."""
        tx, ty = self.shape.tangent(s)
        return place(tx, ty, 0.0, 0.0, self.cos, self.sin)

    @property
    def points(self) -> np.ndarray:
        """The placed polyline, shape ``(m, 2)`` [m]."""
        x, y = place(self.shape.points[:, 0], self.shape.points[:, 1], *self.origin, self.cos, self.sin)
        return np.stack((x, y), axis=1)


def _resample(points: np.ndarray, name: str, closed: bool) -> Path:
    coarse = Path(points, name, closed)
    stations = np.linspace(0.0, coarse.length, SAMPLES)
    return Path(np.array([coarse.point(s) for s in stations]), name, closed)


def line(length: float = 3.0) -> Path:
    """A straight segment of ``length`` [m] along ``+x``."""
    check_number("length", length)
    return Path(np.array(((0.0, 0.0), (length, 0.0))), "line")


def circle(radius: float = 1.0) -> Path:
    """A full circle of ``radius`` [m] starting at the origin heading ``+x`` (counter-clockwise)."""
    check_number("radius", radius)
    phase = np.linspace(0.0, 2.0 * math.pi, SAMPLES)
    points = np.stack((radius * np.sin(phase), radius * (1.0 - np.cos(phase))), axis=1)
    return Path(points, "circle", closed=True)


def figure_eight(size: float = 1.2) -> Path:
    """A lemniscate of Gerono of half-width ``size`` [m], starting at its crossing heading ``+x``-ish."""
    check_number("size", size)
    phase = np.linspace(0.0, 2.0 * math.pi, SAMPLES)
    points = np.stack((size * np.sin(phase), 0.5 * size * np.sin(2.0 * phase)), axis=1)
    # rotate so the start heads along +x
    start = points[1] - points[0]
    angle = -math.atan2(start[1], start[0])
    c, s = math.cos(angle), math.sin(angle)
    return _resample(points @ np.array(((c, -s), (s, c))).T, "figure_eight", closed=True)


def spline(waypoints: Sequence[Sequence[float]], closed: bool = False) -> Path:
    """A uniform Catmull-Rom spline through ``waypoints`` (shape ``(k >= 2, 2)``), moved to start at the origin."""
    points = _as_points(waypoints, "waypoints")
    if points.ndim != 2 or points.shape[1] != 2 or points.shape[0] < 2:
        raise ValueError(f"waypoints must have shape (k >= 2, 2), got {points.shape}")
    if not np.all(np.isfinite(points)):
        raise ValueError("waypoints must be finite")
    points = points - points[0]
    padded = (
        np.vstack((points[-1], points, points[:2]))
        if closed
        else np.vstack((2 * points[0] - points[1], points, 2 * points[-1] - points[-2]))
    )
    samples = []
    per_segment = max(2, SAMPLES // (len(padded) - 3))
    for k in range(1, len(padded) - 2):
        p0, p1, p2, p3 = padded[k - 1], padded[k], padded[k + 1], padded[k + 2]
        t = np.linspace(0.0, 1.0, per_segment, endpoint=False)[:, None]
        samples.append(
            0.5
            * ((2 * p1) + (-p0 + p2) * t + (2 * p0 - 5 * p1 + 4 * p2 - p3) * t**2 + (-p0 + 3 * p1 - 3 * p2 + p3) * t**3)
        )
    samples.append(padded[-2][None, :])
    return _resample(np.vstack(samples), "spline", closed)


def make_path(path) -> Path:
    """A :class:`Path` from a shape name, a :class:`Path`, or way-points (shape ``(k, 2)``)."""
    if isinstance(path, Path):
        return path
    if isinstance(path, str):
        factories = {"line": line, "circle": circle, "figure_eight": figure_eight}
        if path not in factories:
            raise ValueError(f"path must be one of {SHAPES}, a Path or way-points, got {path!r}")
        return factories[path]()
    return spline(path)

"""Plain obstacle geometry passed between layers: oriented boxes in one named frame, and
the sticks a part the camera cannot see may be.

The detector (perception) measures the opponent's non-target parts as
``ObstacleBox`` es in the camera frame C; the calibration maps them into the arm
frame A (``ObstacleSet.mapped``); the planner keeps its swings clear of them. The
type lives on the ground floor so that none of those layers imports another for it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class ObstacleBox:
    """An oriented box: ``centre`` (3,) [m], ``axes`` (3, 3) whose columns are its
    orthonormal directions, ``half_extents`` (3,) [m] along them.

    ``half_extents`` already include ``margin_m``, the uncertainty the measurement
    adds (depth noise, pixel pitch, the unseen back); ``point_count`` is how many
    measured points it was fitted to (0 for a box that was not measured).
    """
    centre: np.ndarray
    axes: np.ndarray
    half_extents: np.ndarray
    margin_m: float = 0.0
    point_count: int = 0

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Euclidean distance [m] of points (..., 3) from the box (0 inside)."""
        local = (np.asarray(points, float) - self.centre) @ self.axes
        return np.linalg.norm(np.maximum(np.abs(local) - self.half_extents, 0.0), axis=-1)

    def corners(self) -> np.ndarray:
        """The 8 corners (8, 3) [m]."""
        signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
        return self.centre + (signs * self.half_extents) @ self.axes.T

    def mapped(self, M: np.ndarray, b: np.ndarray) -> ObstacleBox:
        """The box that encloses this one's image under x -> M x + b.

        M need not be a rotation (the calibration's map has a per-axis scale): the
        image is a parallelepiped, enclosed by the box along M's orthonormalised
        axes whose half extent along each is the sum of the edges' projections.
        """
        M = np.asarray(M, float)
        edges = M @ (self.axes * self.half_extents)          # columns: half edges
        q, r = np.linalg.qr(M @ self.axes)
        q = q * np.sign(np.diag(r))                           # keep the axes' sense
        if np.linalg.det(q) < 0:
            q[:, 2] = -q[:, 2]
        half = np.abs(q.T @ edges).sum(axis=1)
        return ObstacleBox(M @ self.centre + b, q, half, self.margin_m, self.point_count)


@dataclass(frozen=True)
class ObstacleSet:
    """The obstacles one camera frame showed, in ``frame`` ("C" or "A").

    ``measured`` is False when no usable frame was seen (no cloud yet, a malformed
    frame): a planner then falls back to its own model of the opponent. A measured
    set with no boxes means the camera saw nothing but targets.
    """
    boxes: tuple = ()
    frame: str = "C"
    time_s: float = float("nan")
    measured: bool = False
    figures: dict = field(default_factory=dict)

    def mapped(self, M: np.ndarray, b: np.ndarray, frame: str) -> ObstacleSet:
        """Every box mapped by x -> M x + b into ``frame`` (ObstacleBox.mapped)."""
        return ObstacleSet(tuple(box.mapped(M, b) for box in self.boxes), frame, self.time_s,
                           self.measured, dict(self.figures))


@dataclass(frozen=True)
class HiddenSticks:
    """Where a part the camera cannot see may be: sticks (segments from each of
    ``starts`` (K, 3) to each of ``ends`` (K, 3) [m]) of radius ``radius_m`` in
    ``frame``, one of which it is, none more likely than another (perception/hidden.py:
    the opponent's shinai held out of the image)."""
    starts: np.ndarray
    ends: np.ndarray
    radius_m: float
    frame: str = "A"

    def moved(self, shift) -> HiddenSticks:
        """The sticks translated by `shift` (3,) [m]."""
        d = np.asarray(shift, float)
        return HiddenSticks(np.asarray(self.starts, float) + d, np.asarray(self.ends, float) + d,
                            self.radius_m, self.frame)

"""Pareto front and hypervolume over (RMSE, energy, clutch frequency), all minimised: the exact,
plain computation the tests hold moocore's results to (study.report.findings uses moocore).

The paper (Section 5) could not identify the front from its LHS points; here it is computed
formally: a run is on the front if no other run is at least as good in all three metrics and
strictly better in one.
"""

from __future__ import annotations

import numpy as np

def non_dominated(points: np.ndarray) -> np.ndarray:
    """Boolean mask of the non-dominated rows of ``points`` (n, d), minimisation."""
    pts = np.asarray(points, dtype=float)
    n = len(pts)
    keep = np.ones(n, dtype=bool)
    for i in range(n):
        if not keep[i]:
            continue
        dominates_i = np.all(pts <= pts[i], axis=1) & np.any(pts < pts[i], axis=1)
        if dominates_i.any():
            keep[i] = False
            continue
        dominated_by_i = np.all(pts[i] <= pts, axis=1) & np.any(pts[i] < pts, axis=1)
        keep &= ~dominated_by_i
    return keep


def _area_2d(points: np.ndarray, ref: np.ndarray) -> float:
    """Area dominated by 2-D points within the box up to ``ref`` (minimisation): strips
    between consecutive x values under the running minimum of y."""
    if len(points) == 0:
        return 0.0
    pts = points[np.argsort(points[:, 0])]
    xs = pts[:, 0]
    ys = np.minimum.accumulate(pts[:, 1])
    right = np.append(xs[1:], ref[0])
    return float(np.sum(np.maximum(right - xs, 0.0) * np.maximum(ref[1] - ys, 0.0)))


def hypervolume_3d(points: np.ndarray, ref) -> float:
    """Exact hypervolume dominated by ``points`` (n, 3) up to the reference point ``ref``.

    Points not strictly better than ``ref`` in every objective contribute nothing. Slicing
    along the third objective: the volume is a sum of 2-D areas times slice thickness.
    """
    ref = np.asarray(ref, dtype=float)
    pts = np.asarray(points, dtype=float)
    pts = pts[np.all(pts < ref, axis=1)]
    if len(pts) == 0:
        return 0.0
    pts = pts[non_dominated(pts)]
    pts = pts[np.argsort(pts[:, 2])]
    volume = 0.0
    for k in range(len(pts)):
        top = pts[k + 1, 2] if k + 1 < len(pts) else ref[2]
        thickness = top - pts[k, 2]
        if thickness > 0:
            volume += thickness * _area_2d(pts[: k + 1, :2].copy(), ref[:2])
    return float(volume)

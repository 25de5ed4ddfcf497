"""Scoring a trainee's marks against a case's lumps.

A mark is a point the trainee put on the skin (rest coordinates, m). A lump
is found by a mark within its radius plus :data:`HIT_TOLERANCE` of the skin
point over it (the skin point nearest its centre, where the hand feels it).
Each mark finds at most one lump and each lump counts once: marks and lumps
are paired to give the most hits, then the least total distance (an
assignment problem, solved exactly).

Why 10 mm: the fingertip is a sphere of R = 8 mm; pressed d = 5-10 mm its
contact radius is sqrt(R d) = 6-9 mm (Hertz, docs/model.md §14), so the hand
cannot place what it feels more finely than the patch it touches with, about
a centimetre; and a lump is felt over its whole width, hence its radius on
top.
"""
from __future__ import annotations

from typing import Any, Dict, List, Optional, Sequence

import numpy as np

from .case import lump_extent

__all__ = ["HIT_TOLERANCE", "MAX_MARKS", "score_marks"]

#: Distance beyond a lump's radius at which a mark still finds it, m (see the module text).
HIT_TOLERANCE = 0.010
#: Most marks a trainee may place in one case.
MAX_MARKS = 20
_FAR = 1.0e3  # the cost of a pairing that is not a hit: any hit is worth more than every distance


def score_marks(case: Dict[str, Any], marks: Sequence[Sequence[float]], surface_points: Sequence[Sequence[float]],
                depths: Optional[Sequence[float]] = None, time_s: Optional[float] = None,
                peak_force_N: Optional[float] = None, tolerance: float = HIT_TOLERANCE) -> Dict[str, Any]:
    """The score of ``marks`` ((k,3) m) against the case's lumps, whose skin
    points are ``surface_points`` ((n,3) m, :func:`.placement.lump_depths`).

    Returns ``hits``, ``misses`` (lumps no mark found), ``false_marks``
    (marks that found no lump), ``mean_error_m`` and ``max_error_m`` (mark
    to skin point, over the hits; None without hits), ``lumps`` and
    ``marks`` (per item: which partner, the distance), ``tolerance_m``,
    and ``time_s`` and ``peak_force_N`` as given."""
    from scipy.optimize import linear_sum_assignment

    lumps = case["lumps"]
    S = np.asarray(surface_points, np.float64).reshape(len(lumps), 3)
    M = np.asarray(marks, np.float64).reshape(-1, 3)
    reach = np.array([lump_extent(l) + tolerance for l in lumps])
    D = np.linalg.norm(S[:, None, :] - M[None, :, :], axis=2)  # (lumps, marks)
    found_by: List[Optional[int]] = [None] * len(lumps)
    finds: List[Optional[int]] = [None] * len(M)
    if len(M):
        cost = np.where(D <= reach[:, None], D, _FAR + D)
        rows, cols = linear_sum_assignment(cost)
        for i, j in zip(rows, cols):
            if D[i, j] <= reach[i]:
                found_by[i], finds[j] = int(j), int(i)
    errors = [float(D[i, j]) for i, j in enumerate(found_by) if j is not None]
    per_lump = []
    for i, l in enumerate(lumps):
        item = dict(index=i, found=found_by[i] is not None, mark=found_by[i],
                    error_m=None if found_by[i] is None else float(D[i, found_by[i]]),
                    nearest_mark_m=float(D[i].min()) if len(M) else None,
                    center=l["center"], radius=l["radius"], E=l["E"], surface_point=S[i].tolist())
        if depths is not None:
            item["depth_m"] = float(depths[i])
        per_lump.append(item)
    per_mark = [dict(index=j, position=M[j].tolist(), lump=finds[j], nearest_lump_m=float(D[:, j].min()))
                for j in range(len(M))]
    hits = len(errors)
    return dict(hits=hits, misses=len(lumps) - hits, false_marks=len(M) - hits, lumps_total=len(lumps),
                marks_total=len(M), mean_error_m=float(np.mean(errors)) if errors else None,
                max_error_m=float(np.max(errors)) if errors else None, tolerance_m=float(tolerance),
                time_s=None if time_s is None else float(time_s),
                peak_force_N=None if peak_force_N is None else float(peak_force_N),
                lumps=per_lump, marks=per_mark)

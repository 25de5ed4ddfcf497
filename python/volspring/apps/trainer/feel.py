"""The force a fingertip needs to feel a lump: static presses over it with
and without the lump (docs/model.md §14, §15).

A lump is taken as felt at the shallowest press where it raises the
reaction by :data:`FEEL_THRESHOLD`: the project's 15% perception budget.
Force discrimination thresholds of about 5-10% are reported for the
fingers (e.g. Pang XD, Tan HZ, Durlach NI, "Manual discrimination of force
using active finger motion", Perception & Psychophysics 1991, as we recall
it: check before quoting), so 15% errs towards "not felt". Each press is a
static contact solve, some seconds on the breast, so the depths are few.
"""
from __future__ import annotations

from typing import Any, Dict, Sequence

__all__ = ["FEEL_THRESHOLD", "PRESS_DEPTHS", "force_to_feel"]

#: Relative force rise taken as felt.
FEEL_THRESHOLD = 0.15
#: Press depths tried, m (Model.press allows up to 3/4 of the tip radius: 6 mm for the 8 mm fingertip).
PRESS_DEPTHS = (0.002, 0.004, 0.006)


def force_to_feel(with_lump, without_lump, at: Sequence[float], tip_radius: float = 0.008,
                  depths: Sequence[float] = PRESS_DEPTHS, threshold: float = FEEL_THRESHOLD) -> Dict[str, Any]:
    """Press ``with_lump`` and ``without_lump`` (two models on the same
    surface) at the skin point ``at`` (m) to each of ``depths`` (m) in turn,
    until the lump raises the force by ``threshold``. Returns ``felt``,
    ``needed_N`` (the force at that press, or None), ``depth_m`` and
    ``rows`` (per depth: ``depth_m``, ``force_with_N``, ``force_without_N``,
    ``ratio``); depths beyond 3/4 of ``tip_radius`` are skipped."""
    rows = []
    for d in depths:
        if d > 0.75 * tip_radius:
            break
        fw = float(with_lump.press(at=tuple(at), depth=d, tip_radius=tip_radius)["force_N"])
        fo = float(without_lump.press(at=tuple(at), depth=d, tip_radius=tip_radius)["force_N"])
        ratio = fw / fo if fo > 0 else float("inf")
        rows.append(dict(depth_m=d, force_with_N=fw, force_without_N=fo, ratio=ratio))
        if ratio >= 1.0 + threshold:
            return dict(felt=True, needed_N=fw, depth_m=d, rows=rows, threshold=threshold, tip_radius_m=tip_radius)
    return dict(felt=False, needed_N=None, depth_m=None, rows=rows, threshold=threshold, tip_radius_m=tip_radius)

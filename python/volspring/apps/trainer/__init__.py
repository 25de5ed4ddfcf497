"""The palpation trainer: cases with hidden lumps in the breast, and their scores.

- :mod:`.case`: the case file (``{"format": "volspring-case", "version": 1, ...}``),
  its validation with clear errors, reading and writing;
- :mod:`.placement`: seeded random cases, every lump fully inside the tissue
  at a depth of 5-25 mm below the palpable surface;
- :mod:`.scoring`: marks against lumps (hits, misses, false marks, distance
  error, time, force);
- :mod:`.surface`: distances to a closed triangle surface and insideness.

No web code here: the demo server (:mod:`volspring.apps.server`) and the
tests call these functions. ``python -m volspring.apps.trainer`` writes a
case file for an instructor.
"""
from .case import (CASE_FORMAT, CASE_VERSION, LUMP_E_RANGE, MAX_LUMPS, SHAPES, CaseError,  # noqa: F401
                   case_lumps, load_case, save_case, shape_mesh, validate_case)
from .placement import DEPTH_RANGE, RADIUS_RANGE, STIFFNESS_RATIO, lump_depths, random_case  # noqa: F401
from .scoring import HIT_TOLERANCE, MAX_MARKS, score_marks  # noqa: F401

__all__ = ["CASE_FORMAT", "CASE_VERSION", "LUMP_E_RANGE", "MAX_LUMPS", "SHAPES", "CaseError", "case_lumps",
           "load_case", "save_case", "shape_mesh", "validate_case", "DEPTH_RANGE", "RADIUS_RANGE",
           "STIFFNESS_RATIO", "lump_depths", "random_case", "HIT_TOLERANCE", "MAX_MARKS", "score_marks"]

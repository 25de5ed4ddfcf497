"""The trainer's case file: a shape, its tissue and the hidden lumps.

A case is JSON (UTF-8), versioned::

    {"format": "volspring-case", "version": 1,
     "shape": "anatomical" | "dome",
     "material": {"E": 3000.0, "nu": 0.45},             # the tissue, Pa and -
     "lumps": [{"center": [x, y, z], "radius": r,        # m; r or [a, b, c] (ellipsoid axes along x, y, z)
                "E": 15000.0}, ...],                    # Pa; optional "nu" (default: the tissue's)
     "seed": 7,                                         # optional: the seed it was drawn with
     "note": "..."}                                     # optional: the instructor's words

Frame and units: those of :func:`volspring.shapes.breast` (chest wall z = 0,
tissue above, metres). :func:`validate_case` returns the case in this
normal form or raises :class:`CaseError` saying what is wrong and how to
mend it; with ``geometry=True`` it also checks that every lump lies fully
inside the tissue and that no two overlap.
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Dict, List, Union

import numpy as np

__all__ = ["CASE_FORMAT", "CASE_VERSION", "SHAPES", "MAX_LUMPS", "TISSUE_E_RANGE", "LUMP_E_RANGE",
           "LUMP_RADIUS_RANGE", "CaseError", "validate_case", "load_case", "save_case", "shape_mesh",
           "palpable_faces", "case_lumps", "lump_extent"]

CASE_FORMAT = "volspring-case"
CASE_VERSION = 1
#: Shapes a case may use: "anatomical" (:func:`volspring.shapes.breast_anatomical`,
#: the demo's default) and "dome" (the plain :func:`volspring.shapes.breast`).
SHAPES = ("anatomical", "dome")
#: Most lumps in one case (each is a material region the model is built with).
MAX_LUMPS = 8
#: Tissue moduli a case may set, Pa (the demo's slider spans 500 Pa - 50 kPa; soft tissue 1-30 kPa).
TISSUE_E_RANGE = (100.0, 1.0e6)
#: Lump moduli, Pa (fibroadenomas and carcinomas are some 3-10x the fat and gland around them).
LUMP_E_RANGE = (100.0, 1.0e7)
#: Lump semi-axes, m.
LUMP_RADIUS_RANGE = (0.001, 0.04)
_KEYS = {"format", "version", "shape", "material", "lumps", "seed", "note"}


class CaseError(ValueError):
    """A case that cannot be used; the text says what is wrong and how to mend it."""


def _number(v, where: str, lo: float, hi: float, unit: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise CaseError(f"{where} must be a number ({unit}), got {type(v).__name__}")
    v = float(v)
    if not math.isfinite(v) or not lo <= v <= hi:
        raise CaseError(f"{where} = {v:g} {unit} is out of range [{lo:g}, {hi:g}] {unit}")
    return v


def _lump(obj, k: int) -> Dict[str, Any]:
    where = f"lumps[{k}]"
    if not isinstance(obj, dict):
        raise CaseError(f"{where} must be an object with 'center', 'radius' and 'E'")
    extra = set(obj) - {"center", "radius", "E", "nu"}
    if extra:
        raise CaseError(f"{where} has unknown fields {sorted(extra)}; a lump has center, radius, E and optional nu")
    c = obj.get("center")
    if not isinstance(c, list) or len(c) != 3:
        raise CaseError(f"{where}.center must be a list of three numbers [x, y, z] in metres")
    center = [_number(x, f"{where}.center[{i}]", -1.0, 1.0, "m") for i, x in enumerate(c)]
    r = obj.get("radius")
    if isinstance(r, list):
        if len(r) != 3:
            raise CaseError(f"{where}.radius must be one number or three semi-axes [a, b, c] in metres")
        radius: Union[float, List[float]] = [_number(x, f"{where}.radius[{i}]", *LUMP_RADIUS_RANGE, "m")
                                             for i, x in enumerate(r)]
    elif r is None:
        raise CaseError(f"{where} needs 'radius' (m): one number, or three semi-axes [a, b, c]")
    else:
        radius = _number(r, f"{where}.radius", *LUMP_RADIUS_RANGE, "m")
    if "E" not in obj:
        raise CaseError(f"{where} needs 'E', its Young's modulus in Pa")
    out = dict(center=center, radius=radius, E=_number(obj["E"], f"{where}.E", *LUMP_E_RANGE, "Pa"))
    if obj.get("nu") is not None:
        out["nu"] = _number(obj["nu"], f"{where}.nu", 0.0, 0.495, "")
    return out


def lump_extent(lump: Dict[str, Any]) -> float:
    """The largest semi-axis of a lump, m (its bounding sphere's radius)."""
    r = lump["radius"]
    return float(max(r)) if isinstance(r, list) else float(r)


def validate_case(obj, geometry: bool = False) -> Dict[str, Any]:
    """The case ``obj`` (a parsed JSON object) in normal form, or
    :class:`CaseError`. ``geometry=True`` also builds the shape's surface
    and checks that each lump lies fully inside it (by its largest
    semi-axis) and that no two lumps overlap."""
    if not isinstance(obj, dict):
        raise CaseError(f"a case must be a JSON object, got {type(obj).__name__}")
    if obj.get("format") != CASE_FORMAT:
        raise CaseError(f"not a volspring case: 'format' must be {CASE_FORMAT!r}, got {obj.get('format')!r}")
    v = obj.get("version")
    if v != CASE_VERSION:
        raise CaseError(f"case version {v!r} is not supported: this volspring reads version {CASE_VERSION}")
    extra = set(obj) - _KEYS
    if extra:
        raise CaseError(f"unknown case fields {sorted(extra)}; known: {sorted(_KEYS)}")
    shape = obj.get("shape")
    if shape not in SHAPES:
        raise CaseError("'shape' must be " + " or ".join(repr(s) for s in SHAPES) + f", got {shape!r}")
    mat = obj.get("material")
    if not isinstance(mat, dict) or "E" not in mat:
        raise CaseError("'material' must be an object with the tissue's 'E' (Pa) and optional 'nu'")
    extra = set(mat) - {"E", "nu"}
    if extra:
        raise CaseError(f"material has unknown fields {sorted(extra)}; it has E and nu")
    material = dict(E=_number(mat["E"], "material.E", *TISSUE_E_RANGE, "Pa"),
                    nu=_number(mat.get("nu", 0.45), "material.nu", 0.0, 0.495, ""))
    lumps = obj.get("lumps")
    if not isinstance(lumps, list) or not 1 <= len(lumps) <= MAX_LUMPS:
        raise CaseError(f"'lumps' must be a list of 1 to {MAX_LUMPS} lumps")
    out: Dict[str, Any] = dict(format=CASE_FORMAT, version=CASE_VERSION, shape=shape, material=material,
                               lumps=[_lump(x, k) for k, x in enumerate(lumps)])
    seed = obj.get("seed")
    if seed is not None:
        if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**63:
            raise CaseError(f"'seed' must be a non-negative integer, got {seed!r}")
        out["seed"] = seed
    note = obj.get("note")
    if note is not None:
        if not isinstance(note, str) or len(note) > 2000:
            raise CaseError("'note' must be a text of at most 2,000 characters")
        out["note"] = note
    if geometry:
        mesh, fixed = shape_mesh(shape)
        check_lumps_inside(out["lumps"], mesh.vertices, mesh.faces)
    return out


def check_lumps_inside(lumps, vertices, faces) -> None:
    """Raise :class:`CaseError` unless every lump's bounding sphere lies
    inside the closed surface and no two bounding spheres overlap."""
    from .surface import closest_points, inside

    centers = np.array([l["center"] for l in lumps])
    ext = np.array([lump_extent(l) for l in lumps])
    is_in = inside(centers, vertices, faces)
    dist, _ = closest_points(centers, vertices, faces)
    for k, l in enumerate(lumps):
        where = f"lump {k + 1} at ({', '.join(f'{1000 * c:.1f}' for c in l['center'])}) mm"
        if not is_in[k]:
            raise CaseError(f"{where} lies outside the tissue: move it inside the shape")
        if dist[k] < ext[k]:
            raise CaseError(f"{where} reaches {1000 * (ext[k] - dist[k]):.1f} mm out of the tissue "
                            f"(its centre is {1000 * dist[k]:.1f} mm from the surface, its radius "
                            f"{1000 * ext[k]:.1f} mm): move it deeper or make it smaller")
    for i in range(len(lumps)):
        for j in range(i + 1, len(lumps)):
            gap = float(np.linalg.norm(centers[i] - centers[j])) - ext[i] - ext[j]
            if gap < 0:
                raise CaseError(f"lumps {i + 1} and {j + 1} overlap by {-1000 * gap:.1f} mm: "
                                "move them apart (each must be its own region)")


def shape_mesh(shape: str):
    """(surface mesh, chest-wall mask) of a case shape."""
    from volspring.geometry import shapes

    if shape == "anatomical":
        mesh = shapes.breast_anatomical()
    elif shape == "dome":
        mesh = shapes.breast()
    else:
        raise CaseError(f"unknown shape {shape!r}; known: {', '.join(SHAPES)}")
    return mesh, np.asarray(shapes.base_nodes(mesh), bool)


def palpable_faces(faces, fixed) -> np.ndarray:
    """The triangles a hand can reach: those not lying on the chest wall."""
    F = np.asarray(faces, np.int64)
    return F[~np.all(np.asarray(fixed, bool)[F], axis=1)]


def case_lumps(vs, case: Dict[str, Any]) -> list:
    """The case's lumps as engine inclusions (``vs.Inclusion``)."""
    out = []
    for l in case["lumps"]:
        r = l["radius"]
        out.append(vs.Inclusion(center=tuple(l["center"]), radius=tuple(r) if isinstance(r, list) else r,
                                E=l["E"], nu=l.get("nu")))
    return out


def load_case(path) -> Dict[str, Any]:
    """Read and validate (geometry included) a case file."""
    p = Path(path)
    try:
        obj = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise CaseError(f"cannot read the case file {str(p)!r}: {exc}") from None
    except ValueError as exc:
        raise CaseError(f"the case file {str(p)!r} is not JSON: {exc}") from None
    return validate_case(obj, geometry=True)


def save_case(case: Dict[str, Any], path) -> Path:
    """Validate ``case`` and write it as indented JSON; returns the path."""
    c = validate_case(case)
    p = Path(path)
    p.write_text(json.dumps(c, indent=2) + "\n", encoding="utf-8")
    return p

"""``python -m volspring.apps.trainer --seed 7 --lumps 2 --out case.json``: an
instructor's case file (seeded random lumps, or ``--check FILE`` to validate one)."""
from __future__ import annotations

import argparse
import json
import sys

from . import CaseError, load_case, lump_depths, random_case, save_case


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m volspring.apps.trainer", description=__doc__)
    ap.add_argument("--seed", type=int, default=0, help="the random seed (the same seed, the same case)")
    ap.add_argument("--lumps", type=int, default=None, help="how many lumps (default: 1-3, drawn)")
    ap.add_argument("--shape", default="anatomical", choices=("anatomical", "dome"))
    ap.add_argument("--E", type=float, default=3000.0, help="the tissue's Young's modulus, Pa")
    ap.add_argument("--out", default=None, help="write the case here (default: print it)")
    ap.add_argument("--check", default=None, metavar="FILE", help="validate a case file and list its lumps")
    a = ap.parse_args(argv)
    try:
        case = load_case(a.check) if a.check else random_case(a.seed, a.lumps, a.shape, dict(E=a.E))
    except CaseError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if a.out and not a.check:
        save_case(case, a.out)
    elif not a.check:
        print(json.dumps(case, indent=2))
    for k, (l, d) in enumerate(zip(case["lumps"], lump_depths(case))):
        print(f"lump {k + 1}: radius {1000 * max(l['radius'] if isinstance(l['radius'], list) else [l['radius']]):.1f} mm, "
              f"{1000 * d['depth_m']:.1f} mm deep, E {l['E']:.0f} Pa", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Copy the browser viewer into the package, for wheels: web/index.html,
main.js, style.css and exactly the three.js modules they import (followed
from main.js through the import map), plus three.js's licence, into
python/volspring/apps/viewer/ (git-ignored; generated from web/ and npm).

    python scripts/bundle_viewer.py [--check]

--check only verifies that the bundle exists and matches web/.
"""
from __future__ import annotations

import re
import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
WEB = ROOT / "web"
OUT = ROOT / "python" / "volspring" / "apps" / "viewer"
PAGES = ("index.html", "main.js", "style.css")
# the import map of web/index.html: bare specifier -> path under web/
IMPORT_MAP = {"three": "node_modules/three/build/three.module.js",
              "three/addons/": "node_modules/three/examples/jsm/"}
EXTRA = ("node_modules/three/LICENSE",)
_IMPORT = re.compile(r"""(?:\bimport|\bexport)\s*(?:[^'";]*?\bfrom\s*)?['"]([^'"]+)['"]|\bimport\(\s*['"]([^'"]+)['"]\s*\)""")


def _resolve(spec: str, importer: str) -> str:
    if spec.startswith(("./", "../")):
        return str((Path(importer).parent / spec).as_posix()).replace("/./", "/")
    if spec in IMPORT_MAP:
        return IMPORT_MAP[spec]
    for prefix, target in IMPORT_MAP.items():
        if prefix.endswith("/") and spec.startswith(prefix):
            return target + spec[len(prefix):]
    raise SystemExit(f"bundle_viewer: {importer} imports {spec!r}, which the import map of "
                     "web/index.html does not resolve; add it to IMPORT_MAP in scripts/bundle_viewer.py")


def _normal(rel: str) -> str:
    parts = []
    for p in rel.split("/"):
        if p == "..":
            parts.pop()
        elif p not in ("", "."):
            parts.append(p)
    return "/".join(parts)


def needed_files() -> list:
    """Every file under web/ the viewer loads, as paths relative to web/."""
    missing = WEB / IMPORT_MAP["three"]
    if not missing.is_file():
        raise SystemExit(f"bundle_viewer: three.js is not installed ({missing} is missing): "
                         "run `npm install` in web/ (or `make setup`) first")
    files, todo = list(PAGES) + list(EXTRA), ["main.js"]
    seen = set(todo)
    while todo:
        rel = todo.pop()
        text = (WEB / rel).read_text(encoding="utf-8")
        for m in _IMPORT.finditer(text):
            spec = m.group(1) or m.group(2)
            dep = _normal(_resolve(spec, rel))
            if not (WEB / dep).is_file():
                raise SystemExit(f"bundle_viewer: {rel} imports {spec!r} -> web/{dep}, which does not exist")
            if dep not in seen:
                seen.add(dep)
                files.append(dep)
                todo.append(dep)
    return files


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    files = needed_files()
    if "--check" in argv:
        stale = [f for f in files if not (OUT / f).is_file()
                 or (OUT / f).read_bytes() != (WEB / f).read_bytes()]
        if stale:
            print(f"bundle_viewer: {len(stale)} of {len(files)} viewer files missing or stale in "
                  f"{OUT.relative_to(ROOT)} (first: {stale[0]}): run python scripts/bundle_viewer.py",
                  file=sys.stderr)
            return 1
        return 0
    if OUT.exists():
        shutil.rmtree(OUT)
    for f in files:
        (OUT / f).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(WEB / f, OUT / f)
    size = sum((OUT / f).stat().st_size for f in files)
    print(f"bundled the viewer: {len(files)} files, {size / 1e6:.1f} MB, in {OUT.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

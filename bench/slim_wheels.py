"""Rewrite wheels in place without the files training never loads.

`bench/gpu.sh wheels` carries MuJoCo's wheels to a GPU machine that has no registry
access, and every carried megabyte is one less for motions and checkpoints. MuJoCo's wheel
holds its interactive studio (`mujoco/experimental`, 42 MB unpacked) and the Filament
renderer; MJX's holds its test models. Nothing in telegate_jax imports them (training,
evaluation, export and the EGL/OSMesa renderer use `mujoco._render`). The wheel's RECORD
loses their lines, so pip installs what is listed.

    python bench/slim_wheels.py .whl/mujoco-*.whl .whl/mujoco_mjx-*.whl
"""

from __future__ import annotations

import argparse
import os
import sys
import zipfile
from pathlib import Path

# path prefixes inside the wheels
DROP = ("mujoco/experimental/", "mujoco/_render_filament", "mujoco/mjx/test_data/")


def kept(name: str) -> bool:
    return not name.startswith(DROP)


def slim(path: Path) -> tuple[int, int]:
    """Rewrite `path` without the DROP files; returns (bytes before, bytes after)."""
    before = path.stat().st_size
    tmp = path.with_suffix(".tmp")
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as dst:
        for info in src.infolist():
            if not kept(info.filename):
                continue
            data = src.read(info)
            if info.filename.endswith(".dist-info/RECORD"):
                lines = data.decode().splitlines(keepends=True)
                data = "".join(ln for ln in lines if kept(ln.split(",", 1)[0])).encode()
            dst.writestr(info, data)
    os.replace(tmp, path)
    return before, path.stat().st_size


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("wheels", nargs="+", type=Path)
    args = ap.parse_args(argv)
    for w in args.wheels:
        if not w.is_file():
            print(f"slim_wheels: {w}: no such wheel", file=sys.stderr)
            return 1
        a, b = slim(w)
        print(f"{w.name}: {a / 1e6:.1f} -> {b / 1e6:.1f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())

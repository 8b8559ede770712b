"""Pack motion clips compactly for the GPU machine (the working tree travels with <= 64 MiB).

    python bench/pack_motions.py $TELEGATE_G1_MOVES/csv --fps 60 --category dance \
        --out .gpu_data/dance

Each clip becomes a holosoma-layout npz: `qpos` (T, 36: root xyz, root quaternion w x y z,
29 joints) as float32 at the source frame rate, and `fps` (~0.1 MB per minute instead of
~1 MB for the 50 Hz npz with FK bodies). The readers resample and recompute FK there.
`--category` keeps the clips that the file-name rules put in that category.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from telegate_jax.motion import formats, library


def pack(paths, out: Path, *, fps=None, category=None) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for path in formats.list_motion_files(paths):
        if category and library.category_from_name(path.stem) != category:
            continue
        _, clip_fps, root_pos, root_quat, joint_pos = formats.read_arrays(path, fps=fps)
        qpos = np.concatenate([root_pos, root_quat, joint_pos], axis=1).astype(np.float32)
        target = out / f"{path.stem}.npz"
        np.savez_compressed(target, qpos=qpos, fps=np.float32(clip_fps))
        written.append(target)
    if not written:
        raise SystemExit(f"no clip{' of category ' + category if category else ''} in {paths}")
    return written


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("paths", nargs="+", help="clip files or folders")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--fps", type=float, help="frame rate of CSV input without a sidecar")
    ap.add_argument("--category", help="keep only this category (file-name rules)")
    args = ap.parse_args(argv)
    written = pack(args.paths, args.out, fps=args.fps, category=args.category)
    size = sum(p.stat().st_size for p in written) / 2**20
    print(f"wrote {len(written)} clips ({size:.1f} MiB) to {args.out}")


if __name__ == "__main__":
    main()

"""Pack motion clips compactly for the GPU machine (the working tree travels with <= 64 MiB).

    python bench/pack_motions.py $TELEGATE_G1_MOVES/csv --fps 60 --group dance_fight \
        --out .gpu_data/dance_fight

Each clip becomes a holosoma-layout npz: `qpos` (T, 36: root xyz, root quaternion w x y z,
29 joints) as float32 at the source frame rate, and `fps` (~0.1 MB per minute instead of
~1 MB for the 50 Hz npz with FK bodies). The readers resample and recompute FK there.
`--category` keeps the clips that the file-name rules put in that category, `--group` those
of an expert group's categories (dance_fight: dance and martial_arts).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from telegate_jax import robot
from telegate_jax.motion import formats, library


def pack(paths, out: Path, *, fps=None, category=None, group=None) -> list[Path]:
    if group is not None:
        robot.group_index(group)  # a clear error for an unknown group
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for path in formats.list_motion_files(paths):
        clip_category = library.category_from_name(path.stem)
        if category and clip_category != category:
            continue
        if group and robot.GROUP_OF_CATEGORY.get(clip_category) != group:
            continue
        _, clip_fps, root_pos, root_quat, joint_pos = formats.read_arrays(path, fps=fps)
        qpos = np.concatenate([root_pos, root_quat, joint_pos], axis=1).astype(np.float32)
        target = out / f"{path.stem}.npz"
        np.savez_compressed(target, qpos=qpos, fps=np.float32(clip_fps))
        written.append(target)
    if not written:
        wanted = f" of category {category}" if category else f" of group {group}" if group else ""
        raise SystemExit(f"no clip{wanted} in {paths}")
    return written


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("paths", nargs="+", help="clip files or folders")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--fps", type=float, help="frame rate of CSV input without a sidecar")
    ap.add_argument("--category", help="keep only this category (file-name rules)")
    ap.add_argument("--group", help="keep only the categories of this expert group")
    args = ap.parse_args(argv)
    written = pack(args.paths, args.out, fps=args.fps, category=args.category, group=args.group)
    size = sum(p.stat().st_size for p in written) / 2**20
    print(f"wrote {len(written)} clips ({size:.1f} MiB) to {args.out}")


if __name__ == "__main__":
    main()

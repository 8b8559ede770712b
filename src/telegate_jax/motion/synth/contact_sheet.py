"""Contact sheet: a grid of offscreen MuJoCo renders of a few frames per category.

Rows are clips (the first `clips_per_category` of each category, in name order),
columns evenly spaced frames; each tile is labelled with the category, clip name
and time. Rendering uses `mujoco.Renderer` on `robots/g1/scene.xml` with a camera
tracking the pelvis from the front-left, so feet-on-floor and self-intersection
are easy to judge. Headless machines need an offscreen GL, e.g.
`MUJOCO_GL=osmesa PYOPENGL_PLATFORM=osmesa` (Debian: `apt-get install libosmesa6`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from telegate_jax import robot


def _clip_files(clip_paths_or_dir) -> list[Path]:
    if isinstance(clip_paths_or_dir, (str, Path)) and Path(clip_paths_or_dir).is_dir():
        return sorted(Path(clip_paths_or_dir).glob("*.npz"))
    if isinstance(clip_paths_or_dir, (str, Path)):
        return [Path(clip_paths_or_dir)]
    return [Path(p) for p in clip_paths_or_dir]


def _pick(files, clips_per_category: int):
    from telegate_jax.motion.formats import load_clip
    by_cat: dict[str, list] = {}
    for f in files:
        clip = load_clip(f)
        cat = clip.category or "unknown"
        if len(by_cat.setdefault(cat, [])) < clips_per_category:
            by_cat[cat].append((f, clip))
    order = [c for c in robot.CATEGORIES if c in by_cat] + \
        sorted(c for c in by_cat if c not in robot.CATEGORIES)
    return [(c, f, clip) for c in order for f, clip in by_cat[c]]


def render_frames(clip, frames, width=320, height=320):
    """RGB images (len(frames), H, W, 3) of a clip at the given frame indices."""
    import mujoco
    model = mujoco.MjModel.from_xml_path(str(robot.scene_xml()))
    data = mujoco.MjData(model)
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.distance, cam.elevation = 2.6, -12.0
    out = []
    with mujoco.Renderer(model, height=height, width=width) as r:
        for t in frames:
            data.qpos[:3] = clip.root_pos[t]
            data.qpos[3:7] = clip.root_quat[t]
            data.qpos[7:] = clip.joint_pos[t]
            mujoco.mj_kinematics(model, data)
            # look from the robot's front-left, at mid height
            w, x, y, z = clip.root_quat[t]
            yaw = np.degrees(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))
            cam.azimuth = yaw + 150.0
            cam.lookat[:] = [clip.root_pos[t, 0], clip.root_pos[t, 1], 0.45]
            r.update_scene(data, camera=cam)
            out.append(r.render().copy())
    return np.stack(out)


def contact_sheet(clip_paths_or_dir, out_png, frames_per_clip: int = 4,
                  clips_per_category: int = 1):
    """Render a labelled grid (rows: clips, columns: frames) to `out_png`."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = _pick(_clip_files(clip_paths_or_dir), clips_per_category)
    if not rows:
        raise ValueError(f"no motion clips found in {clip_paths_or_dir}")
    fig, axes = plt.subplots(len(rows), frames_per_clip,
                             figsize=(2.4 * frames_per_clip, 2.5 * len(rows)), squeeze=False)
    for i, (cat, path, clip) in enumerate(rows):
        idx = np.linspace(0, clip.num_frames - 1, frames_per_clip + 2)[1:-1].round().astype(int)
        images = render_frames(clip, idx)
        for j, (t, img) in enumerate(zip(idx, images)):
            ax = axes[i, j]
            ax.imshow(img)
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_title(f"{cat}  {Path(path).stem}  t={t / clip.fps:.2f}s", fontsize=7)
    fig.tight_layout()
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return Path(out_png)

"""Render a policy rollout to a video: the robot with a translucent reference ghost.

    python -m telegate_jax.render --run runs/X --clip PATH --out x.mp4 \\
        [--fps 50] [--width 640 --height 480] [--seconds 10]

The policy runs in the JAX env exactly as in evaluation (`evaluate.make_rollout`: one
env from the clip's first frame, deterministic, observation noise and randomisation on,
pushes off unless the flags say otherwise). A failure does not stop the video: the
rollout goes on to the requested length and the console says when it failed. Each video
frame is drawn offscreen with CPU MuJoCo: the robot, then the reference pose's geoms
from a second MjData added with `mjv_addGeoms` and recoloured translucent blue. The
camera follows the pelvis from the front-left. `--fps` is the video's frame rate; the
video plays in real time (frames are picked from the 50 Hz rollout at 1/fps).

Offscreen GL: `gl.configure_offscreen()` picks EGL on a GPU machine and OSMesa on a CPU
one (`apt-get install libosmesa6`). Writing mp4 needs `imageio` with `imageio-ffmpeg`
(its wheel carries an ffmpeg binary); `.gif` needs only imageio and Pillow.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

from telegate_jax.gl import configure_offscreen

configure_offscreen()  # before mujoco is imported

import numpy as np  # noqa: E402

SIM_FPS = 50.0
GHOST_RGBA = (0.3, 0.6, 1.0, 0.3)
MAX_PIXELS = 3840


class RenderError(ValueError):
    """Bad input or a missing capability for rendering; the message says which."""


# ---------------------------------------------------------------- pure helpers

def frame_indices(num_sim_frames: int, fps: float, seconds: float | None, sim_fps=SIM_FPS) -> np.ndarray:
    """Rollout frames (0 = the start) shown at video times k / fps, k = 0 .. n-1, with
    n = round(duration * fps): `seconds`, or the whole clip, whichever is shorter."""
    duration = (num_sim_frames - 1) / sim_fps
    if seconds is not None:
        duration = min(duration, seconds)
    n = max(1, int(round(duration * fps)))
    idx = np.round(np.arange(n) * sim_fps / fps).astype(int)
    return np.minimum(idx, num_sim_frames - 1)


def reference_qpos(library, frames) -> np.ndarray:
    """MuJoCo qpos (root pos, quat w x y z, joints) of the reference at global frames."""
    frames = np.asarray(frames)
    return np.concatenate([np.asarray(library.root_pos)[frames], np.asarray(library.root_quat)[frames],
                           np.asarray(library.joint_pos)[frames]], axis=-1)


def check_size(width: int, height: int, fps: float, seconds: float | None):
    for name, v in (("--width", width), ("--height", height)):
        if not (16 <= v <= MAX_PIXELS) or v % 2:
            raise RenderError(f"{name} {v}: need an even number of pixels in [16, {MAX_PIXELS}]")
    if not (math.isfinite(fps) and 0 < fps <= SIM_FPS):
        raise RenderError(f"--fps {fps}: need 0 < fps <= {SIM_FPS:g} (the policy rate)")
    if seconds is not None and not (math.isfinite(seconds) and seconds > 0):
        raise RenderError(f"--seconds {seconds}: must be > 0")


# ---------------------------------------------------------------- inputs

def load_clip_library(path, *, clip_fps=None, category=None):
    """A one-clip MotionLibrary of the motion file at `path` (clear errors naming it)."""
    from telegate_jax import robot
    from telegate_jax.motion import formats, library
    from telegate_jax.motion.formats import MotionFormatError

    path = Path(path)
    if not path.is_file():
        raise RenderError(f"{path}: no such clip file")
    try:
        clip = formats.load_clip(path, fps=clip_fps)
        cat = category or clip.category or library.category_from_name(path.stem)
        if cat is None:
            print(f"note: {path.name}: no category known; labelled 'walk' (only the oracle baseline "
                  "reads it; pass --category)", file=sys.stderr)
            cat = "walk"
        if cat not in robot.CATEGORIES:
            raise RenderError(f"--category {cat!r}: expected one of {robot.CATEGORIES}")
        clip.category = cat
        return library.build_library([clip])
    except (MotionFormatError, ValueError, OSError, KeyError) as exc:
        if isinstance(exc, RenderError):
            raise
        raise RenderError(f"{path}: cannot read the clip ({exc})") from None


def rollout_qpos(run, library, num_steps: int, settings, *, seed=0, compiled=None) -> dict:
    """Roll the run's policy out for `num_steps` from the clip's first frame (through a
    clip's segment ends: nothing resets): {"qpos": (num_steps+1, 36) robot, "ref_qpos"
    likewise, "failed_step": the first step the env judged a failure, or None}."""
    import jax

    from telegate_jax import evaluate

    env = evaluate.eval_env(run.cfg, compiled)
    fn = evaluate.compile_rollout(env, run.agent, num_steps, compiled, stop_early=False)
    params = evaluate.eval_params(env, library, settings)
    seg = np.zeros(1, np.int32)
    keys = evaluate.env_keys([seed], seg)
    _, trace = fn(run.params, run.normalizer, params, library.to_device(), seg, keys,
                  np.zeros(evaluate.NUM_TRACE, np.int32))
    trace = jax.device_get(trace)
    qpos = np.concatenate([np.asarray(trace["qpos0"])[0][None], np.asarray(trace["qpos"])[0]])
    frames = int(library.seg_start[0]) + np.arange(num_steps + 1)
    # the env judges failure at every step, past a segment's end too (it never resets here)
    failed = np.flatnonzero(np.asarray(trace["failed_at"])[0])
    return {"qpos": qpos, "ref_qpos": reference_qpos(library, frames),
            "failed_step": int(failed[0]) + 1 if len(failed) else None}


# ---------------------------------------------------------------- drawing

class GhostRenderer:
    """Offscreen frames of the robot with the reference pose as a translucent ghost."""

    def __init__(self, width=640, height=480, ghost_rgba=GHOST_RGBA):
        import mujoco

        from telegate_jax import robot

        self.mujoco = mujoco
        model = mujoco.MjModel.from_xml_path(str(robot.scene_xml()))
        model.vis.global_.offwidth = max(int(model.vis.global_.offwidth), width)
        model.vis.global_.offheight = max(int(model.vis.global_.offheight), height)
        self.model = model
        self.data, self.ghost = mujoco.MjData(model), mujoco.MjData(model)
        try:
            self.renderer = mujoco.Renderer(model, height=height, width=width)
        except Exception as exc:  # no GL context: name the fix
            raise RenderError(f"offscreen rendering unavailable ({exc}); on a CPU machine install "
                              "libosmesa6 and set MUJOCO_GL=osmesa, on a GPU one MUJOCO_GL=egl") from None
        self.cam = mujoco.MjvCamera()
        self.cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        self.cam.distance, self.cam.elevation, self.cam.azimuth = 3.0, -15.0, 150.0
        self.opt, self.pert = mujoco.MjvOption(), mujoco.MjvPerturb()
        self.ghost_rgba = np.asarray(ghost_rgba, np.float32)

    def frame(self, qpos, ref_qpos=None) -> np.ndarray:
        """One RGB image (H, W, 3) uint8."""
        mj = self.mujoco
        self.data.qpos[:] = qpos
        mj.mj_kinematics(self.model, self.data)
        self.cam.lookat[:] = [qpos[0], qpos[1], 0.6]
        self.renderer.update_scene(self.data, camera=self.cam)
        if ref_qpos is not None:
            scn = self.renderer.scene
            first = scn.ngeom
            self.ghost.qpos[:] = ref_qpos
            mj.mj_kinematics(self.model, self.ghost)
            mj.mjv_addGeoms(self.model, self.ghost, self.opt, self.pert, mj.mjtCatBit.mjCAT_DYNAMIC, scn)
            for i in range(first, scn.ngeom):
                scn.geoms[i].rgba[:] = self.ghost_rgba
        return self.renderer.render().copy()

    def close(self):
        self.renderer.close()


def open_writer(path, fps: float):
    """An imageio writer for .mp4 (ffmpeg, H.264) or .gif; a clear error if none works."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".mp4", ".gif"):
        raise RenderError(f"{path}: write .mp4 or .gif")
    try:
        import imageio.v2 as imageio
    except ImportError:
        raise RenderError("writing video needs imageio (pip install imageio imageio-ffmpeg)") from None
    path.parent.mkdir(parents=True, exist_ok=True)
    if suffix == ".gif":
        return imageio.get_writer(path, mode="I", duration=1000.0 / fps, loop=0)
    try:
        import imageio_ffmpeg  # noqa: F401
    except ImportError:
        raise RenderError("writing mp4 needs imageio-ffmpeg (pip install imageio-ffmpeg), "
                          "or write a .gif") from None
    return imageio.get_writer(path, fps=fps, codec="libx264", quality=7, pixelformat="yuv420p",
                              macro_block_size=2)


def write_video(qpos, ref_qpos, indices, out, *, fps, width, height, ghost=True, progress=True) -> int:
    """Render rollout frames `indices` to `out`; returns the number of frames written."""
    import warnings

    renderer = GhostRenderer(width, height)
    t0 = time.time()
    with warnings.catch_warnings():
        # ffmpeg runs as a subprocess (fork + exec at once): JAX's fork warning does not apply
        warnings.filterwarnings("ignore", message="os.fork", category=RuntimeWarning)
        writer = open_writer(out, fps)
        try:
            for k, i in enumerate(indices):
                writer.append_data(renderer.frame(qpos[i], ref_qpos[i] if ghost else None))
                if progress and (k + 1) % 50 == 0:
                    print(f"  rendered {k + 1}/{len(indices)} frames ({time.time() - t0:.0f} s)",
                          file=sys.stderr, flush=True)
        finally:
            writer.close()
            renderer.close()
    return len(indices)


# ---------------------------------------------------------------- CLI

class _Parser(argparse.ArgumentParser):
    def error(self, message):
        print(f"error: {message} (see --help)", file=sys.stderr)
        raise SystemExit(2)


def _parser():
    p = _Parser(prog="python -m telegate_jax.render", description=__doc__.split("\n\n")[0])
    p.add_argument("--run", required=True, help="run folder")
    p.add_argument("--step", type=int, default=None, help="checkpoint step (default: latest)")
    p.add_argument("--clip", required=True, help="motion file (csv, npz, pkl)")
    p.add_argument("--clip-fps", type=float, default=None, help="frame rate of a CSV clip without a sidecar")
    p.add_argument("--category", default=None, help="the clip's category if no rule names it")
    p.add_argument("--out", required=True, help="video file (.mp4 or .gif)")
    p.add_argument("--fps", type=float, default=50.0, help="video frame rate (<= 50, real time)")
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--seconds", type=float, default=None, help="length (default: the whole clip)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--noise-scale", type=float, default=1.0)
    p.add_argument("--randomize-scale", type=float, default=1.0)
    p.add_argument("--pushes", action=argparse.BooleanOptionalAction, default=False)
    p.add_argument("--no-ghost", action="store_true", help="leave the reference ghost out")
    return p


def main(argv=None, compiled: dict | None = None) -> int:
    args = _parser().parse_args(argv)
    from telegate_jax import evaluate, jax_cache
    from telegate_jax.evaluate.cli import load_runs

    jax_cache.enable()
    try:
        check_size(args.width, args.height, args.fps, args.seconds)
        settings = evaluate.Settings(seeds=1, noise_scale=args.noise_scale,
                                     randomize_scale=args.randomize_scale, pushes=args.pushes).validate()
        if Path(args.out).suffix.lower() not in (".mp4", ".gif"):
            raise RenderError(f"{args.out}: write .mp4 or .gif")
        (run,) = load_runs([args.run], args.step)
        library = load_clip_library(args.clip, clip_fps=args.clip_fps, category=args.category)
        n_clip = int(library.clip_length[0])
        idx = frame_indices(n_clip, args.fps, args.seconds)
        steps = max(int(idx[-1]), 1)
        print(f"{Path(args.clip).name}: {n_clip / SIM_FPS:.1f} s clip; rolling out {steps} steps "
              f"(compiles on first use, then cached)", file=sys.stderr, flush=True)
        t0 = time.time()
        roll = rollout_qpos(run, library, steps, settings, seed=args.seed, compiled=compiled)
        when = ("never failed" if roll["failed_step"] is None
                else f"failed at {roll['failed_step'] / SIM_FPS:.2f} s")
        print(f"rollout {time.time() - t0:.0f} s; {when}; rendering {len(idx)} frames "
              f"{args.width}x{args.height}", file=sys.stderr, flush=True)
        n = write_video(roll["qpos"], roll["ref_qpos"], idx, args.out, fps=args.fps, width=args.width,
                        height=args.height, ghost=not args.no_ghost)
    except (RenderError, evaluate.EvaluationError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {args.out} ({n} frames, {n / args.fps:.2f} s at {args.fps:g} fps)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

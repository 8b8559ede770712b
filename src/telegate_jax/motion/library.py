"""`MotionLibrary`: every frame of every clip in flat arrays, plus clip and segment tables.

The library is a pytree (arrays are leaves, `fps` and names are static metadata) and
is passed to the env's `reset`/`step` as an argument, never closed over: 2.5 h of
motion with FK bodies is about 1 GB and must not become a compile-time constant.

Frames of all clips are concatenated; `clip_start`/`clip_length` locate each clip and
`frame_clip` maps a frame back to its clip. Segments are windows of at most
`segment_seconds` (10 s) that overlap by at least `overlap_seconds` (1 s); a clip no
longer than a segment is one segment. Starts are spread evenly so the last segment
ends at the clip's last frame.

History and future reference frames (docs/design.md): offsets (-20, -10, -5, -1, 0) and
(+5, +10, +20) frames at 50 Hz, clamped to the clip that holds the frame.

Categories come, in this order, from an explicit argument, a `manifest.json` in the
clip's folder (`{"clips": {"file.npz": {"category": ...}}}`, as `motion synth`
writes), the npz's own `category` field, or file-name rules (`CATEGORY_RULES`: the
g1_moves prefixes, and words such as walk/run/jump/fall in the name). A clip that
matches none is an error naming the file: categories are never guessed.

`save`/`load` keep a processed library in one npz (float32) so GPU runs skip FK.
"""

from __future__ import annotations

import dataclasses
import fcntl
import json
import os
import re
import zipfile
from pathlib import Path

import jax
import numpy as np

from telegate_jax import robot
from telegate_jax.motion import formats
from telegate_jax.motion.formats import MotionFormatError
from telegate_jax.motion.kinematics import Clip

HISTORY_OFFSETS = (-20, -10, -5, -1, 0)
FUTURE_OFFSETS = (5, 10, 20)
# a clip must hold the future window of its first frame (t .. t+20): shorter clips clamp
# every future (and history) frame to a few, and train episodes of a step or two
MIN_CLIP_FRAMES = FUTURE_OFFSETS[-1] + 1
SEGMENT_SECONDS = 10.0
OVERLAP_SECONDS = 1.0
LIBRARY_VERSION = 1

# (regex on the file stem, category). First match wins; checked case-insensitively.
CATEGORY_RULES: tuple[tuple[str, str], ...] = (
    (r"^walk", "walk"), (r"^run", "run"), (r"^dance", "dance"),
    (r"^martial", "martial_arts"), (r"^fall", "fall_recovery"), (r"^jump", "jump"),
    # g1_moves (see its NOTICE.md): J_*Dance*, B_*Dance* dance; M_*Move*, B_*Karate*,
    # B_HandsChop, B_Fence1 martial arts; B_HandsUp (arm raises to music) dance.
    (r"^[JB]_.*dance", "dance"), (r"^M_.*move", "martial_arts"), (r"^B_.*karate", "martial_arts"),
    (r"^B_HandsChop$", "martial_arts"), (r"^B_Fence", "martial_arts"), (r"^B_HandsUp$", "dance"),
    (r"walk", "walk"), (r"run|jog|sprint", "run"), (r"jump|hop", "jump"),
    (r"fall|getup|get_up|recover", "fall_recovery"), (r"karate|kick|punch|box|fight", "martial_arts"),
    (r"dance", "dance"),
)

_FRAME_FIELDS = ("root_pos", "root_quat", "joint_pos", "joint_vel", "body_pos_w", "body_quat_w",
                 "body_lin_vel_w", "body_ang_vel_w")
_INDEX_FIELDS = ("frame_clip", "clip_start", "clip_length", "clip_category", "clip_group",
                 "seg_start", "seg_length", "seg_clip", "seg_category", "seg_group")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class MotionLibrary:
    # per frame (N = all frames of all clips)
    root_pos: np.ndarray        # (N, 3)
    root_quat: np.ndarray       # (N, 4) w x y z
    joint_pos: np.ndarray       # (N, 29)
    joint_vel: np.ndarray       # (N, 29)
    body_pos_w: np.ndarray      # (N, 30, 3)
    body_quat_w: np.ndarray     # (N, 30, 4)
    body_lin_vel_w: np.ndarray  # (N, 30, 3)
    body_ang_vel_w: np.ndarray  # (N, 30, 3)
    frame_clip: np.ndarray      # (N,) int32
    # per clip (C)
    clip_start: np.ndarray      # (C,) int32, first global frame
    clip_length: np.ndarray     # (C,) int32
    clip_category: np.ndarray   # (C,) int32 index into robot.CATEGORIES
    clip_group: np.ndarray      # (C,) int32 index into robot.EXPERT_GROUPS
    # per segment (S)
    seg_start: np.ndarray       # (S,) int32, first global frame
    seg_length: np.ndarray      # (S,) int32
    seg_clip: np.ndarray        # (S,) int32
    seg_category: np.ndarray    # (S,) int32
    seg_group: np.ndarray       # (S,) int32
    fps: float = dataclasses.field(default=50.0, metadata=dict(static=True))
    clip_names: tuple = dataclasses.field(default=(), metadata=dict(static=True))

    @property
    def num_frames(self) -> int:
        return int(self.joint_pos.shape[0])

    @property
    def num_clips(self) -> int:
        return int(self.clip_start.shape[0])

    @property
    def num_segments(self) -> int:
        return int(self.seg_start.shape[0])

    @property
    def seg_seconds(self) -> np.ndarray:
        return np.asarray(self.seg_length) / self.fps

    def to_device(self) -> MotionLibrary:
        return jax.device_put(self)

    def select_groups(self, groups) -> MotionLibrary:
        """The library restricted to the clips of some expert groups (names or indices)."""
        wanted = {robot.group_index(g) if isinstance(g, str) else int(g) for g in groups}
        keep = [i for i in range(self.num_clips) if int(self.clip_group[i]) in wanted]
        if not keep:
            raise ValueError(f"no clip belongs to the expert groups {sorted(groups)}")
        return self.select_clips(keep)

    def select_clips(self, keep) -> MotionLibrary:
        clips = [self.clip(i) for i in keep]
        return build_library(clips, fps=self.fps)

    def random_partition(self, parts: int, index: int, seed: int = 0) -> MotionLibrary:
        """Part `index` of a seeded random `parts`-way split of the clips, ignoring their
        categories (the random-partition baseline); the parts are disjoint and cover all."""
        if not 0 <= index < parts:
            raise ValueError(f"partition index {index} outside 0..{parts - 1}")
        if self.num_clips < parts:
            raise ValueError(f"{self.num_clips} clips cannot be split {parts} ways")
        order = np.random.default_rng(seed).permutation(self.num_clips)
        return self.select_clips(sorted(int(i) for i in order[index::parts]))

    def clip(self, i: int) -> Clip:
        """Clip `i` as a numpy `Clip` (for checks, plots, rendering)."""
        s, n = int(self.clip_start[i]), int(self.clip_length[i])
        f = {k: np.asarray(getattr(self, k)[s:s + n]) for k in _FRAME_FIELDS}
        return Clip(name=self.clip_names[i], fps=self.fps,
                    category=robot.CATEGORIES[int(self.clip_category[i])], **f)


# ---------------------------------------------------------------- index helpers (jnp or np)

def _clamp_to_clip(library: MotionLibrary, frame, offsets):
    xp = jax.numpy if isinstance(frame, jax.Array) else np
    clip = library.frame_clip[frame]
    lo = library.clip_start[clip]
    hi = lo + library.clip_length[clip] - 1
    idx = xp.asarray(frame)[..., None] + xp.asarray(offsets)
    return xp.clip(idx, lo[..., None], hi[..., None])


def history_indices(library: MotionLibrary, frame):
    """Global frame indices t-20, t-10, t-5, t-1, t of global frame(s) `frame`, clamped."""
    return _clamp_to_clip(library, frame, HISTORY_OFFSETS)


def future_indices(library: MotionLibrary, frame):
    """Global frame indices t+5, t+10, t+20, clamped to the end of the clip."""
    return _clamp_to_clip(library, frame, FUTURE_OFFSETS)


# ---------------------------------------------------------------- building

def segment_bounds(length: int, fps: float, segment_seconds=SEGMENT_SECONDS,
                   overlap_seconds=OVERLAP_SECONDS) -> list[tuple[int, int]]:
    """(start, length) of the segments of a clip of `length` frames."""
    seg = int(round(segment_seconds * fps)) + 1  # frames spanning segment_seconds
    if length <= seg:
        return [(0, length)]
    stride = seg - int(round(overlap_seconds * fps))
    count = int(np.ceil((length - seg) / stride)) + 1
    starts = np.linspace(0, length - seg, count).round().astype(int)
    return [(int(s), seg) for s in starts]


def build_library(clips: list[Clip], *, fps=None, segment_seconds=SEGMENT_SECONDS,
                  overlap_seconds=OVERLAP_SECONDS) -> MotionLibrary:
    if not clips:
        raise ValueError("a motion library needs at least one clip")
    fps = float(fps or clips[0].fps)
    for c in clips:
        if abs(c.fps - fps) > 1e-6:
            raise ValueError(f"{c.name}: fps {c.fps} differs from the library's {fps}; resample first")
        if c.category not in robot.CATEGORIES:
            raise ValueError(f"{c.name}: category {c.category!r} is not one of {robot.CATEGORIES}")
        if c.num_frames < MIN_CLIP_FRAMES:
            raise MotionFormatError(
                getattr(c, "source", None) or c.name, "frames",
                f"{c.num_frames} frames at {fps:g} Hz ({c.num_frames / fps:.2f} s); a clip needs at "
                f"least {MIN_CLIP_FRAMES} (its first frame and the future window, +{FUTURE_OFFSETS[-1]} "
                f"frames)")
    lengths = np.array([c.num_frames for c in clips], np.int32)
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int32)
    cats = np.array([robot.category_index(c.category) for c in clips], np.int32)
    groups = np.array([robot.group_index(robot.GROUP_OF_CATEGORY[c.category]) for c in clips],
                      np.int32)
    seg = [(i, starts[i] + s, n) for i, c in enumerate(clips)
           for s, n in segment_bounds(c.num_frames, fps, segment_seconds, overlap_seconds)]
    seg_clip = np.array([i for i, _, _ in seg], np.int32)
    frames = {k: np.concatenate([np.asarray(getattr(c, k), np.float32) for c in clips])
              for k in _FRAME_FIELDS}
    return MotionLibrary(
        **frames,
        frame_clip=np.repeat(np.arange(len(clips), dtype=np.int32), lengths),
        clip_start=starts, clip_length=lengths, clip_category=cats, clip_group=groups,
        seg_start=np.array([s for _, s, _ in seg], np.int32),
        seg_length=np.array([n for _, _, n in seg], np.int32),
        seg_clip=seg_clip, seg_category=cats[seg_clip], seg_group=groups[seg_clip],
        fps=fps, clip_names=tuple(c.name for c in clips),
    )


# ---------------------------------------------------------------- categories

def category_from_name(stem: str) -> str | None:
    for pattern, category in CATEGORY_RULES:
        if re.search(pattern, stem, flags=re.IGNORECASE):
            return category
    return None


def _manifest_categories(folder: Path) -> dict:
    path = folder / "manifest.json"
    if not path.is_file():
        return {}
    try:
        clips = json.loads(path.read_text())["clips"]
        return {name: entry["category"] for name, entry in clips.items()}
    except (ValueError, KeyError, TypeError) as exc:
        raise MotionFormatError(path, "clips", f"unreadable manifest ({exc})") from None


def resolve_category(path: Path, clip: Clip, manifests: dict, explicit=None) -> str:
    folder = path.parent
    if folder not in manifests:
        manifests[folder] = _manifest_categories(folder)
    category = (explicit or manifests[folder].get(path.name) or clip.category
                or category_from_name(path.stem))
    if category is None:
        raise MotionFormatError(path, "category", "unknown: add it to a manifest.json beside the "
                                                  "file, or pass --category")
    if category not in robot.CATEGORIES:
        raise MotionFormatError(path, "category", f"{category!r} is not one of {robot.CATEGORIES}")
    return category


# ---------------------------------------------------------------- loading and saving

def is_library_file(path) -> bool:
    """Is `path` a saved library npz? False for anything else, readable or not (a motion
    reader then names what is wrong with it)."""
    path = Path(path)
    if path.suffix != ".npz" or not path.is_file() or not zipfile.is_zipfile(path):
        return False
    try:
        with zipfile.ZipFile(path) as z:
            return "library_version.npy" in z.namelist()
    except (OSError, zipfile.BadZipFile, EOFError, ValueError):
        return False


def load_motions(paths, *, fps=None, category=None, groups=None, progress=None) -> MotionLibrary:
    """Build a library from files, folders or a saved library npz."""
    paths = [paths] if isinstance(paths, (str, os.PathLike)) else list(paths)
    if len(paths) == 1 and is_library_file(paths[0]):
        lib = load(paths[0])
    else:
        files = formats.list_motion_files(paths)
        files = [f for f in files if not is_library_file(f)]
        if not files:
            raise MotionFormatError(", ".join(map(str, paths)), "files", "no motion files found")
        clips, manifests = [], {}
        for i, f in enumerate(files):
            clip = formats.load_clip(f, fps=fps)
            clip.category = resolve_category(f, clip, manifests, category)
            clips.append(clip)
            if progress:
                progress(i + 1, len(files), f.name)
        lib = build_library(clips)
    return lib.select_groups(groups) if groups else lib


def save(library: MotionLibrary, path, *, overwrite=False) -> None:
    arrays = {k: np.asarray(getattr(library, k)) for k in _FRAME_FIELDS + _INDEX_FIELDS}
    arrays["library_version"] = np.array(LIBRARY_VERSION)
    arrays["fps"] = np.array(library.fps)
    arrays["clip_names"] = np.array(library.clip_names)
    arrays["categories"] = np.array(robot.CATEGORIES)
    arrays["expert_groups"] = np.array(robot.EXPERT_GROUPS)
    formats._atomic_write(path, formats.npz_bytes(arrays), overwrite)


def load(path) -> MotionLibrary:
    path = Path(path)
    z = formats._open_npz(path)
    if "library_version" not in z:
        raise MotionFormatError(path, "library_version", "missing: not a saved motion library")
    if int(z["library_version"]) != LIBRARY_VERSION:
        raise MotionFormatError(path, "library_version", f"{int(z['library_version'])} is not "
                                                         f"the supported {LIBRARY_VERSION}")
    for key in _FRAME_FIELDS + _INDEX_FIELDS + ("fps", "clip_names", "categories"):
        if key not in z:
            raise MotionFormatError(path, key, "missing")
    if tuple(str(c) for c in z["categories"]) != robot.CATEGORIES:
        raise MotionFormatError(path, "categories", "saved with a different category list")
    n = len(z["joint_pos"])
    for key in _FRAME_FIELDS:
        if len(z[key]) != n:
            raise MotionFormatError(path, key, f"{len(z[key])} frames, expected {n}")
        if not np.isfinite(z[key]).all():
            raise MotionFormatError(path, key, "non-finite values")
    return MotionLibrary(**{k: z[k] for k in _FRAME_FIELDS + _INDEX_FIELDS},
                         fps=float(z["fps"]), clip_names=tuple(str(c) for c in z["clip_names"]))


# ---------------------------------------------------------------- the embedded default

def _synth_version(version) -> int:
    from telegate_jax.motion.synth.library import VERSION, check_version  # light: no mink

    return VERSION if version is None else check_version(version)


def synthetic_cache_dir(minutes: float, seed: int, version: int | None = None) -> Path:
    """Where the synthetic library of (minutes, seed) is cached: named by the generator's
    version too (None: the default version), so a changed generator never reads an older
    generator's clips."""
    version = _synth_version(version)
    base = os.environ.get("TELEGATE_DATA") or Path(
        os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "telegate_jax"
    return Path(base) / "synth" / f"v{version}_seed{seed}_{minutes:g}min"


def _refuse_while_a_child_imports_main() -> None:
    """The generator's worker processes (forkserver or spawn) re-import the main script. A
    script that asks for the library at its top level, with no `__main__` guard, would then
    ask again from the child, which would wait forever for the cache lock its parent holds
    while the parent waits for the child: raise instead (the parent then gets a broken pool
    and says what to do). `_inheriting` is multiprocessing's own mark of that phase."""
    import multiprocessing

    if getattr(multiprocessing.current_process(), "_inheriting", False):
        raise RuntimeError(
            "the synthetic library was asked for while a worker process re-imported the main "
            "script: put the script's work under `if __name__ == \"__main__\":`")


def default_library(*, minutes: float = 6.0, seed: int = 0, groups=None,
                    progress=None, version: int | None = None) -> MotionLibrary:
    """The synthetic library, generated on first use and cached (clips + library.npz).
    Processes that ask for it at once (runs started side by side on a fresh machine)
    generate it once: the first holds a lock on the cache folder while the others wait
    for it, then read its result."""
    version = _synth_version(version)
    folder = synthetic_cache_dir(minutes, seed, version)
    lib_path = folder / "library.npz"
    if not lib_path.is_file():
        _refuse_while_a_child_imports_main()
        folder.mkdir(parents=True, exist_ok=True)
        with open(folder / ".lock", "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)   # released when the file closes
            if not lib_path.is_file():         # not written while this process waited
                from telegate_jax.motion import synth  # lazy: only needed on first use

                synth.generate_library(folder / "clips", minutes=minutes, seed=seed, overwrite=True,
                                       progress=progress, version=version)
                save(load_motions(folder / "clips"), lib_path, overwrite=True)
    lib = load(lib_path)
    return lib.select_groups(groups) if groups else lib


def config_library(cfg, motions=None, fps=None, warn=None, category=None) -> MotionLibrary:
    """A run's motions: `motions` (files, folders or a library npz) or the config's
    `motions`, else the synthetic library; limited to the config's expert groups
    (`cfg.groups`, comma-separated; all when empty), then to its random partition if it
    has one (`partition_parts`). Motions holding none of the groups are used whole, and
    `warn` (a callable taking one line) is told so. `category`: the category of every
    motion file whose category is not otherwise known (see `resolve_category`)."""
    lib = _config_groups(cfg, motions, fps, warn, category)
    if cfg.get("partition_parts", 0):
        lib = lib.random_partition(cfg.partition_parts, cfg.partition_index, cfg.partition_seed)
    return lib


def config_motion_paths(cfg) -> list[str]:
    """The motion files or folders a config names (`motions`, os.pathsep-separated)."""
    return [p for p in str(cfg.get("motions", "")).split(os.pathsep) if p]


def record_motions(cfg, motions, fps=None, category=None):
    """Write the motions a run trains on into its config (in place), as absolute paths."""
    cfg.motions = os.pathsep.join(str(Path(m).resolve()) for m in motions)
    cfg.motions_fps = float(fps or 0.0)
    cfg.motions_category = category or ""
    return cfg


def _config_groups(cfg, motions, fps, warn, category=None):
    groups = [g for g in cfg.groups.split(",") if g]
    if not motions and cfg.motions:      # the config's own motions, with its fps and category
        motions = config_motion_paths(cfg)
        fps = fps or cfg.get("motions_fps", 0.0) or None
        category = category or cfg.get("motions_category", "") or None
    paths = motions
    if not paths:
        return default_library(minutes=cfg.synth_minutes, seed=cfg.synth_seed, groups=groups,
                               version=cfg.get("synth_version", 1))
    lib = load_motions(paths, fps=fps, category=category)
    present = {robot.EXPERT_GROUPS[g] for g in set(lib.clip_group.tolist())}
    wanted = [g for g in groups if g in present]
    if groups and not wanted:
        if warn is not None:
            warn(f"note: the motions hold groups {sorted(present)}, none of {groups}; "
                 "training on all of them")
        return lib
    return lib.select_groups(wanted) if groups else lib

"""Readers and writers of G1 motion files.

Readers (all return a `Clip`, resampled to 50 Hz unless `fps_out=None`):

- **CSV** (Unitree / LAFAN retargeting style): no header, 36 columns per frame:
  root position xyz (m), root quaternion **x y z w**, 29 joint angles (MuJoCo G1
  order). The frame rate comes from the `fps` argument, else a sidecar JSON next to
  the file (`NAME.json` or `NAME.csv.json` holding `{"fps": 60}`), else 30 fps with
  a warning (g1_moves clips are 60 fps: pass `fps=60` / `--fps 60`).
- **GMR pickle** (`.pkl`): a dict with `fps`, `root_pos` (T,3), `root_rot` (T,4,
  x y z w) and `dof_pos` (T,29). Loaded through a restricted unpickler that admits
  only numpy arrays, dtypes, numpy scalars and plain containers: a pickle naming any
  other class is refused, never executed.
- **mjlab / BeyondMimic npz**: `fps`, `joint_pos` (T,29), `body_pos_w` (T,B,3),
  `body_quat_w` (T,B,4, w x y z), optionally `joint_names` / `body_names`. Joint and
  body order may be MuJoCo's (depth first) or IsaacLab's (breadth first). With name
  arrays the order is read from them; without, both orders are tried and the one
  whose forward kinematics reproduces `body_pos_w` (residual < 1 mm) is taken. If
  neither or both fit, the reader refuses rather than guess.
- **holosoma npz**: `qpos` (T, >=36: root xyz, root quaternion w x y z, 29 joints,
  MuJoCo order) and `fps`. holosoma's retargeter stores a frame period under that key
  in some versions, so a value below 1 is read as seconds per frame.

Writers: `write_npz` (mjlab layout + `joint_names`, `body_names`, `category`;
float32; byte-identical for identical clips, since zip timestamps are fixed) and
`write_csv` (36 columns, x y z w, plus a `NAME.json` sidecar holding the fps).
No writer overwrites an existing file unless asked to; both write atomically.

Every reader validates: finite values, DoF count, quaternion norms (normalised when
within 1e-3 of 1, an error otherwise), fps present and positive, and warns with
counts when joints leave their limits. Errors are `MotionFormatError`s whose text
is one line: `FILE: FIELD: what is wrong`.
"""

from __future__ import annotations

import io
import json
import os
import pickle
import warnings
import zipfile
from pathlib import Path

import numpy as np

from telegate_jax import robot
from telegate_jax.motion import kinematics
from telegate_jax.motion.kinematics import Clip

DEFAULT_CSV_FPS = 30.0
QUAT_NORM_TOLERANCE = 1e-3
ORDER_RESIDUAL = 1e-3  # m: FK residual under which an npz body/joint order is accepted
MOTION_SUFFIXES = (".csv", ".npz", ".pkl", ".pickle")


class MotionFormatError(ValueError):
    """A motion file that cannot be read; the message names the file and the field."""

    def __init__(self, path, field: str, message: str):
        self.path, self.field = str(path), field
        super().__init__(f"{path}: {field}: {message}")


class JointLimitWarning(UserWarning):
    pass


# ---------------------------------------------------------------- validation

def _validate(path, fps, root_pos, root_quat, joint_pos):
    """Check and normalise one motion's arrays; return them as float64."""
    if fps is None:
        raise MotionFormatError(path, "fps", "missing")
    try:
        fps = float(np.asarray(fps).reshape(-1)[0])
    except (TypeError, ValueError, IndexError) as exc:
        raise MotionFormatError(path, "fps", f"not a number ({exc})") from None
    if not np.isfinite(fps) or fps <= 0:
        raise MotionFormatError(path, "fps", f"must be a positive number, got {fps}")
    arrays = {}
    for field, value, width in (("root_pos", root_pos, 3), ("root_quat", root_quat, 4),
                                ("joint_pos", joint_pos, robot.NUM_JOINTS)):
        try:
            a = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            raise MotionFormatError(path, field, "not a numeric array") from None
        if a.ndim != 2 or a.shape[1] != width:
            what = "DoF count" if field == "joint_pos" else "shape"
            raise MotionFormatError(path, field, f"{what}: expected (T, {width}), got {a.shape}")
        bad = ~np.isfinite(a)
        if bad.any():
            t, k = np.argwhere(bad)[0]
            raise MotionFormatError(
                path, field, f"{int(bad.sum())} non-finite values (first at frame {t}, column {k})")
        arrays[field] = a
    T = {len(a) for a in arrays.values()}
    if len(T) != 1:
        raise MotionFormatError(path, "frames", f"fields disagree on the frame count: {sorted(T)}")
    if T.pop() < 2:
        raise MotionFormatError(path, "frames", "a clip needs at least 2 frames")
    q = arrays["root_quat"]
    norm = np.linalg.norm(q, axis=1)
    off = np.abs(norm - 1.0)
    if off.max() > QUAT_NORM_TOLERANCE:
        t = int(off.argmax())
        raise MotionFormatError(
            path, "root_quat", f"not a unit quaternion at frame {t} (norm {norm[t]:.6f})")
    arrays["root_quat"] = q / norm[:, None]
    _warn_limits(path, arrays["joint_pos"])
    return fps, arrays["root_pos"], arrays["root_quat"], arrays["joint_pos"]


def _warn_limits(path, joint_pos):
    lo, hi = robot.JOINT_LIMITS[:, 0], robot.JOINT_LIMITS[:, 1]
    out = (joint_pos < lo - 1e-6) | (joint_pos > hi + 1e-6)
    if out.any():
        per_joint = out.sum(0)
        worst = np.argsort(-per_joint)[:3]
        names = ", ".join(f"{robot.JOINT_NAMES[j]} {per_joint[j]}" for j in worst if per_joint[j])
        warnings.warn(f"{path}: joint_pos: {int(out.sum())} values outside the joint limits in "
                      f"{int(out.any(1).sum())} frames ({names})", JointLimitWarning, stacklevel=3)


# ---------------------------------------------------------------- CSV

def _sidecar_fps(path: Path):
    for side in (path.with_suffix(".json"), path.with_name(path.name + ".json")):
        if side.is_file():
            try:
                return float(json.loads(side.read_text())["fps"])
            except (ValueError, KeyError, TypeError) as exc:
                raise MotionFormatError(side, "fps", f"unreadable sidecar ({exc})") from None
    return None


def read_csv_arrays(path, fps=None):
    path = Path(path)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # "input contained no data": said below
            data = np.loadtxt(path, delimiter=",", ndmin=2)
    except ValueError as exc:
        # numpy's advice ("use `usecols` ...") is about its API, not the file
        why = str(exc).splitlines()[0].split("; use `usecols`")[0]
        raise MotionFormatError(path, "rows", f"not a numeric CSV ({why})") from None
    except UnicodeDecodeError:
        raise MotionFormatError(path, "rows", "not a text CSV (binary data)") from None
    if data.size == 0:
        raise MotionFormatError(path, "rows", "empty: no frames")
    if data.shape[1] != 36:
        raise MotionFormatError(path, "columns", f"expected 36 (root xyz, quat xyzw, 29 joints), "
                                                 f"got {data.shape[1]}")
    if fps is None:
        fps = _sidecar_fps(path)
    if fps is None:
        fps = DEFAULT_CSV_FPS
        warnings.warn(f"{path}: fps: not given and no sidecar; assuming {DEFAULT_CSV_FPS:g} "
                      "(pass fps / --fps)", stacklevel=3)
    return _validate(path, fps, data[:, :3], kinematics.xyzw_to_wxyz(data[:, 3:7]), data[:, 7:])


# ---------------------------------------------------------------- GMR pickle

class _RestrictedUnpickler(pickle.Unpickler):
    """Admits numpy arrays, dtypes and scalars only; plain containers need no class."""

    ALLOWED = {
        ("numpy", "ndarray"), ("numpy", "dtype"),
        ("numpy.core.multiarray", "_reconstruct"), ("numpy._core.multiarray", "_reconstruct"),
        ("numpy.core.multiarray", "scalar"), ("numpy._core.multiarray", "scalar"),
        ("numpy.core.numeric", "_frombuffer"), ("numpy._core.numeric", "_frombuffer"),
        ("collections", "OrderedDict"),
    }
    NUMPY_SCALARS = {"float64", "float32", "float16", "int64", "int32", "int16", "int8",
                     "uint8", "uint16", "uint32", "uint64", "bool_"}

    def find_class(self, module, name):
        if (module, name) in self.ALLOWED or (module == "numpy" and name in self.NUMPY_SCALARS):
            return super().find_class(module, name)
        raise pickle.UnpicklingError(f"refused class {module}.{name}")


def read_pickle_arrays(path):
    path = Path(path)
    try:
        with open(path, "rb") as f:
            obj = _RestrictedUnpickler(f).load()
    except pickle.UnpicklingError as exc:
        raise MotionFormatError(path, "pickle", str(exc)) from None
    except (EOFError, ValueError, TypeError, AttributeError, IndexError) as exc:
        raise MotionFormatError(path, "pickle", f"corrupt or truncated ({exc})") from None
    if not isinstance(obj, dict):
        raise MotionFormatError(path, "pickle", f"expected a dict, got {type(obj).__name__}")
    for key in ("fps", "root_pos", "root_rot", "dof_pos"):
        if key not in obj:
            raise MotionFormatError(path, key, "missing (GMR pickles hold fps, root_pos, "
                                               "root_rot, dof_pos)")
    rot = np.asarray(obj["root_rot"], dtype=np.float64)
    if rot.ndim != 2 or rot.shape[1] != 4:
        raise MotionFormatError(path, "root_rot", f"expected (T, 4), got {rot.shape}")
    return _validate(path, obj["fps"], obj["root_pos"], kinematics.xyzw_to_wxyz(rot),
                     obj["dof_pos"])


def write_pickle(path, fps, root_pos, root_quat, joint_pos, *, overwrite=False):
    """Write a GMR-style pickle (root_rot x y z w). Used by tests and converters."""
    payload = {"fps": float(fps), "root_pos": np.asarray(root_pos),
               "root_rot": kinematics.wxyz_to_xyzw(np.asarray(root_quat)),
               "dof_pos": np.asarray(joint_pos), "local_body_pos": None, "link_body_list": None}
    _atomic_write(path, pickle.dumps(payload, protocol=4), overwrite)


# ---------------------------------------------------------------- npz

def _open_npz(path):
    path = Path(path)
    if not path.is_file():
        raise MotionFormatError(path, "file", "not found" if not path.exists() else "not a file")
    if path.stat().st_size == 0:
        raise MotionFormatError(path, "npz", "empty file (0 bytes)")
    if not zipfile.is_zipfile(path):
        # np.load would try to unpickle it and report "pickled (object) data"
        with open(path, "rb") as f:
            zip_start = f.read(4) == b"PK\x03\x04"
        raise MotionFormatError(path, "npz", "not a readable npz archive, truncated or corrupt (its zip "
                                             "directory is missing)" if zip_start else
                                             "not an npz archive (no zip structure)")
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError) as exc:
        raise MotionFormatError(path, "npz", f"not a readable npz archive, truncated or corrupt "
                                             f"({type(exc).__name__}: {exc})") from None


def _names(z, key):
    return [str(n) for n in z[key].reshape(-1)] if key in z else None


def _order_from_names(path, names, ours, field):
    missing = [n for n in ours if n not in names]
    if missing:
        raise MotionFormatError(path, field, f"lacks {missing[:3]}{'...' if len(missing) > 3 else ''}")
    return np.array([names.index(n) for n in ours])


def _fk_residual(root_pos, root_quat, joint_pos, body_pos, body_perm):
    T = len(joint_pos)
    idx = np.unique(np.linspace(0, T - 1, min(T, 20)).astype(int))
    pos, _ = kinematics.forward_kinematics(root_pos[idx], root_quat[idx], joint_pos[idx])
    return float(np.abs(pos - body_pos[idx][:, body_perm]).max())


MUJOCO_ORDER, ISAACLAB_ORDER = "mujoco", "isaaclab"


def detect_npz_order(path, z):
    """Return (order, joint permutation, body permutation) mapping the file to our order."""
    joint_names, body_names = _names(z, "joint_names"), _names(z, "body_names")
    if joint_names is not None:
        jperm = _order_from_names(path, joint_names, robot.JOINT_NAMES, "joint_names")
        order = MUJOCO_ORDER if list(jperm) == list(range(robot.NUM_JOINTS)) else ISAACLAB_ORDER \
            if joint_names[:robot.NUM_JOINTS] == list(robot.ISAACLAB_JOINT_NAMES) else "named"
        bperm = (_order_from_names(path, body_names, robot.BODY_NAMES, "body_names")
                 if body_names is not None else None)
        return order, jperm, bperm
    body_pos = np.asarray(z["body_pos_w"], np.float64)
    if body_pos.ndim != 3 or body_pos.shape[1] < robot.NUM_BODIES:
        raise MotionFormatError(path, "body_pos_w", f"expected (T, {robot.NUM_BODIES}, 3), "
                                                    f"got {body_pos.shape}")
    quat = np.asarray(z["body_quat_w"], np.float64)[:, 0]
    quat = quat / np.linalg.norm(quat, axis=-1, keepdims=True)
    jp = np.asarray(z["joint_pos"], np.float64)
    candidates = {
        MUJOCO_ORDER: (np.arange(robot.NUM_JOINTS), np.arange(robot.NUM_BODIES)),
        ISAACLAB_ORDER: (np.array([robot.ISAACLAB_JOINT_NAMES.index(n) for n in robot.JOINT_NAMES]),
                         np.array([robot.ISAACLAB_BODY_NAMES.index(n) for n in robot.BODY_NAMES])),
    }
    residual = {k: _fk_residual(body_pos[:, 0], quat, jp[:, jperm], body_pos, bperm)
                for k, (jperm, bperm) in candidates.items()}
    fits = [k for k, r in residual.items() if r < ORDER_RESIDUAL]
    text = ", ".join(f"{k} order {r:.3g} m" for k, r in residual.items())
    if len(fits) != 1:
        why = "no joint/body order reproduces body_pos_w" if not fits else "both orders fit"
        raise MotionFormatError(path, "joint_pos", f"{why} (FK residual: {text}); add "
                                                   "joint_names/body_names arrays to the file")
    return fits[0], *candidates[fits[0]]


def read_npz_arrays(path):
    """Return (format name, fps, root_pos, root_quat, joint_pos) of an mjlab or holosoma npz."""
    path = Path(path)
    z = _open_npz(path)
    if "qpos" in z:
        qpos = np.asarray(z["qpos"])
        if qpos.ndim != 2 or qpos.shape[1] < 7 + robot.NUM_JOINTS:
            raise MotionFormatError(path, "qpos", f"expected (T, >= 36), got {qpos.shape}")
        if "fps" not in z:
            raise MotionFormatError(path, "fps", "missing")
        fps = float(np.asarray(z["fps"]).reshape(-1)[0])
        fps = 1.0 / fps if 0 < fps < 1 else fps
        return ("holosoma-npz",) + _validate(path, fps, qpos[:, :3], qpos[:, 3:7], qpos[:, 7:36])
    for key in ("fps", "joint_pos", "body_pos_w", "body_quat_w"):
        if key not in z:
            raise MotionFormatError(path, key, "missing (mjlab npz holds fps, joint_pos, "
                                               "body_pos_w, body_quat_w; holosoma npz holds qpos)")
    jp = np.asarray(z["joint_pos"])
    if jp.ndim != 2 or jp.shape[1] != robot.NUM_JOINTS:
        raise MotionFormatError(path, "joint_pos", f"DoF count: expected (T, {robot.NUM_JOINTS}), "
                                                   f"got {jp.shape}")
    for key in ("joint_pos", "body_pos_w", "body_quat_w"):
        if not np.isfinite(z[key]).all():
            raise MotionFormatError(path, key, f"{int((~np.isfinite(z[key])).sum())} non-finite values")
    order, jperm, _ = detect_npz_order(path, z)
    root_pos = z["body_pos_w"][:, 0]
    root_quat = z["body_quat_w"][:, 0]
    return (f"mjlab-npz ({order} order)",) + _validate(path, z["fps"], root_pos, root_quat,
                                                       jp[:, jperm])


def _atomic_write(path, payload: bytes, overwrite: bool):
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path}: exists; refusing to overwrite (pass overwrite=True / --force)")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    tmp.write_bytes(payload)
    os.replace(tmp, path)


def npz_bytes(arrays: dict) -> bytes:
    """An uncompressed npz archive with fixed timestamps: same arrays, same bytes."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_STORED) as zf:
        for key, value in arrays.items():
            info = zipfile.ZipInfo(f"{key}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            with zf.open(info, "w", force_zip64=True) as f:
                np.lib.format.write_array(f, np.asanyarray(value), allow_pickle=False)
    return buf.getvalue()


def clip_arrays(clip: Clip) -> dict:
    f32 = lambda a: np.asarray(a, np.float32)  # noqa: E731
    out = {
        "fps": np.array([clip.fps], np.float32),
        "joint_pos": f32(clip.joint_pos), "joint_vel": f32(clip.joint_vel),
        "body_pos_w": f32(clip.body_pos_w), "body_quat_w": f32(clip.body_quat_w),
        "body_lin_vel_w": f32(clip.body_lin_vel_w), "body_ang_vel_w": f32(clip.body_ang_vel_w),
        "joint_names": np.array(robot.JOINT_NAMES), "body_names": np.array(robot.BODY_NAMES),
    }
    if clip.category:
        out["category"] = np.array(clip.category)
    return out


def write_npz(clip: Clip, path, *, overwrite=False):
    _atomic_write(path, npz_bytes(clip_arrays(clip)), overwrite)


def write_csv(clip: Clip, path, *, overwrite=False):
    path = Path(path)
    rows = np.concatenate([clip.root_pos, kinematics.wxyz_to_xyzw(clip.root_quat),
                           clip.joint_pos], axis=1)
    buf = io.StringIO()
    np.savetxt(buf, rows, delimiter=",", fmt="%.9g")
    sidecar = path.with_suffix(".json")
    if sidecar.exists() and not overwrite:
        raise FileExistsError(f"{sidecar}: exists; refusing to overwrite (pass overwrite=True)")
    _atomic_write(path, buf.getvalue().encode(), overwrite)
    _atomic_write(sidecar, json.dumps({"fps": clip.fps}).encode(), True)


# ---------------------------------------------------------------- dispatch

def read_arrays(path, fps=None):
    """(format, fps, root_pos, root_quat wxyz, joint_pos) of any supported file."""
    path = Path(path)
    if path.is_dir():
        raise MotionFormatError(path, "file", "a folder, not a motion file")
    if not path.is_file():
        raise MotionFormatError(path, "file", "not found")
    suffix = path.suffix.lower()
    if suffix == ".csv":
        return ("csv",) + read_csv_arrays(path, fps)
    if suffix in (".pkl", ".pickle"):
        return ("gmr-pkl",) + read_pickle_arrays(path)
    if suffix == ".npz":
        return read_npz_arrays(path)
    raise MotionFormatError(path, "format", f"unknown suffix {suffix!r}; expected one of "
                                            f"{MOTION_SUFFIXES}")


def load_clip(path, *, fps=None, fps_out=kinematics.TARGET_FPS, category=None) -> Clip:
    """Read any supported motion file into a `Clip` (50 Hz unless `fps_out=None`)."""
    path = Path(path)
    fmt, fps_in, root_pos, root_quat, joint_pos = read_arrays(path, fps)
    if category is None and path.suffix == ".npz":
        z = _open_npz(path)
        category = str(z["category"]) if "category" in z else None
    clip = kinematics.make_clip(path.stem, root_pos, root_quat, joint_pos, fps_in,
                                fps_out=fps_out, category=category, source=str(path))
    clip.source_format, clip.source_fps = fmt, fps_in
    return clip


def list_motion_files(paths) -> list[Path]:
    """Expand files and folders (recursively) into sorted motion files."""
    out = []
    for p in map(Path, paths):
        if p.is_dir():
            out += sorted(f for f in p.rglob("*") if f.suffix.lower() in MOTION_SUFFIXES
                          and not f.name.startswith("."))
        elif p.exists():
            out.append(p)
        else:
            raise MotionFormatError(p, "file", "not found")
    return out

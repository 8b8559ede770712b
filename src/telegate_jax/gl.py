"""Pick an offscreen OpenGL backend for MuJoCo before `mujoco` is imported.

MuJoCo reads MUJOCO_GL when it is imported, so CLIs that may render call
`configure_offscreen()` first. An explicit MUJOCO_GL always wins. Otherwise: EGL on
a machine with an NVIDIA GPU, OSMesa where its library is installed (CPU machines:
`apt-get install libosmesa6`), else nothing (rendering then reports it cannot).
"""

from __future__ import annotations

import ctypes.util
import os


def configure_offscreen() -> str | None:
    if "MUJOCO_GL" in os.environ:
        return os.environ["MUJOCO_GL"]
    if os.path.exists("/dev/nvidia0") and ctypes.util.find_library("EGL"):
        backend = "egl"
    elif ctypes.util.find_library("OSMesa"):
        backend = "osmesa"
    else:
        return None
    os.environ["MUJOCO_GL"] = backend
    os.environ.setdefault("PYOPENGL_PLATFORM", backend)
    return backend

"""`mujoco.mjx` without its import-time notice.

mujoco-mjx 3.17 prints "Failed to import warp: ..." (twice) to stdout when its optional
Warp back end is not installed, which we never use; on stdout it would open the output of
every command and of the files a user redirects that output to. Import mjx from here.
"""

import contextlib
import io
import sys

_NOTICE = ("Failed to import warp:", "Failed to import mujoco_warp:")

with contextlib.redirect_stdout(io.StringIO()) as _captured:
    from mujoco import mjx  # noqa: F401  (re-exported)

# anything else printed there was not the notice: pass it on
sys.stdout.write("".join(line for line in _captured.getvalue().splitlines(keepends=True)
                         if not line.startswith(_NOTICE)))

__all__ = ["mjx"]

"""Imports ``mujoco.mjx`` quietly.

mujoco-mjx 3.17 prints "Failed to import warp" to stdout when the optional
Warp backend is absent (it always is here); that line would land in the middle
of CLI output and JSON piped from it, so the import runs with stdout captured.
"""

import contextlib
import io

with contextlib.redirect_stdout(io.StringIO()):
  from mujoco import mjx  # noqa: F401  pylint: disable=g-import-not-at-top,unused-import

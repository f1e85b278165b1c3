"""chunk-rerank's library: robot, tasks, policies, data, critics (see docs/architecture.md).

MuJoCo picks its OpenGL backend from ``MUJOCO_GL`` once, when ``mujoco`` is first imported, and
its default (GLFW) needs a display. On a Linux machine without one, ``MUJOCO_GL`` defaults to
``egl`` here (Mesa renders in software on a CPU; a GPU driver's EGL is used where there is one),
as robosuite does; a ``MUJOCO_GL`` that is set is always honoured (:mod:`rl.envs.render`).
"""

import os as _os
import sys as _sys

__version__ = "0.1.0"

if (
    _sys.platform.startswith("linux")
    and not _os.environ.get("MUJOCO_GL")
    and "mujoco" not in _sys.modules
    and not _os.environ.get("DISPLAY")
    and not _os.environ.get("WAYLAND_DISPLAY")
):
    _os.environ["MUJOCO_GL"] = "egl"

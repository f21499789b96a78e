"""Offscreen OpenGL selection for MuJoCo, done before `mujoco` is first imported.

``MUJOCO_GL`` decides MuJoCo's GL context at import time. ``select_gl("auto")`` keeps ``egl`` when an EGL device
really renders (checked once in a child process, so a broken EGL cannot poison this one) and otherwise falls back to
``osmesa`` (software, always present here via libosmesa6). The choice lands in ``MUJOCO_GL``/``PYOPENGL_PLATFORM``.
"""

from __future__ import annotations

import os
import subprocess
import sys

_PROBE = (
    "import mujoco\n"
    "m = mujoco.MjModel.from_xml_string('<mujoco><worldbody><light pos=\"0 0 3\"/><camera name=\"c\" pos=\"0 0 2\"/>"
    "<geom type=\"sphere\" size=\".3\" rgba=\"1 0 0 1\"/></worldbody></mujoco>')\n"
    "d = mujoco.MjData(m); mujoco.mj_forward(m, d)\n"
    "r = mujoco.Renderer(m, 16, 16); r.update_scene(d, camera='c')\n"
    "print('ok' if r.render().max() > 0 else 'black')\n"
)
_chosen: str | None = None


def _works(backend: str) -> bool:
    env = dict(os.environ, MUJOCO_GL=backend, PYOPENGL_PLATFORM=backend)
    try:
        out = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired):
        return False
    return out.returncode == 0 and out.stdout.strip().endswith("ok")


def select_gl(preference: str = "auto") -> str:
    """Pick and export the GL backend: ``egl``, ``osmesa`` or ``auto`` (egl if it works, else osmesa)."""
    global _chosen
    if _chosen is not None:
        return _chosen
    if "mujoco" in sys.modules:  # too late to change; report what is in effect
        _chosen = os.environ.get("MUJOCO_GL", "glfw")
        return _chosen
    preference = (preference or "auto").lower()
    if preference == "auto":
        preference = "egl" if _works("egl") else "osmesa"
    os.environ["MUJOCO_GL"] = preference
    os.environ["PYOPENGL_PLATFORM"] = preference
    _chosen = preference
    return preference

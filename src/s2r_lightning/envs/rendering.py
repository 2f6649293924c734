"""Headless OpenGL backend selection and a camera renderer that reuses MuJoCo scenes.

MuJoCo (`mujoco.gl_context`), dm_control (`dm_control._render`) and PyOpenGL all fix their GL
platform when first imported, from MUJOCO_GL / PYOPENGL_PLATFORM. So the backend must be chosen
before any of them is imported, and a candidate can only be tried in a child process: a failed
EGL attempt in this process would leave PyOpenGL bound to EGL for good.
"""

from __future__ import annotations

import os
import subprocess
import sys
from typing import Any

import numpy as np

# Tried in this order when MUJOCO_GL is unset: EGL (GPU or Mesa llvmpipe) is faster than OSMesa.
GL_CANDIDATES: tuple[str, ...] = ("egl", "osmesa")

# The child renders one frame through dm_control, the exact path the environments use.
_PROBE = """
from dm_control import mujoco
physics = mujoco.Physics.from_xml_string(
    '<mujoco><worldbody><light pos="0 0 1"/><geom type="sphere" size=".1"/></worldbody></mujoco>')
assert physics.render(8, 8).shape == (8, 8, 3)
"""
_PROBE_TIMEOUT_S = 120.0


def _probe(backend: str) -> str | None:
    """Try rendering with `backend` in a child process; None on success, else the reason."""
    env = dict(os.environ, MUJOCO_GL=backend, PYOPENGL_PLATFORM=backend)
    try:
        proc = subprocess.run(
            [sys.executable, "-c", _PROBE],
            env=env,
            capture_output=True,
            text=True,
            timeout=_PROBE_TIMEOUT_S,
        )
    except subprocess.TimeoutExpired:
        return f"timed out after {_PROBE_TIMEOUT_S:.0f} s"
    if proc.returncode == 0:
        return None
    lines = [line for line in proc.stderr.strip().splitlines() if line.strip()]
    return lines[-1] if lines else f"exit status {proc.returncode}"


def _check_not_bound_yet(backend: str) -> None:
    """Fail if dm_control was imported earlier and auto-picked another backend."""
    render = sys.modules.get("dm_control._render")
    bound = getattr(render, "BACKEND", None)
    if render is not None and bound != backend:
        raise GLBackendError(
            f"dm_control was imported before ensure_gl_backend() and bound the GL backend "
            f"{bound!r}, not {backend!r}: call ensure_gl_backend() before importing dm_control "
            f"or mujoco, or set MUJOCO_GL={backend} in the environment"
        )


class GLBackendError(RuntimeError):
    """No usable headless GL backend (one line: what was tried and what is allowed)."""


#: set in os.environ once a backend rendered in a probe: child processes skip the probe
_CHECKED = "S2R_LIGHTNING_GL_CHECKED"


def ensure_gl_backend() -> str:
    """Choose the headless GL backend once per process tree and return its name.

    An explicit MUJOCO_GL is probed like the automatic choice (a glfw without a display, or a
    typo, is refused here, not as a traceback deep in the first render). Otherwise EGL, then
    OSMesa, is probed in a child process; the winner goes into os.environ (MUJOCO_GL and
    PYOPENGL_PLATFORM) so that later imports in this process and every child process use it
    without probing again.

    Raises:
        GLBackendError: the chosen backend or every candidate fails to render, or dm_control
            already bound another backend.
    """
    chosen = os.environ.get("MUJOCO_GL", "").strip()
    if chosen:
        if os.environ.get(_CHECKED) != chosen:
            reason = _probe(chosen)
            if reason is not None:
                raise GLBackendError(
                    f"MUJOCO_GL={chosen!r} cannot render here ({reason}); allowed: "
                    f"{', '.join(GL_CANDIDATES)} where installed, or unset MUJOCO_GL to pick one automatically"
                )
            os.environ[_CHECKED] = chosen
        if chosen in GL_CANDIDATES:
            os.environ.setdefault("PYOPENGL_PLATFORM", chosen)
        return chosen
    failures = []
    for backend in GL_CANDIDATES:
        reason = _probe(backend)
        if reason is None:
            _check_not_bound_yet(backend)
            os.environ["MUJOCO_GL"] = backend
            os.environ["PYOPENGL_PLATFORM"] = backend
            os.environ[_CHECKED] = backend
            return backend
        failures.append(f"{backend}: {reason}")
    raise GLBackendError(
        "no headless OpenGL backend works (tried " + "; ".join(failures) + "): install EGL "
        "(apt-get install libegl1 libgl1) or OSMesa (apt-get install libosmesa6), "
        "or set MUJOCO_GL to a backend that works here"
    )


class CameraRenderer:
    """Renders one camera of a dm_control Physics, keeping a MuJoCo scene per frame size.

    `physics.render` allocates and frees an mjvScene on every call (about 2 ms at 100x100 on
    llvmpipe); a kept `Camera` avoids that and produces the same pixels (tested).
    """

    def __init__(self, physics: Any, camera_id: int) -> None:
        self.physics = physics
        self.camera_id = camera_id
        self._cameras: dict[tuple[int, int], Any] = {}

    def _camera(self, height: int, width: int) -> Any:
        key = (height, width)
        if key not in self._cameras:
            from dm_control.mujoco.engine import Camera  # after ensure_gl_backend()

            self._cameras[key] = Camera(self.physics, height, width, camera_id=self.camera_id)
        return self._cameras[key]

    def rgb(self, height: int, width: int) -> np.ndarray:
        """The RGB frame, (height, width, 3) uint8, owned by the caller."""
        # Copy: the camera returns a view of its buffer, which the next render overwrites.
        return np.ascontiguousarray(self._camera(height, width).render())

    def segmentation(self, height: int, width: int) -> np.ndarray:
        """Per pixel (object id, mjtObj type), (height, width, 2) int32; (-1, -1) is skybox."""
        return self._camera(height, width).render(segmentation=True)

    def close(self) -> None:
        """Free the MuJoCo scenes."""
        for camera in self._cameras.values():
            camera.scene.free()
        self._cameras.clear()

"""Offscreen pictures of the peg scene: a side view along the arm's plane normal.

The camera looks along +y at the arm's plane (y = 0) from far away with a
narrow field of view, so the picture is close to a drawing of the plane: arm,
stand and board, with the near half of the board's wall translucent in the
rendered copy of the model and the far half dark, so that the slots read as
openings. :meth:`SideView.project` maps points of the plane to pixels, for
drawing on top of the picture.

MuJoCo chooses its OpenGL backend when it is first imported: for rendering
without a display, ``MUJOCO_GL=egl`` must be in the environment by then (the
``teleop figure4`` command sets it before importing anything that imports
MuJoCo).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from teleop.errors import TeleopError, check_count, check_number

__all__ = ["EGL_PACKAGES", "RenderError", "SideView", "ViewConfig"]

EGL_PACKAGES = ("libegl1", "libgl1-mesa-dri")
"""The Debian packages MuJoCo's EGL backend needs here (Mesa renders on the CPU)."""


class RenderError(TeleopError):
    """Offscreen rendering is not available (no EGL, no display)."""


@dataclass(frozen=True)
class ViewConfig:
    """The side camera and the picture's size."""

    width: int = 540
    """Picture width [px]."""
    height: int = 600
    """Picture height [px]."""
    lookat: tuple[float, float, float] = (0.30, 0.0, 0.42)
    """The point in the middle of the picture [m]: between the arm's base and the board."""
    distance: float = 2.4
    """Camera distance from ``lookat`` along -y [m]."""
    fovy: float = 24.0
    """Vertical field of view [deg]: narrow, so the view is nearly orthographic."""
    near_wall_alpha: float = 0.25
    """Opacity of the board's wall between the camera and the slots."""

    def __post_init__(self) -> None:
        check_count("width", self.width, 16)
        check_count("height", self.height, 16)
        check_number("distance", self.distance, positive=True)
        check_number("fovy", self.fovy, positive=True, hi=120)
        check_number("near_wall_alpha", self.near_wall_alpha, lo=0, hi=1)


class SideView:
    """Renders states of the peg scene from the side, offscreen.

    Args:
        model_path: The MJCF scene; None for the built-in one.
        config: Camera and size.

    Raises:
        RenderError: MuJoCo cannot render offscreen here (one line, naming what to install).
    """

    def __init__(self, model_path: str | Path | None = None, config: ViewConfig = ViewConfig()) -> None:
        import mujoco

        from teleop.paths import scene_path
        from teleop.sim import load_model

        self.config = config
        self.model = model = load_model(model_path if model_path is not None else scene_path())
        self.data = mujoco.MjData(model)
        self._tint(model)
        model.vis.global_.fovy = config.fovy
        model.vis.global_.offwidth = max(int(model.vis.global_.offwidth), config.width)
        model.vis.global_.offheight = max(int(model.vis.global_.offheight), config.height)
        try:
            self.renderer = mujoco.Renderer(model, config.height, config.width)
        except Exception as exc:  # any failure to get a GL context: not a bug here
            backend = os.environ.get("MUJOCO_GL", "").strip().lower() or "unset"
            first = " ".join(str(exc).split())[:160]
            need = f"Debian's {' and '.join(EGL_PACKAGES)} (apt-get install {' '.join(EGL_PACKAGES)})"
            hint = (f"MuJoCo's EGL backend needs {need}" if backend == "egl"
                    else f"render with MUJOCO_GL=egl, which needs {need}")
            raise RenderError(f"cannot render offscreen (MUJOCO_GL={backend}: {first}); {hint}") from None
        # No skybox: its bright horizon would run through the upper slot.
        self.renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = False
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        self.camera.lookat[:] = config.lookat
        self.camera.distance = config.distance
        self.camera.azimuth = 90.0  # looking along +y, at the arm's plane
        self.camera.elevation = 0.0
        self._eye: np.ndarray | None = None

    def _tint(self, model) -> None:
        """The near wall translucent, the far wall dark, no floor reflections (this copy only)."""
        import mujoco

        def geom(name: str) -> int:
            return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)

        # The board's wall halves either side of the slots' plane: the camera is at -y.
        near, far = geom("wall_right_visual"), geom("wall_left_visual")
        if near >= 0:
            model.geom_matid[near] = -1
            model.geom_rgba[near] = (0.62, 0.68, 0.78, self.config.near_wall_alpha)
        if far >= 0:
            model.geom_matid[far] = -1
            model.geom_rgba[far] = (0.16, 0.17, 0.21, 1.0)
        model.mat_reflectance[:] = 0.0

    def render(self, qpos: np.ndarray) -> np.ndarray:
        """The picture of the scene at positions ``qpos`` (nq,), (height, width, 3) uint8."""
        import mujoco

        qpos = np.asarray(qpos, dtype=float)
        if qpos.shape != (self.model.nq,):
            raise TeleopError(f"render needs qpos of shape ({self.model.nq},), got {qpos.shape}")
        self.data.qpos[:] = qpos
        self.data.qvel[:] = 0.0
        mujoco.mj_forward(self.model, self.data)
        self.renderer.update_scene(self.data, self.camera)
        cams = self.renderer.scene.camera
        # Mono rendering draws from between the two stereo eyes (half the ipd each side).
        self._eye = (np.array(cams[0].pos) + np.array(cams[1].pos)) / 2
        self._gl = cams[0]
        return self.renderer.render().copy()

    def project(self, xz: np.ndarray, y: float = 0.0) -> np.ndarray:
        """Pixels (u right, v down) of points (n, 2) = (x, z) [m] in the plane at ``y``, (n, 2)."""
        if self._eye is None:
            raise TeleopError("project() needs a render() first (it fixes the camera)")
        p = np.asarray(xz, dtype=float).reshape(-1, 2)
        world = np.stack([p[:, 0], np.full(len(p), y), p[:, 1]], axis=1)
        gl = self._gl
        fwd, up = np.array(gl.forward), np.array(gl.up)
        right = np.cross(fwd, up)
        d = world - self._eye
        zc, xc, yc = d @ fwd, d @ right, d @ up
        half_h = (gl.frustum_top - gl.frustum_bottom) / 2
        half_w = half_h * self.config.width / self.config.height
        xn = (xc / zc * gl.frustum_near - gl.frustum_center) / half_w
        yn = (yc / zc * gl.frustum_near - (gl.frustum_top + gl.frustum_bottom) / 2) / half_h
        return np.stack([(xn + 1) / 2 * self.config.width, (1 - yn) / 2 * self.config.height], axis=1)

    def close(self) -> None:
        """Free the GL context."""
        self.renderer.close()

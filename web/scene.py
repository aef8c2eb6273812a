"""What the browser app draws and where: the side view, the pointer on the arm's plane,
the predictor's bars (Figure 4), the slot marker and the model as drawn (near wall cut away)."""

from __future__ import annotations

import logging
import math
from typing import Any

import mujoco
import numpy as np
import viser

from teleop.tasks.peg import SLOTS

__all__ = ["FRONT", "HANDLE_FRONT", "SLOT_COLOURS", "VIEW_CENTRE", "Y_AXIS", "SlotMarker", "bar_segments", "drawing_model", "forecast_points", "frame_camera", "pointer_on_plane", "reset_camera", "slot_positions", "view_pose"]

_log = logging.getLogger(__name__)

FRONT = 0.07
"""Overlays (bars, target marker) sit this far in front of the arm's plane, towards
the camera, so the gripper's fingers (3 cm either side of the plane) never hide them [m]."""
HANDLE_FRONT = 0.045
"""The drag handle sits this far in front of the arm's plane, before the fingers [m]."""
Y_AXIS = (0.7071067811865476, 0.7071067811865476, 0.0, 0.0)
"""Rotation taking a cylinder's axis (z) onto -y, so the disc faces the side view."""
SLOT_COLOURS = {"upper": (230, 80, 60), "middle": (240, 170, 30), "lower": (60, 160, 230)}


def slot_positions(model: mujoco.MjModel, data: mujoco.MjData) -> dict[str, np.ndarray]:
    """World position of each slot's mouth, from sites or bodies named after it [m]."""
    out: dict[str, np.ndarray] = {}
    for slot in SLOTS:
        i = _find_named(model, mujoco.mjtObj.mjOBJ_SITE, ("slot", slot))
        if i is None:
            i = _find_named(model, mujoco.mjtObj.mjOBJ_SITE, (slot,))
        if i is not None:
            out[slot] = data.site_xpos[i].copy()
            continue
        j = _find_named(model, mujoco.mjtObj.mjOBJ_BODY, ("slot", slot))
        if j is not None:
            out[slot] = data.xpos[j].copy()
    return out


class SlotMarker:
    """The labelled arrow at the target slot's mouth (the live UI and playback)."""

    def __init__(self, scene: Any, name: str, slot_xyz: dict[str, np.ndarray], plane_y: float) -> None:
        self._slot_xyz, self._plane_y = slot_xyz, plane_y
        self.arrow = scene.add_arrows(name, points=np.zeros((1, 2, 3)), colors=(230, 80, 60), shaft_radius=0.006,
                                      head_radius=0.014, head_length=0.025, visible=False)
        self.label = scene.add_label(f"{name}/label", "target slot", visible=False)
        self.slot: str | None = None

    def place(self, slot: str | None) -> None:
        """Point at ``slot``'s mouth (hidden for None or a slot the model lacks)."""
        if slot == self.slot:
            return
        self.slot = slot
        xyz = self._slot_xyz.get(slot) if slot is not None else None
        if xyz is None:
            self.arrow.visible = self.label.visible = False
            return
        # An arrow just in front of the arm's plane (towards the camera), pointing
        # down at the slot's mouth from the side the arm approaches (smaller x).
        tip = np.array([xyz[0] - 0.015, self._plane_y - 0.06, xyz[2] + 0.01])
        tail = tip + np.array([-0.07, 0.0, 0.045])
        self.arrow.points = np.array([[tail, tip]])
        self.arrow.colors = np.array([SLOT_COLOURS[slot]], dtype=np.uint8)
        self.arrow.visible = True
        self.label.position = tail + np.array([0.0, 0.0, 0.015])
        self.label.text = f"target: {slot}"
        self.label.visible = True


VIEW_CENTRE = (0.30, 0.42)
"""(x, z) the default view looks at: the middle of arm, stand and board [m]."""


def view_pose(plane_y: float, *, distance: float = 1.55, elevation: float = 8.0) -> dict[str, Any]:
    """The default camera: a side view along the arm's plane normal (+y).

    It frames the arm at home (its elbow up to 0.8 m), the stand and the board,
    whose slots show as openings through the translucent near wall, and looks a
    few degrees down so the floor reads as a floor.

    Args:
        plane_y: y of the arm's plane of motion [m].
        distance: Camera distance from the look-at point [m].
        elevation: Angle above the horizontal [deg].

    Returns:
        ``position``, ``look_at``, ``up`` and ``fov`` [rad] for viser's camera.
    """
    centre = np.array([VIEW_CENTRE[0], plane_y, VIEW_CENTRE[1]])
    e = math.radians(elevation)
    return {"position": centre + distance * np.array([0.0, -math.cos(e), math.sin(e)]),
            "look_at": centre, "up": (0.0, 0.0, 1.0), "fov": math.radians(38.0)}


def frame_camera(server: viser.ViserServer, plane_y: float, *, distance: float = 1.55) -> None:
    """Sets every new browser's initial camera to :func:`view_pose`."""
    pose = view_pose(plane_y, distance=distance)
    ic = server.initial_camera
    ic.fov = pose["fov"]
    ic.look_at = pose["look_at"]
    ic.position = pose["position"]
    ic.up = pose["up"]


def reset_camera(client: viser.ClientHandle, plane_y: float) -> None:
    """Put one browser's camera back to the default view."""
    pose = view_pose(plane_y)
    with client.atomic():
        client.camera.fov = pose["fov"]
        client.camera.up_direction = pose["up"]
        client.camera.look_at = pose["look_at"]
        client.camera.position = pose["position"]


def pointer_on_plane(camera: Any, screen_xy: Any, plane_y: float) -> np.ndarray | None:
    """Where a pointer at ``screen_xy`` points on the plane y = ``plane_y``, as (x, z) [m].

    Args:
        camera: A viser camera (``position``, ``wxyz`` camera-to-world in OpenCV
            convention, vertical ``fov`` [rad], ``aspect``).
        screen_xy: The pointer in viser's OpenCV screen coordinates, [0, 1] x [0, 1]
            from the top left.
        plane_y: The arm plane's y [m].

    Returns:
        (x, z) [m], or None if the inputs are not finite or the ray misses the plane.
    """
    import viser.transforms as vtf

    try:
        u, v = (float(c) for c in screen_xy)
        pos = np.asarray(camera.position, dtype=float).reshape(3)
        rot = vtf.SO3(np.asarray(camera.wxyz, dtype=float).reshape(4)).as_matrix()
        fov, aspect = float(camera.fov), float(camera.aspect)
    except (TypeError, ValueError, AssertionError, ZeroDivisionError):  # no camera from the page yet
        return None
    if not all(math.isfinite(c) for c in (u, v, fov, aspect, *pos, *rot.ravel())) or fov <= 0 or aspect <= 0:
        return None
    t = math.tan(fov / 2.0)
    ray = rot @ np.array([(2.0 * u - 1.0) * t * aspect, (2.0 * v - 1.0) * t, 1.0])
    if abs(ray[1]) < 1e-9:
        return None
    d = (plane_y - pos[1]) / ray[1]
    if d <= 0:
        return None
    p = pos + d * ray
    return np.array([p[0], p[2]])


def forecast_points(path_xz: np.ndarray, spacing: float, max_bars: int) -> np.ndarray:
    """Points along a predicted path at equal arc length, for the bars (Figure 4).

    Equal time steps bunch up where the actor is slow; equal arc length keeps
    the bars apart whatever the speed.

    Args:
        path_xz: Predicted gripper positions, (H, 2) [m], starting next to the gripper.
        spacing: Arc length between bars [m].
        max_bars: At most this many points.

    Returns:
        (n, 2) points, n <= ``max_bars``; empty when the path is shorter than ``spacing``.
    """
    p = np.asarray(path_xz, dtype=float).reshape(-1, 2)
    p = p[np.all(np.isfinite(p), axis=1)]
    if len(p) < 2:
        return np.zeros((0, 2))
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    arc = np.concatenate(([0.0], np.cumsum(seg)))
    n = min(int(arc[-1] // spacing), max_bars)
    if n == 0:
        return np.zeros((0, 2))
    at = spacing * np.arange(1, n + 1)
    return np.stack([np.interp(at, arc, p[:, 0]), np.interp(at, arc, p[:, 1])], axis=1)


def bar_segments(points_xz: np.ndarray, half_length: float, plane_y: float) -> np.ndarray:
    """Short bars perpendicular to a predicted path, like the paper's Figure 4.

    Args:
        points_xz: Predicted gripper positions, shape ``(H, 2)`` [m] (x, z).
        half_length: Half a bar's length [m].
        plane_y: The arm plane's y coordinate [m].

    Returns:
        Segment end points, shape ``(H, 2, 3)`` [m]. Non-finite predictions give
        zero-length bars at the origin rather than poisoning the scene.
    """
    p = np.asarray(points_xz, dtype=float).reshape(-1, 2)
    n = len(p)
    out = np.zeros((max(n, 1), 2, 3))
    if n == 0:
        return out
    finite = np.all(np.isfinite(p), axis=1)
    p = np.where(finite[:, None], p, 0.0)
    # Tangent by central differences (one-sided at the ends); a stationary path
    # has no direction, so its bars stand upright.
    if n >= 2:
        tangent = np.gradient(p, axis=0)
    else:
        tangent = np.zeros_like(p)
    norm = np.linalg.norm(tangent, axis=1)
    still = norm < 1e-9
    tangent = np.where(still[:, None], np.array([1.0, 0.0]), tangent / np.where(still, 1.0, norm)[:, None])
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
    a = p + half_length * normal
    b = p - half_length * normal
    out[:, 0, 0], out[:, 0, 2] = a[:, 0], a[:, 1]
    out[:, 1, 0], out[:, 1, 2] = b[:, 0], b[:, 1]
    out[:, :, 1] = plane_y
    out[~finite] = 0.0
    return out


def _find_named(model: mujoco.MjModel, obj: mujoco.mjtObj, words: tuple[str, ...]) -> int | None:
    """First element of type ``obj`` whose name contains every word (case-insensitive)."""
    count = {mujoco.mjtObj.mjOBJ_SITE: model.nsite, mujoco.mjtObj.mjOBJ_BODY: model.nbody}[obj]
    for i in range(count):
        name = (mujoco.mj_id2name(model, obj, i) or "").lower()
        if all(w in name for w in words):
            return i
    return None


def drawing_model(model: mujoco.MjModel) -> mujoco.MjModel:
    """A copy of the model to draw, with the board cut away on the camera's side.

    Seen from the side (:func:`view_pose`), the wall on the camera's side of the
    slots hides them; left out of the drawing (mjviser skips geoms with alpha
    0), the slots show as openings and a peg in a slot stays visible. The far
    wall is drawn darker so the openings read as holes. Only colours change; the
    session simulates its own model.
    """
    import copy

    out = copy.deepcopy(model)
    for name, rgba in (("wall_right_visual", (0.0, 0.0, 0.0, 0.0)), ("wall_left_visual", (0.25, 0.28, 0.34, 1.0))):
        g = mujoco.mj_name2id(out, mujoco.mjtObj.mjOBJ_GEOM, name)
        if g >= 0:
            out.geom_rgba[g] = rgba
            out.geom_matid[g] = -1  # the material's colour would win over geom_rgba
    return out

"""The scene in Foxglove's own schemas, so that its 3D panel shows the arm, the peg and the board.

Three JSON channels, with the schemas that ``@foxglove/schemas`` publishes
(vendored in ``foxglove_schemas/``, version :data:`FOXGLOVE_SCHEMAS_VERSION`):

* ``/scene`` (``foxglove.SceneUpdate``), once, at the first control step: one
  entity per body that has visible geoms, its primitives in the body's frame;
* ``/tf`` (``foxglove.FrameTransforms``), with a ``/state`` every :data:`TF_PERIOD`
  of session time and after every reset: the world pose of every body that
  moves (a joint on its way to the world);
* ``/scene/target`` (``foxglove.SceneUpdate``), whenever the target slot
  changes: an arrow onto the slot's site and a label; a deletion when there is none.

Frame transforms per body plus one static scene, rather than the primitives
again at every step: a step then costs seven poses instead of 33 primitives,
and Foxglove moves the entities (``frame_locked``) between the transforms.
Separate topics because Foxglove, on a seek, shows the last message of each
topic before that time: the last ``/tf`` holds every moving body, the one
``/scene`` the whole geometry, the last ``/scene/target`` the slot in force.
Frame names are the MuJoCo body names; the root is ``world``.
"""

from __future__ import annotations

import functools
import json
import math
from pathlib import Path
from typing import Any, Mapping

import mujoco
import numpy as np

__all__ = ["FOXGLOVE_SCHEMAS_VERSION", "SCENE_CHANNELS", "SceneChannels", "TARGET_SITES", "TF_PERIOD", "foxglove_schema"]

FOXGLOVE_SCHEMAS_VERSION = "2.1.0"
"""Version of the npm package ``@foxglove/schemas`` the files in ``foxglove_schemas/`` come from."""

SCENE_CHANNELS: Mapping[str, str] = {
    "/scene": "foxglove.SceneUpdate",
    "/tf": "foxglove.FrameTransforms",
    "/scene/target": "foxglove.SceneUpdate",
}
"""Topic -> Foxglove schema name of the scene channels."""

_SCHEMA_DIR = Path(__file__).with_name("foxglove_schemas")

TARGET_SITES: Mapping[str, str] = {"upper": "slot_upper", "middle": "slot_middle", "lower": "slot_lower"}
"""Target slot -> the MJCF site at the centre of its opening (models/board.xml)."""

_TARGET_COLOR = {"r": 0.1, "g": 0.85, "b": 0.25, "a": 0.9}
_PLANE_EXTENT = 1.0  # [m] half size drawn for an infinite MuJoCo plane (size 0)
_PLANE_THICKNESS = 0.002  # [m]
TF_PERIOD = 0.2
"""Least session time [s] between two ``/tf`` messages (and one after every reset): 5 Hz,
between which Foxglove interpolates. Each costs the writer thread about what a control
step's three other messages cost; at 20 or 10 Hz they took recording past its 10 %
overhead aim (docs/recording.md)."""


@functools.cache
def foxglove_schema(name: str) -> bytes:
    """The published JSON schema of ``foxglove.NAME`` (``SceneUpdate``, ``FrameTransforms``), without
    the indentation of the vendored file (a file holds every schema twice: data and summary)."""
    text = (_SCHEMA_DIR / f"{name.removeprefix('foxglove.')}.json").read_text(encoding="utf-8")
    return json.dumps(json.loads(text), separators=(",", ":"), ensure_ascii=False).encode()


def _stamp(ns: int) -> dict[str, int]:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _vec(v: Any) -> dict[str, float]:
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}


def _quat(q: Any) -> dict[str, float]:
    """MuJoCo's (w, x, y, z) as Foxglove's {x, y, z, w}."""
    return {"x": float(q[1]), "y": float(q[2]), "z": float(q[3]), "w": float(q[0])}


def _pose(pos: Any, quat: Any) -> dict[str, Any]:
    return {"position": _vec(pos), "orientation": _quat(quat)}


def _body_name(model: mujoco.MjModel, b: int) -> str:
    name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b)
    return name if name else f"body{b}"


def _entity(ns: int, frame: str, eid: str) -> dict[str, Any]:
    return {"timestamp": _stamp(ns), "frame_id": frame, "id": eid, "lifetime": {"sec": 0, "nsec": 0},
            "frame_locked": True, "metadata": [], "arrows": [], "cubes": [], "spheres": [], "cylinders": [],
            "lines": [], "triangles": [], "texts": [], "models": []}


class SceneChannels:
    """Builds the scene channels' messages from a MuJoCo model (see the module).

    Used from the recorder's writer thread only (it keeps its own ``MjData``); the
    model is only read, so one model may serve several. The geometry is turned into
    primitives here, once, not in the writer thread.

    Args:
        model: The compiled scene, with its visual geoms.

    Attributes:
        moving: Body ids written to ``/tf``, the bodies with a joint on their way to the world.
        skipped: Names of visible geoms that have no Foxglove primitive (meshes, height fields).
    """

    def __init__(self, model: mujoco.MjModel) -> None:
        self.model = m = model
        self.data = d = mujoco.MjData(m)
        mujoco.mj_kinematics(m, d)  # qpos0: the pose of everything that never moves
        moves = np.zeros(m.nbody, bool)
        for b in range(1, m.nbody):  # parents come before their children
            moves[b] = moves[m.body_parentid[b]] or m.body_jntnum[b] > 0 or m.body_mocapid[b] >= 0
        self.moving = [b for b in range(m.nbody) if moves[b]]
        self._tf_bodies = [(_body_name(m, b), b) for b in self.moving]
        self._qpos, self._xpos, self._xquat = d.qpos, d.xpos, d.xquat  # live views
        self._frame_of = {b: (_body_name(m, b) if moves[b] else "world") for b in range(m.nbody)}
        self._moves = moves
        self.skipped: list[str] = []
        self._targets = {}
        for slot, site_name in TARGET_SITES.items():
            sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, site_name)
            if sid >= 0:
                b = int(m.site_bodyid[sid])
                pos = m.site_pos[sid] if moves[b] else d.site_xpos[sid]
                self._targets[slot] = (self._frame_of[b], np.array(pos, dtype=float))
        self._scene = self._build_scene()

    # ---------------------------------------------------------------- geometry

    def _color(self, g: int) -> dict[str, float]:
        m = self.model
        rgba = np.array(m.geom_rgba[g], dtype=float)
        mat = int(m.geom_matid[g])
        if mat >= 0 and np.allclose(rgba, (0.5, 0.5, 0.5, 1.0)):  # MuJoCo's rule: a default rgba defers to the material
            rgba = np.array(m.mat_rgba[mat], dtype=float)
            tex = int(np.max(m.mat_texid[mat])) if m.mat_texid.ndim == 2 else int(m.mat_texid[mat])
            if tex >= 0 and m.tex_nchannel[tex] >= 3:  # a textured floor: its average colour
                adr, n, c = int(m.tex_adr[tex]), int(m.tex_height[tex] * m.tex_width[tex]), int(m.tex_nchannel[tex])
                texels = np.asarray(m.tex_data[adr:adr + n * c]).reshape(n, c)[:, :3]
                rgba[:3] *= texels.mean(axis=0) / 255.0
        return {"r": float(rgba[0]), "g": float(rgba[1]), "b": float(rgba[2]), "a": float(rgba[3])}

    def _geom_pose(self, g: int) -> tuple[np.ndarray, np.ndarray]:
        """Position and (w, x, y, z) quaternion of geom ``g`` in its entity's frame."""
        m, d = self.model, self.data
        if self._moves[m.geom_bodyid[g]]:
            return np.array(m.geom_pos[g]), np.array(m.geom_quat[g])
        q = np.zeros(4)
        mujoco.mju_mat2Quat(q, d.geom_xmat[g])
        return np.array(d.geom_xpos[g]), q

    def _add_geom(self, entity: dict[str, Any], g: int) -> None:
        m = self.model
        kind, size, color = int(m.geom_type[g]), m.geom_size[g], self._color(g)
        pos, quat = self._geom_pose(g)
        t = mujoco.mjtGeom
        if kind == t.mjGEOM_BOX:
            entity["cubes"].append({"pose": _pose(pos, quat), "size": _vec(2 * size), "color": color})
        elif kind in (t.mjGEOM_SPHERE, t.mjGEOM_ELLIPSOID):
            s = 2 * (size[[0, 0, 0]] if kind == t.mjGEOM_SPHERE else size)
            entity["spheres"].append({"pose": _pose(pos, quat), "size": _vec(s), "color": color})
        elif kind in (t.mjGEOM_CYLINDER, t.mjGEOM_CAPSULE):  # both along the geom's z, as Foxglove's cylinder
            r, h = float(size[0]), float(size[1])
            entity["cylinders"].append({"pose": _pose(pos, quat), "size": _vec((2 * r, 2 * r, 2 * h)),
                                        "bottom_scale": 1.0, "top_scale": 1.0, "color": color})
            if kind == t.mjGEOM_CAPSULE:  # Foxglove has no capsule: a cylinder with a sphere at each end
                axis = np.zeros(3)
                mujoco.mju_rotVecQuat(axis, np.array([0.0, 0.0, h]), quat)
                for end in (pos + axis, pos - axis):
                    entity["spheres"].append({"pose": _pose(end, quat), "size": _vec((2 * r,) * 3), "color": color})
        elif kind == t.mjGEOM_PLANE:
            half = [float(s) if s > 0 else _PLANE_EXTENT for s in size[:2]]
            below = np.zeros(3)
            mujoco.mju_rotVecQuat(below, np.array([0.0, 0.0, -_PLANE_THICKNESS / 2]), quat)
            entity["cubes"].append({"pose": _pose(pos + below, quat),
                                    "size": _vec((2 * half[0], 2 * half[1], _PLANE_THICKNESS)), "color": color})
        else:
            name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or f"geom{g}"
            self.skipped.append(name)

    def _visible(self, g: int) -> bool:
        """Drawn by MuJoCo's default viewer: groups 0-2 (the collision boxes are group 3), not transparent."""
        return int(self.model.geom_group[g]) < 3 and self._color(g)["a"] > 0

    # ---------------------------------------------------------------- messages

    def scene(self, stamp_ns: int) -> dict[str, Any]:
        """The ``/scene`` SceneUpdate: every visible geom, one entity per body (static bodies in ``world``)."""
        stamp = _stamp(stamp_ns)
        return {"deletions": [], "entities": [{**e, "timestamp": stamp} for e in self._scene]}

    def _build_scene(self) -> list[dict[str, Any]]:
        m = self.model
        self.skipped = []
        entities: dict[int, dict[str, Any]] = {}
        for g in range(m.ngeom):
            if not self._visible(g):
                continue
            b = int(m.geom_bodyid[g])
            ent = entities.get(b)
            if ent is None:
                ent = entities[b] = _entity(0, self._frame_of[b], _body_name(m, b))
                ent["metadata"].append({"key": "body", "value": _body_name(m, b)})
            self._add_geom(ent, g)
        return list(entities.values())

    def target(self, stamp_ns: int, slot: str | None) -> dict[str, Any]:
        """The ``/scene/target`` SceneUpdate: an arrow onto ``slot`` and a label, or the marker deleted."""
        found = self._targets.get(slot) if slot is not None else None
        if found is None:
            return {"deletions": [{"timestamp": _stamp(stamp_ns), "type": 0, "id": "target"}], "entities": []}
        frame, p = found
        ent = _entity(stamp_ns, frame, "target")
        ent["metadata"].append({"key": "slot", "value": slot})
        # Foxglove's arrow points along its pose's +x: from in front of the board onto the opening.
        ent["arrows"].append({"pose": _pose(p - (0.12, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)), "shaft_length": 0.08,
                              "shaft_diameter": 0.008, "head_length": 0.04, "head_diameter": 0.024,
                              "color": _TARGET_COLOR})
        ent["spheres"].append({"pose": _pose(p, (1.0, 0.0, 0.0, 0.0)), "size": _vec((0.012,) * 3),
                               "color": _TARGET_COLOR})
        ent["texts"].append({"pose": _pose(p + (-0.08, 0.0, 0.035), (1.0, 0.0, 0.0, 0.0)), "billboard": True,
                             "font_size": 14.0, "scale_invariant": True, "color": _TARGET_COLOR,
                             "text": f"target: {slot}"})
        return {"deletions": [], "entities": [ent]}

    def transforms(self, stamp_ns: int, qpos: list[float]) -> dict[str, Any] | None:
        """The ``/tf`` FrameTransforms for ``qpos``: world pose of every moving body; None if not finite."""
        if not math.isfinite(sum(qpos)):  # the /state message says so with a nonfinite event
            return None
        self._qpos[:] = qpos
        mujoco.mj_kinematics(self.model, self.data)
        # Whole arrays to lists and plain loops: a third cheaper than fancy indexing (writer thread).
        pos, quat = self._xpos.tolist(), self._xquat.tolist()
        stamp = _stamp(stamp_ns)
        out = []
        for name, b in self._tf_bodies:
            p = pos[b]
            w, x, y, z = quat[b]
            out.append({"timestamp": stamp, "parent_frame_id": "world", "child_frame_id": name,
                        "translation": {"x": p[0], "y": p[1], "z": p[2]}, "rotation": {"x": x, "y": y, "z": z, "w": w}})
        return {"transforms": out}

"""The browser teleoperation app: a viser server around one :class:`Session`.

Threads and who touches what:

- the *control* thread (:class:`web.runner.RealTimeLoop`) calls ``session.step()``
  once per control period; it is the only caller of the control step (Figure 2);
- the *render* thread copies the MuJoCo state under ``session.lock`` and pushes
  it to the browsers through mjviser (``ViserMujocoScene``), draws the
  predictor's bars, keeps the drag handle on the gripper and refreshes the panels;
- viser's callbacks (GUI, drags, hotkeys) only write the mouse inbox
  (``MouseSupervisor``) and the session's settings (``Session.set_*``); the
  record toggle only calls ``teleop.recording.session``'s ``start_recording``/``stop_recording``, whose
  writer thread keeps file I/O off the control thread.

The person drags the gripper itself (a handle drawn on it, moved in the same
frame as the arm) or, with orbiting off, presses anywhere in the view and drags:
the target follows the pointer's motion projected onto the arm's plane. Keys I,
J, K, L move the gripper, G closes and H opens it (viser's camera owns W, A, S,
D, Q, E and the arrow keys, with no way to turn that off).

Who may steer follows the link a page was opened with (``web.security``): only
a page opened with the operator token can be the operator, and the newest such
page takes over (a reload, or the same link opened on another machine); pages
opened with the watch token, and operator pages that were taken over from,
watch: their controls are per-client GUI elements created disabled, they get no
handle, and every callback checks the sender's client id, so a watcher cannot
command even by sending messages by hand. The operator may hand control back to
another page holding the operator link. While no operator is connected the
session takes no steps. Files are named, never given as paths (``web.files``).
"""

from __future__ import annotations

import logging
import math
import socket
import threading
import time
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Literal, Protocol

import mujoco
import numpy as np
import viser
from mjviser import ViserMujocoScene

from teleop.errors import ConfigError, RecordingError, TeleopError
from teleop.recording.session import recording_of, start_recording, stop_recording
from teleop.supervisors.mouse import BROWSER_MAX_TIME, person_session
from teleop.tasks.peg import SLOTS
from web import security
from web.files import DEFAULT_LEARNER_DIR, LEARNER_NAME_HELP, LearnerFolder
from web.oncelog import OncePerKind
from web.runner import LoopStats, RealTimeLoop, realtime_threads, request_priority, request_realtime

__all__ = [
    "DEFAULT_RECORD_DIR", "SLOTS", "TeleopApp", "WebConfig", "bar_segments", "check_host", "frame_camera",
    "ignore_signals", "make_session", "restore_signals", "serve", "stop_on_signals",
]

_log = logging.getLogger(__name__)


_K_MODES = {"learned (visitation)": "auto", "slider": "slider"}
_RELEASED = {"actor drives": "actor", "hold still": "hold"}
MOVE_KEYS: dict[str, tuple[float, float]] = {"I": (0.0, 1.0), "K": (0.0, -1.0), "J": (-1.0, 0.0), "L": (1.0, 0.0)}
"""Keyboard teleoperation: key -> direction (x, z) in the arm's plane (up, down, left, right)."""
DEFAULT_MAX_TIME = BROWSER_MAX_TIME
"""A browser trial's time limit [s]: a person needs longer than the scripted supervisor's 30 s."""
_FRONT = 0.07
"""Overlays (bars, target marker) sit this far in front of the arm's plane, towards
the camera, so the gripper's fingers (3 cm either side of the plane) never hide them [m]."""
_HANDLE_FRONT = 0.045
"""The drag handle sits this far in front of the arm's plane, before the fingers [m]."""
_Y_AXIS = (0.7071067811865476, 0.7071067811865476, 0.0, 0.0)
"""Rotation taking a cylinder's axis (z) onto -y, so the disc faces the side view."""
_SLOT_COLOURS = {"upper": (230, 80, 60), "middle": (240, 170, 30), "lower": (60, 160, 230)}
DEFAULT_RECORD_DIR = "recordings"
"""Directory the record toggle writes to unless ``--record DIR`` chose another."""


@dataclass(frozen=True)
class WebConfig:
    """How the browser app serves and draws."""

    host: str = "127.0.0.1"
    """Interface to bind; anything but loopback exposes the arm to the network."""
    port: int = 8080
    """TCP port; 0 picks a free one (see ``TeleopApp.port``)."""
    env_map: bool = True
    """Light the scene with an environment map (costly in software WebGL)."""
    shadows: bool = True
    """Let the default lights cast shadows (costly in software WebGL)."""
    render_hz: float = 30.0
    """Least overlay updates per second (target marker, drag handle) [Hz]; the arm is
    drawn right after every control step, and only then."""
    bars_hz: float = 15.0
    """Predictor-bar updates per second [Hz]."""
    status_hz: float = 4.0
    """Status-panel refreshes per second [Hz]."""
    keepalive_hz: float = 5.0
    """While a drag is held still the held target is re-sent this often [Hz], so the
    mouse inbox's staleness timer only releases browsers that really went away."""
    hold_limit: float = 30.0
    """A drag held without any pointer motion for this long is no longer kept alive,
    so a lost "end" (a tab that lost the pointer) cannot steer forever [s]."""
    operator_grace: float = 10.0
    """When the operator's page goes away while others watch, the role waits this
    long for a new page (the operator reloading: viser sees a new client) before
    the newest remaining page opened with the operator link gets it [s]; 0 hands
    it over at once. The drag is released at once either way. A reload's new page
    connected 1.7–3.8 s after the old one left here, with software WebGL and tests
    running beside it; a busy machine takes longer."""
    bar_half_length: float = 0.015
    """Half the length of one predictor bar, perpendicular to the path [m]."""
    bars_horizon: float = 3.0
    """How far ahead the bars forecast the actor alone [s]."""
    bar_spacing: float = 0.02
    """Arc length between two bars [m]: a slow actor gives few bars, not a blob."""
    handle_radius: float = 0.04
    """Radius of the disc drawn on the gripper that the person drags [m]."""
    verbose: bool = False
    """Let viser print its own banner and connection log."""
    nice: int | None = -10
    """Nice value requested for the server's threads before they start (needs
    privileges; refused quietly otherwise); None leaves the priority alone."""
    realtime_priority: int = 10
    """SCHED_RR priority (1..99) asked for the control thread alone, 0 for none.
    Measured with four software-rendering browsers on two shared cores: about 9 %
    of control periods overran without it, under 1 % with it (``teleop bench web``).
    The thread sleeps most of each period, and Linux caps real-time threads at
    95 % of a core, so a runaway step cannot freeze the machine."""
    server_priority: int = 5
    """SCHED_RR priority (1..99, below ``realtime_priority``) for the server's other
    threads (viser's event loop and pool, the render thread), 0 for none. They share
    the GIL with the control thread: one preempted by a browser while holding it
    stalls the control step (see ``web.runner.realtime_threads``). Measured with
    four browsers on two cores: GIL waits of the control thread of up to 370 ms
    without it, under 30 ms with it. Together they use about a tenth of a core."""
    max_clients: int = 16
    """Browsers (websockets) connected at once at most; further ones are refused."""
    allow_hosts: tuple[str, ...] = ()
    """Host names besides ``localhost`` the server answers to, e.g. a reverse proxy's
    public name (``--allow-host``); other names in a request's ``Host`` are refused."""

    def __post_init__(self) -> None:
        if not (0 <= self.port <= 65535):
            raise ConfigError(f"port must be in 0..65535, got {self.port}")
        if not (math.isfinite(self.operator_grace) and 0 <= self.operator_grace <= 60):
            raise ConfigError(f"operator_grace must be in [0, 60] s, got {self.operator_grace!r}")
        if not (math.isfinite(self.hold_limit) and self.hold_limit > 0):
            raise ConfigError(f"hold_limit must be a positive number of seconds, got {self.hold_limit!r}")
        for name in ("bars_horizon", "bar_spacing", "handle_radius", "bar_half_length"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"{name} must be a positive number, got {value!r}")
        for name in ("render_hz", "bars_hz", "status_hz", "keepalive_hz"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.1 <= value <= 240):
                raise ConfigError(f"{name} must be in [0.1, 240] Hz, got {value!r}")
        if not 0 <= self.realtime_priority <= 99:
            raise ConfigError(f"realtime_priority must be in 0..99, got {self.realtime_priority}")
        if not 0 <= self.server_priority <= 99:
            raise ConfigError(f"server_priority must be in 0..99, got {self.server_priority}")
        if isinstance(self.max_clients, bool) or not isinstance(self.max_clients, int) or not 1 <= self.max_clients <= 1000:
            raise ConfigError(f"max_clients must be an integer in 1..1000, got {self.max_clients!r}")
        if self.server_priority and self.realtime_priority and self.server_priority >= self.realtime_priority:
            raise ConfigError(
                f"server_priority ({self.server_priority}) must be below realtime_priority "
                f"({self.realtime_priority}), so the control step goes first"
            )


class _SessionLike(Protocol):
    """The parts of ``teleop.session.Session`` the app uses (see the contract)."""

    lock: Any
    sim: Any
    config: Any
    learning_curve: list[tuple[int, float]]

    def step(self) -> Any: ...
    def reset_trial(self) -> None: ...
    def predict(self) -> np.ndarray: ...
    def status(self) -> Any: ...
    def set_k_mode(self, mode: Literal["slider", "auto"]) -> None: ...
    def set_k(self, k: float) -> None: ...
    def set_slot(self, slot: str) -> None: ...
    def set_learning(self, on: bool) -> None: ...
    def set_exploration(self, on: bool) -> None: ...
    def set_when_released(self, m: Literal["actor", "hold"]) -> None: ...
    def save_learner(self, path: Any) -> None: ...
    def load_learner(self, path: Any) -> None: ...
    @property
    def recording(self) -> Path | None: ...
    def record_event(self, kind: str, **fields: Any) -> None: ...


def recording_path(session: Any) -> Path | None:
    """The file ``session`` is being recorded to, or None."""
    rec = recording_of(session)
    return None if rec is None else rec.path


def check_host(host: str, port: int) -> None:
    """Raises ConfigError unless a server could listen on ``host`` (a local address or name).

    viser retries a failed bind on the next port forever, and lets a port out of
    range kill its thread, so both would hang the command instead of failing.
    Whether the port itself is free is left to viser: it takes the next free one,
    and :func:`note_port_taken` says so.
    """
    if not 0 <= port <= 65535:
        raise ConfigError(f"port must be in 0..65535, got {port}")
    try:
        infos = socket.getaddrinfo(host or None, 0, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except (socket.gaierror, UnicodeError) as exc:
        raise ConfigError(f"cannot serve on host {host!r}: {getattr(exc, 'strerror', None) or exc}") from None
    error: OSError | None = None
    for family, kind, proto, _, addr in infos:
        try:
            with socket.socket(family, kind, proto) as probe:
                probe.bind(addr)  # port 0: any free one; only the address is tested
            return
        except OSError as exc:
            error = exc
    raise ConfigError(f"cannot serve on host {host!r}: {error.strerror if error else 'no address'} "
                      "(not an address of this machine?)")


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
        self.arrow.colors = np.array([_SLOT_COLOURS[slot]], dtype=np.uint8)
        self.arrow.visible = True
        self.label.position = tail + np.array([0.0, 0.0, 0.015])
        self.label.text = f"target: {slot}"
        self.label.visible = True


def note_port_taken(asked: int, got: int, out: Callable[[str], None]) -> None:
    """Say so when viser took another port than the one asked for (it was in use)."""
    if asked != 0 and got != asked:
        out(f"teleop: port {asked} is in use; serving on {got} instead")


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


def _finite_float(value: Any) -> float | None:
    try:
        v = float(value)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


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


def make_session(
    slot: str = "upper",
    *,
    seed: int = 0,
    load_learner: str | Path | None = None,
    mouse_kwargs: dict[str, Any] | None = None,
    max_time: float = DEFAULT_MAX_TIME,
    wait_for_start: bool = True,
) -> tuple[Any, Any]:
    """The session the browser drives and its mouse inbox (``teleop.supervisors.mouse.person_session``),
    optionally continuing a saved learner.

    Args:
        slot: Target slot, one of :data:`SLOTS`.
        seed: Master seed of the session.
        load_learner: Optional ``.npz`` learner to start from.
        mouse_kwargs: Extra keyword arguments of ``MouseSupervisor`` (e.g. ``stale_after``).
        max_time: A trial's time limit [s].
        wait_for_start: Trials wait for the person (False: they start at once, for tests).

    Returns:
        ``(session, mouse)``: the ``teleop.session.Session`` and its ``MouseSupervisor``.

    Raises:
        ConfigError: An unknown slot.
    """
    session, mouse = person_session(slot, seed=seed, max_time=max_time, wait_for_start=wait_for_start,
                                    mouse_kwargs=mouse_kwargs)
    if load_learner is not None:
        session.load_learner(load_learner)
    return session, mouse


@dataclass
class _Settings:
    """The person's settings as last chosen (the app's copy, to fill new panels)."""

    k: float = 0.5
    k_mode: str = "auto"
    slot: str = "upper"
    when_released: str = "actor"
    learning: bool = True
    exploration: bool = True
    min_weight: float = 1.0
    stochastic_k: bool = False
    max_time: float = DEFAULT_MAX_TIME
    orbit: bool = False


@dataclass
class _Panel:
    """One browser's controls (client-scoped GUI) and, for the operator, its drag handle."""

    client: viser.ClientHandle
    may_operate: bool = False
    """Opened with the operator link: only such pages can be the operator."""
    inputs: list[Any] = field(default_factory=list)
    handles: dict[str, Any] = field(default_factory=dict)
    grip_handle: Any = None
    """The disc on the gripper the operator drags (operator only)."""
    backdrop: Any = None
    """An invisible wall behind the scene that turns a press beside the handle into a drag."""
    dragging: bool = False
    grab_offset: np.ndarray | None = None
    """Gripper minus pointer on the arm's plane at the drag's start [m]: the target keeps it."""
    last_target: np.ndarray | None = None
    last_keepalive: float = 0.0
    last_motion: float = 0.0


class TeleopApp:
    """The viser server, its panels and its threads around one session.

    Args:
        session: A ``teleop.session.Session`` (or anything with its interface).
        mouse: The ``MouseSupervisor`` the session was built with.
        config: Serving and drawing settings.
        record_dir: The folder the record toggle writes into (``--record DIR``);
            :data:`DEFAULT_RECORD_DIR` when None. The page cannot choose another.
        learner_dir: The folder the page saves learners into and loads them from
            (``--learners DIR``); ``web.files.DEFAULT_LEARNER_DIR`` when None.
        tokens: The secrets of the operator and watch links (``web.security``);
            fresh random ones when None.
    """

    def __init__(
        self,
        session: _SessionLike,
        mouse: Any,
        config: WebConfig = WebConfig(),
        *,
        record_dir: str | Path | None = None,
        learner_dir: str | Path | None = None,
        tokens: security.Tokens | None = None,
    ) -> None:
        self.session = session
        self.mouse = mouse
        self.config = config
        self.record_dir = Path(record_dir if record_dir is not None else DEFAULT_RECORD_DIR).expanduser()
        self.learners = LearnerFolder(learner_dir if learner_dir is not None else DEFAULT_LEARNER_DIR)
        self.tokens = tokens if tokens is not None else security.Tokens.generate()
        self.guard = security.Guard(security.AccessPolicy(
            tokens=self.tokens, bind_host=config.host, allow_hosts=config.allow_hosts, max_clients=config.max_clients,
        ))
        """Checks every request and message from browsers (``web.security``)."""
        self._rec_lock = threading.Lock()  # one start/stop at a time (callbacks run in a pool)
        self._shown_recording: Path | None = None
        self.recording_failure: str | None = None
        """Why the last recording stopped by itself (disk full, disk gone), until the next one starts."""
        self.on_recording_failed: Callable[[str], None] | None = None
        """Called (from a server thread) with the reason when a recording fails; ``serve`` prints it."""
        self._frame_errors = OncePerKind(_log, logging.ERROR)
        sim_config = session.task.sim.config
        self.workspace = tuple(float(v) for v in sim_config.workspace)
        self.loop = RealTimeLoop(self._control_step, float(sim_config.control_dt))
        self.loop.realtime_priority = config.realtime_priority
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._lock = threading.RLock()  # panels, operator, settings
        self._panels: dict[int, _Panel] = {}
        self._operator: int | None = None
        self._vacated: int | None = None
        """The operator that left, while its role waits for a reload (``WebConfig.operator_grace``)."""
        self._settings = self._initial_settings()
        self.rejected_inputs = 0
        """Bad values from browsers that were ignored (NaN, inf, wrong type)."""
        self._heading: str | None = None
        """The slot the actor's forecast heads for, as last drawn (None: not clear)."""
        self.render_times: list[float] = []
        """Durations of the last frames that drew the arm [s] (bounded), for the benchmark."""

        model = session.task.sim.model
        self._grip_site = _find_named(model, mujoco.mjtObj.mjOBJ_SITE, ("grip",))
        if self._grip_site is None:
            self._grip_site = _find_named(model, mujoco.mjtObj.mjOBJ_SITE, ("tcp",))
        with session.lock:
            data = session.task.sim.data
            self.plane_y = float(data.site_xpos[self._grip_site][1]) if self._grip_site is not None else 0.0
            self._slot_xyz = slot_positions(model, data)

        # Before any server thread exists, so that all of them inherit it.
        self.priority_raised = request_priority(config.nice) if config.nice is not None else False
        # viser's event loop thread starts here and inherits the real-time class
        # (as do the pool threads it starts later); this thread is put back after.
        check_host(config.host, config.port)
        with realtime_threads(config.server_priority) if config.server_priority else nullcontext(False) as rt:
            self.server = security.start_server(self.guard, host=config.host, port=config.port,
                                                verbose=config.verbose)
        self.server_realtime = bool(rt)
        """True if viser's threads run in the real-time class (``WebConfig.server_priority``)."""
        self.server.gui.configure_theme(control_width="medium", show_share_button=False, brand_color=(40, 90, 170))
        self.server.gui.main_panel.dock_right()
        self.server.gui.set_panel_label("teleop")
        self.scene = ViserMujocoScene(self.server, drawing_model(model), num_envs=1)
        # The handle, bars and slot marker live in world coordinates; mjviser's
        # tracking would shift the whole scene under them.
        self.scene.camera_tracking_enabled = False
        if not config.env_map:
            self.server.scene.configure_environment_map(None)
        self.server.scene.configure_default_lights(True, cast_shadow=config.shadows)
        self._set_initial_camera()
        self._build_scene_overlays()
        self._build_shared_gui()
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)

    # -- lifecycle -----------------------------------------------------------
    def _control_step(self) -> None:
        """The control loop's step: the session's, while an operator is connected.

        Nobody's absence runs trials: with no operator (none yet, or between a
        reload's two pages) the world stands still, trial clock included.
        """
        if self._operator is not None:
            self.session.step()

    @property
    def port(self) -> int:
        """The TCP port actually bound."""
        return int(self.server.get_port())

    @property
    def url(self) -> str:
        """The operator's link: a page opened from it steers (keep it secret)."""
        return self._base_url() + self.tokens.path("operator")

    @property
    def watch_url(self) -> str | None:
        """The watch-only link (None without tokens: then every page may steer)."""
        return self._base_url() + self.tokens.path("watch") if self.tokens.enabled else None

    def _base_url(self) -> str:
        host = self.config.host
        shown = "127.0.0.1" if host in ("", "0.0.0.0", "::") else f"[{host}]" if ":" in host else host
        return f"http://{shown}:{self.port}"

    def start(self) -> None:
        """Start the control loop and the render thread."""
        warm_up = getattr(self.session, "warm_up", None)
        if warm_up is not None:  # compile before the first real-time step, not in it
            warm_up()
        self.loop.start()
        t = threading.Thread(target=self._render_loop, name="teleop-render", daemon=True)
        t.start()
        self._threads.append(t)
        t = threading.Thread(target=self._watch_recording, name="teleop-recording-watch", daemon=True)
        t.start()
        self._threads.append(t)

    def stop(self) -> None:
        """Stop the threads and the server; saves nothing."""
        self._stop.set()
        self.loop.stop()
        for t in self._threads:
            t.join(2.0)
        self.mouse.end_drag(None)
        self.server.stop()

    @property
    def operator_id(self) -> int | None:
        """Client id of the browser in control, or None."""
        with self._lock:
            return self._operator

    def stats(self) -> LoopStats:
        """The control loop's counters."""
        return self.loop.stats()

    # -- construction helpers --------------------------------------------------
    def _initial_settings(self) -> _Settings:
        """The settings the session starts with (its status, else its config)."""
        cfg = self.session.config
        try:
            st = self.session.status()
        except Exception:  # a session that cannot report yet: fall back to its config
            st = None
        k_cfg = getattr(cfg, "k", "auto")
        k_mode = getattr(st, "k_mode", None) or ("auto" if k_cfg == "auto" else "slider")
        k = getattr(self.session, "k_slider", None)
        if k is None:
            k = 0.0 if k_cfg == "auto" else float(k_cfg)
        return _Settings(
            k=float(np.clip(float(k), 0.0, 1.0)),
            k_mode=str(k_mode),
            slot=str(getattr(st, "slot", None) or getattr(cfg, "slot", "upper")),
            when_released=str(getattr(st, "when_released", None) or getattr(cfg, "when_released", "actor")),
            learning=bool(getattr(st, "learning", getattr(cfg, "learning", True))),
            exploration=bool(getattr(st, "exploration", getattr(cfg, "exploration", True))),
            min_weight=float(getattr(st, "min_weight", getattr(cfg, "supervisor_min_weight", 1.0))),
            stochastic_k=bool(getattr(st, "stochastic_k", getattr(cfg, "stochastic_k", False))),
            max_time=float(getattr(st, "max_time", DEFAULT_MAX_TIME)),
        )

    def _set_initial_camera(self) -> None:
        frame_camera(self.server, self.plane_y)

    MAX_BARS = 24
    """Bars drawn at most (the rest of the segments are parked, zero length, at the path's end)."""

    def _build_scene_overlays(self) -> None:
        sc = self.server.scene
        n = self.MAX_BARS + 2  # bars, then the two strokes of the end marker
        colours = np.tile(np.array([255, 110, 0], dtype=np.uint8), (n, 2, 1))
        self.bars = sc.add_line_segments(
            "/teleop/bars",
            points=np.zeros((n, 2, 3)),
            colors=colours,
            thickness=0.006,
        )
        self._bar_colours = colours
        self.target_marker = sc.add_icosphere(
            "/teleop/target", radius=0.012, color=(255, 60, 160), visible=False
        )
        self.slot_marker = SlotMarker(sc, "/teleop/slot_marker", self._slot_xyz, self.plane_y)
        # Invisible probe whose x is the last rendered control step, sent in the
        # same atomic batch as the arm's pose: lets a page measure step->screen latency.
        self.clock_probe = sc.add_frame("/teleop/probe", show_axes=False, visible=False)
        self.slot_marker.place(self._settings.slot)

    def _build_shared_gui(self) -> None:
        gui = self.server.gui
        self.status_md = gui.add_markdown("Starting…", order=0)
        self.curve = gui.add_uplot(
            data=(np.zeros(0), np.zeros(0)),
            series=(
                {"label": "trial"},
                {"label": "time to insert [s]", "stroke": "#2866c4", "width": 2, "points": {"show": True, "size": 4}},
            ),
            scales={"x": {"time": False}, "y": {"auto": True}},
            title="Learning curve",
            aspect=1.6,
            padding=(14, 12, 0, 0),  # top, right, bottom, left [px]: room for the top y label under the title
            order=1000,
            visible=False,  # shown from the first insertion on; an empty chart is just a box
        )
        self._curve_hint = gui.add_markdown("*Learning curve: appears after the first insertion.*", order=999)
        self._curve_len = -1

    # -- per-browser panels ------------------------------------------------------
    def _on_connect(self, client: viser.ClientHandle) -> None:
        role = self.guard.role_of(client.client_id)
        if role is None:  # gone again before its first message was handled
            return
        with self._lock:
            panel = self._build_panel(client)
            panel.may_operate = role == "operator"
            self._panels[client.client_id] = panel
            if panel.may_operate:
                # The newest page with the operator link steers: a reload, or the
                # operator moving to another machine, needs no extra step.
                self._vacated = None
                self._set_operator_locked(client.client_id)
            else:
                self._apply_roles_locked()
        _log.info("browser %d connected with the %s link (operator: %s)", client.client_id, role, self._operator)

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        cid = client.client_id
        # Release first: a browser closed mid-drag must not keep steering.
        self.mouse.end_drag(cid)
        with self._lock:
            panel = self._panels.pop(cid, None)
            if panel is not None:
                panel.dragging = False
            if self._operator == cid:
                self._operator = None
                # Who steered is part of the record: this one left (a reload may take the role back).
                self.session.record_event("operator_change", client_id=None, previous=cid)
                heirs = self._heirs_locked()
                if heirs and self.config.operator_grace > 0:
                    # Perhaps a reload: a new page with the operator link takes the role
                    # (_on_connect); else, after the grace, another such page does.
                    self._vacated = cid
                    timer = threading.Timer(self.config.operator_grace, self._end_vacancy, args=(cid,))
                    timer.daemon = True
                    timer.start()
                elif heirs:
                    self._set_operator_locked(max(heirs))
            self._apply_roles_locked()
        _log.info("browser %d disconnected (operator: %s)", cid, self._operator)

    def _end_vacancy(self, previous: int) -> None:
        """The grace period after the operator left is over: the newest page with the operator link takes over."""
        with self._lock:
            if self._operator is None and self._vacated == previous and not self._stop.is_set():
                self._vacated = None
                heirs = self._heirs_locked()
                if heirs:
                    self._set_operator_locked(max(heirs))
                else:
                    self._apply_roles_locked()

    def _heirs_locked(self, but: int | None = None) -> list[int]:
        """Browsers that may become the operator (opened with its link), except ``but``."""
        return [cid for cid, p in self._panels.items() if p.may_operate and cid != but]

    def _build_panel(self, client: viser.ClientHandle) -> _Panel:
        gui = client.gui
        s = self._settings
        p = _Panel(client=client)
        hd = p.handles
        hd["role"] = gui.add_markdown("", order=1)
        with gui.add_folder("Supervise", order=10):
            hd["start"] = gui.add_button("Start trial  [Space]", hint="Let the actor go from home (or just drag)")
            hd["close"] = gui.add_button("Close gripper  [G]", hint="The fingers close and stay closed while you drag")
            hd["open"] = gui.add_button("Open gripper  [H]", hint="The fingers open (let go of the peg)")
            hd["released"] = gui.add_dropdown(
                "When released",
                tuple(_RELEASED),
                initial_value=_key_for(_RELEASED, s.when_released),
                hint="Who drives while you are not dragging",
            )
            hd["min_weight"] = gui.add_slider(
                "Your weight", min=0.1, max=1.0, step=0.05, initial_value=max(s.min_weight, 0.1),
                hint="While you drag, your command keeps at least this share (1: you drive, k = 0); "
                     "below 1 the actor blends in with k up to 1 - your weight",
            )
        with gui.add_folder("Gain k", order=20):
            hd["k_mode"] = gui.add_dropdown(
                "k from", tuple(_K_MODES), initial_value=_key_for(_K_MODES, s.k_mode),
                hint="The learned visitation histogram (section 3.1), or the slider",
            )
            hd["k"] = gui.add_slider("k (slider)", min=0.0, max=1.0, step=0.01, initial_value=s.k,
                                     hint="0: you drive; 1: the actor drives (used when k from = slider)")
            hd["stochastic"] = gui.add_checkbox(
                "k as probability", initial_value=s.stochastic_k,
                hint="Footnote 2: each step the actor drives with probability k, else you do")
        with gui.add_folder("Task", order=30):
            hd["slot"] = gui.add_dropdown("Target slot", SLOTS, initial_value=s.slot,
                                          hint="Hidden from the actor")
            hd["reset"] = gui.add_button("Reset trial  [R]")
            hd["max_time"] = gui.add_number("Time limit [s]", initial_value=s.max_time, min=5.0, max=600.0,
                                            step=5.0, hint="From the next trial on")
            hd["learning"] = gui.add_checkbox("Learning", initial_value=s.learning)
            hd["exploration"] = gui.add_checkbox("Exploration", initial_value=s.exploration)
        with gui.add_folder("View", order=35, expand_by_default=False):
            hd["reset_view"] = gui.add_button("Reset view", hint="Back to the side view")
            hd["orbit"] = gui.add_checkbox("Orbit with left drag", initial_value=s.orbit,
                                           hint="Off: a press beside the gripper drags it too, and the view stays")
        with gui.add_folder("Learner", order=40, expand_by_default=False):
            hd["learner_name"] = gui.add_text("Name", initial_value="learner",
                                              hint=f"A learner in the server's learners folder: {LEARNER_NAME_HELP}")
            hd["save"] = gui.add_button("Save learner")
            hd["load"] = gui.add_button("Load learner")
            hd["new_learner"] = gui.add_button("New learner", color="red",
                                               hint="Start over: a fresh actor and critic, no autonomy earned")
            hd["learners"] = gui.add_markdown(self._learners_text())
        with gui.add_folder("Operator", order=50, expand_by_default=False):
            hd["handover_to"] = gui.add_dropdown("Hand over to", ("-",), initial_value="-",
                                                 hint="Each browser's panel tells its number")
            hd["handover"] = gui.add_button("Hand over", hint="The chosen browser becomes the operator; you watch")
            hd["handover_hint"] = gui.add_markdown("")
        with gui.add_folder("Recording", order=60):
            recording = recording_path(self.session)
            hd["record"] = gui.add_checkbox("Record", initial_value=recording is not None,
                                            hint="Record the session to a new session-YYYYmmdd-HHMMSS.mcap in the "
                                                 "server's recording folder (replay it with teleop replay)")
            hd["record_file"] = gui.add_markdown(self._recording_text(recording))
        hd["cmd_close"] = gui.add_command("Close gripper", hotkey="G")
        hd["cmd_open"] = gui.add_command("Open gripper", hotkey="H")
        hd["cmd_reset"] = gui.add_command("Reset trial", hotkey="R")
        hd["cmd_start"] = gui.add_command("Start trial", hotkey="space")
        for key, name in zip(MOVE_KEYS, ("up", "down", "left", "right")):
            hd[f"cmd_{key}"] = gui.add_command(f"Move {name}", hotkey=key)  # type: ignore[arg-type]
        p.inputs = [hd[n] for n in ("start", "close", "open", "released", "min_weight", "k_mode", "stochastic", "slot",
                                    "reset", "max_time", "learning", "exploration", "learner_name", "save", "load",
                                    "new_learner", "record", "cmd_close", "cmd_open", "cmd_reset",
                                    "cmd_start", *(f"cmd_{key}" for key in MOVE_KEYS))]
        cid = client.client_id

        def op(fn: Callable[[Any], None]) -> Callable[[Any], Any]:
            """Run ``fn`` only for the operator's own input events (not server-side syncs)."""

            async def cb(event: Any) -> None:
                if event.client_id is None:
                    return  # our own server-side sync of a panel
                if event.client_id != self.operator_id:
                    # A watcher's input got through (viser leaves some number boxes
                    # enabled): ignore it and put its panel back to the settings.
                    _log.info("ignored an input from watching browser %s", event.client_id)
                    self._sync_panels(None)
                    return
                fn(event)

            return cb

        hd["start"].on_click(op(lambda e: self.on_start(cid)))
        hd["cmd_start"].on_trigger(op(lambda e: self.on_start(cid)))
        hd["close"].on_click(op(lambda e: self.on_grip(cid, True)))
        hd["open"].on_click(op(lambda e: self.on_grip(cid, False)))
        hd["cmd_close"].on_trigger(op(lambda e: self.on_grip(cid, True)))
        hd["cmd_open"].on_trigger(op(lambda e: self.on_grip(cid, False)))
        for key, (dx, dz) in MOVE_KEYS.items():
            hd[f"cmd_{key}"].on_trigger(op(lambda e, dx=dx, dz=dz: self.on_key(cid, dx, dz)))
        hd["min_weight"].on_update(op(lambda e: self.on_min_weight(cid, e.target.value)))
        hd["stochastic"].on_update(op(lambda e: self.on_stochastic(cid, e.target.value)))
        hd["max_time"].on_update(op(lambda e: self.on_max_time(cid, e.target.value)))
        hd["reset_view"].on_click(lambda e: reset_camera(client, self.plane_y))  # anyone's own view
        hd["orbit"].on_update(op(lambda e: self.on_orbit(cid, e.target.value)))
        hd["new_learner"].on_click(op(lambda e: self.on_new_learner(cid)))
        hd["released"].on_update(op(lambda e: self.on_when_released(cid, e.target.value)))
        hd["k_mode"].on_update(op(lambda e: self.on_k_mode(cid, e.target.value)))
        hd["k"].on_update(op(lambda e: self.on_k(cid, e.target.value)))
        hd["slot"].on_update(op(lambda e: self.on_slot(cid, e.target.value)))
        hd["reset"].on_click(op(lambda e: self.on_reset(cid)))
        hd["cmd_reset"].on_trigger(op(lambda e: self.on_reset(cid)))
        hd["learning"].on_update(op(lambda e: self.on_learning(cid, e.target.value)))
        hd["exploration"].on_update(op(lambda e: self.on_exploration(cid, e.target.value)))

        def file_op(kind: str) -> Callable[[Any], None]:
            def cb(event: Any) -> None:  # plain def: file I/O runs in viser's thread pool
                if event.client_id is None or event.client_id != self.operator_id:
                    return
                self.on_learner_file(cid, kind, str(hd["learner_name"].value))

            return cb

        hd["save"].on_click(file_op("save"))
        hd["load"].on_click(file_op("load"))
        hd["handover"].on_click(op(lambda e: self.on_handover(cid, str(hd["handover_to"].value))))

        def record_cb(event: Any) -> None:  # plain def: opening/closing a file runs in viser's pool
            if event.client_id is None:
                return  # our own server-side sync
            if event.client_id != self.operator_id:
                _log.info("ignored a record toggle from watching browser %s", event.client_id)
                self._sync_recording()
                return
            self.on_record(cid, bool(event.target.value))

        hd["record"].on_update(record_cb)
        return p

    def _slider_disabled(self, cid: int) -> bool:
        """The k slider moves k only for the operator, and only when k comes from it
        (otherwise it would seem broken). Caller holds ``self._lock``."""
        return not (cid == self._operator and self._settings.k_mode == "slider")

    def _set_operator_locked(self, cid: int) -> None:
        """Give control to browser ``cid`` if it has the operator link (caller holds ``self._lock``)."""
        panel = self._panels.get(cid)
        if panel is None or not panel.may_operate:
            return
        old = self._operator
        if old is not None and old != cid:
            self.mouse.end_drag(old)
        self._operator = cid
        self._apply_roles_locked()
        if old != cid:
            # Who steered is part of the record (a no-op when not recording).
            self.session.record_event("operator_change", client_id=cid, previous=old)

    def _apply_roles_locked(self) -> None:
        """Enable the operator's inputs and drag handle; disable everybody else's."""
        for cid, panel in self._panels.items():
            is_op = cid == self._operator
            hd = panel.handles
            others = tuple(f"browser {i}" for i in sorted(self._heirs_locked(but=cid)))
            for h in panel.inputs:
                h.disabled = not is_op
            hd["k"].disabled = self._slider_disabled(cid)
            if hd["handover_to"].options != (others or ("-",)):
                hd["handover_to"].options = others or ("-",)
            # Nobody to hand over to: say so rather than offer a button that does nothing.
            hd["handover_to"].disabled = hd["handover"].disabled = not (is_op and others)
            hd["handover_hint"].content = (
                "" if others else "*No other page with the operator link is open.*"
            )
            if is_op:
                n = len(self._panels) - 1
                watching = (f" {n} other browser{'s' if n > 1 else ''} watching"
                            + (" (hand over in the Operator folder)." if others else ".") if n else "")
                hd["role"].content = (f"**You are the operator** (browser {cid}). Drag the gripper (the blue disc) "
                                      "to steer it, or move it with I J K L; G closes, H opens, Space starts "
                                      f"a trial with the actor driving.{watching}")
                if panel.grip_handle is None:
                    self._add_handles(panel)
            else:
                if self._operator is not None:
                    who = f"browser {self._operator}"
                elif self._vacated is not None:
                    who = f"nobody for a moment (browser {self._vacated} left; waiting in case it reloads)"
                else:
                    who = "nobody"
                how = (" This page has the operator link: reload it to take over." if panel.may_operate
                       else " This page has the watch-only link.")
                hd["role"].content = f"*Watching* (you are browser {cid}) — the operator is {who}.{how}"
                if panel.grip_handle is not None:
                    panel.dragging = False
                    panel.grip_handle.remove()
                    panel.grip_handle = None
                    self._set_backdrop(panel, False)

    def _add_handles(self, panel: _Panel) -> None:
        """The operator's drag handle on the gripper and, unless orbiting, the backdrop."""
        xz = self._gripper_xz()
        r = self.config.handle_radius
        # A thin disc facing the camera, just in front of the fingers: big enough to hit.
        g = panel.client.scene.add_cylinder(
            "/teleop/handle", radius=r, height=0.004, color=(70, 140, 255), opacity=0.35,
            wxyz=_Y_AXIS, position=(xz[0], self.plane_y - _HANDLE_FRONT, xz[1]), cast_shadow=False,
            receive_shadow=False,
        )
        panel.grip_handle = g
        self._bind_drag(panel, g)
        self._set_backdrop(panel, not self._settings.orbit)

    def _set_backdrop(self, panel: _Panel, on: bool) -> None:
        """A see-through wall behind everything: a left press anywhere drags, so a missed
        press never orbits the view away (viser orbits only on empty space)."""
        if on and panel.backdrop is None:
            panel.backdrop = panel.client.scene.add_box(
                "/teleop/backdrop", dimensions=(20.0, 0.01, 20.0), color=(255, 255, 255), opacity=0.0,
                position=(VIEW_CENTRE[0], self.plane_y + 2.0, VIEW_CENTRE[1]), cast_shadow=False,
                receive_shadow=False,
            )
            self._bind_drag(panel, panel.backdrop)
        elif not on and panel.backdrop is not None:
            panel.backdrop.remove()
            panel.backdrop = None

    def _bind_drag(self, panel: _Panel, node: Any) -> None:
        cid = panel.client.client_id

        @node.on_drag("left")
        async def _(event: Any) -> None:  # async: phases keep their order
            self.on_drag(cid, event.client_id, event.phase, event.end_screen_pos)

    # -- input handlers: they write only the mouse inbox and session settings ---
    def on_drag(self, panel_id: int, client_id: int | None, phase: str, screen_xy: Any) -> None:
        """A drag on the operator's handle or backdrop from browser ``client_id``.

        The target is the pointer projected onto the arm's plane plus the offset
        from the pointer to the gripper at the drag's start, so the gripper does
        not jump to where the press landed.

        Args:
            panel_id: The browser whose handle was dragged.
            client_id: The browser that sent the event.
            phase: ``"start"``, ``"update"`` or ``"end"``.
            screen_xy: The pointer in viser's screen coordinates, [0, 1] x [0, 1].
        """
        with self._lock:
            panel = self._panels.get(panel_id)
            if panel is None or client_id != panel_id or panel_id != self._operator:
                return
            if phase == "end":
                panel.dragging = False
                self.mouse.end_drag(client_id)
                return
            xz = pointer_on_plane(panel.client.camera, screen_xy, self.plane_y)
            if xz is None:
                self.rejected_inputs += 1
                return
            if phase == "start":
                panel.dragging = True
                panel.grab_offset = self._gripper_xz() - xz
                self.mouse.begin_drag(client_id)
            elif not panel.dragging or panel.grab_offset is None:
                return
            # After a trial ended mid-drag the inbox ignores these until the next press.
            self._drag_to(panel, client_id, xz + panel.grab_offset)

    def on_drag_world(self, panel_id: int, client_id: int | None, phase: str, position: Any) -> None:
        """A drag given as world positions (page scripts, the benchmark): as :meth:`on_drag`
        with the target at ``position``'s (x, z)."""
        with self._lock:
            panel = self._panels.get(panel_id)
            if panel is None or client_id != panel_id or panel_id != self._operator:
                return
            if phase == "end":
                panel.dragging = False
                self.mouse.end_drag(client_id)
                return
            xz = self._checked_xz(position)
            if phase == "start":
                panel.dragging = True
                self.mouse.begin_drag(client_id)
            if xz is not None and panel.dragging:
                self._drag_to(panel, client_id, xz)

    def _drag_to(self, panel: _Panel, client_id: int, xz: np.ndarray) -> None:
        x0, x1, z0, z1 = self.workspace
        xz = np.array([min(max(xz[0], x0), x1), min(max(xz[1], z0), z1)])
        panel.last_target = xz
        panel.last_keepalive = panel.last_motion = time.monotonic()
        self.mouse.set_target(xz, client_id=client_id)

    def _checked_xz(self, position: Any) -> np.ndarray | None:
        """(x, z) of a world position if finite, clamped to the workspace; else None (logged)."""
        try:
            p = np.asarray(position, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            p = np.array([np.nan])
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            self.rejected_inputs += 1
            _log.warning("ignored a drag position that is not three finite numbers: %r", position)
            return None
        x0, x1, z0, z1 = self.workspace
        xz = np.array([min(max(p[0], x0), x1), min(max(p[2], z0), z1)])
        if xz[0] != p[0] or xz[1] != p[2]:
            _log.info("drag target (%.3f, %.3f) clamped to the workspace: (%.3f, %.3f)", p[0], p[2], *xz)
        return xz

    def on_k(self, client_id: int, value: Any) -> None:
        """The k slider moved (value in [0, 1]; anything else is clamped or ignored)."""
        v = _finite_float(value)
        if v is None:
            self.rejected_inputs += 1
            _log.warning("ignored a k that is not a finite number: %r", value)
            self._sync_panels(None)  # the box shows the k in force again, not what was typed
            return
        with self._lock:
            learned = self._settings.k_mode != "slider"
        if learned:  # the slider is disabled then; its number box must not move it either
            _log.info("ignored a k slider value %r while k comes from the learned schedule", v)
            self._sync_panels(None)
            return
        if not 0.0 <= v <= 1.0:
            _log.info("k %r clamped to [0, 1]", v)
            v = min(max(v, 0.0), 1.0)
        with self._lock:
            self._settings.k = v
        self.session.set_k(v)
        self._sync_panels(client_id)

    def on_k_mode(self, client_id: int, label: Any) -> None:
        """Choose the slider or the learned schedule."""
        mode = _K_MODES.get(str(label))
        if mode is None:
            self._reject("k mode", label)
            return
        with self._lock:
            self._settings.k_mode = mode
        self.session.set_k_mode(mode)  # type: ignore[arg-type]
        self._sync_panels(client_id)

    def on_slot(self, client_id: int, slot: Any) -> None:
        """The person chose a target slot (hidden from the actor)."""
        if slot not in SLOTS:
            self._reject("slot", slot)
            return
        with self._lock:
            self._settings.slot = str(slot)
        self.session.set_slot(str(slot))
        self.slot_marker.place(str(slot))
        self._sync_panels(client_id)

    def on_when_released(self, client_id: int, label: Any) -> None:
        """Actor drives or hold still when the mouse is released."""
        mode = _RELEASED.get(str(label))
        if mode is None:
            self._reject("when-released mode", label)
            return
        with self._lock:
            self._settings.when_released = mode
        self.session.set_when_released(mode)  # type: ignore[arg-type]
        self._sync_panels(client_id)

    def on_learning(self, client_id: int, on: Any) -> None:
        """Learning on or off."""
        with self._lock:
            self._settings.learning = bool(on)
        self.session.set_learning(bool(on))
        self._sync_panels(client_id)

    def on_exploration(self, client_id: int, on: Any) -> None:
        """Exploration on or off."""
        with self._lock:
            self._settings.exploration = bool(on)
        self.session.set_exploration(bool(on))
        self._sync_panels(client_id)

    def on_grip(self, client_id: int, closed: bool) -> None:
        """Close (G) or open (H) the gripper: a command, so pressing twice never inverts it."""
        self.mouse.set_grip(bool(closed))

    def on_key(self, client_id: int, dx: float, dz: float) -> None:
        """A movement key (or its auto-repeat): move the gripper in direction (dx, dz)."""
        self.mouse.key_move(dx, dz)

    def on_start(self, client_id: int) -> None:
        """Start the waiting trial with the actor driving (until the person acts)."""
        self.session.start_trial()

    def on_min_weight(self, client_id: int, value: Any) -> None:
        """The person's least weight while dragging (1: a drag takes over)."""
        v = _finite_float(value)
        if v is None:
            self._reject("weight", value)
            self._sync_panels(None)
            return
        v = min(max(v, 0.1), 1.0)  # never weighted to nothing
        with self._lock:
            self._settings.min_weight = v
        self.session.set_min_weight(v)
        self._sync_panels(client_id)

    def on_stochastic(self, client_id: int, on: Any) -> None:
        """Footnote 2's draw on or off."""
        with self._lock:
            self._settings.stochastic_k = bool(on)
        self.session.set_stochastic_k(bool(on))
        self._sync_panels(client_id)

    def on_max_time(self, client_id: int, value: Any) -> None:
        """The time limit of the next trials [s]."""
        v = _finite_float(value)
        if v is None:
            self._reject("time limit", value)
            self._sync_panels(None)
            return
        v = min(max(v, 5.0), 600.0)
        with self._lock:
            self._settings.max_time = v
        self.session.set_max_time(v)
        self._sync_panels(client_id)

    def on_orbit(self, client_id: int, on: Any) -> None:
        """Orbit with left drags on empty space (on), or drag the gripper from anywhere (off)."""
        with self._lock:
            self._settings.orbit = bool(on)
            panel = self._panels.get(client_id)
            if panel is not None and panel.grip_handle is not None:
                self._set_backdrop(panel, not bool(on))
        self._sync_panels(client_id)

    def on_new_learner(self, client_id: int) -> None:
        """Start over with a fresh learner (asks first: this throws the taught actor away)."""
        panel = self._panels.get(client_id)
        if panel is None:
            return
        client = panel.client
        with client.gui.add_modal("Start over with a new learner?") as modal:
            client.gui.add_markdown("The actor and critic start fresh and the autonomy earned is lost "
                                    "(save the learner first to keep it).")
            yes = client.gui.add_button("New learner", color="red")
            no = client.gui.add_button("Cancel")

        @yes.on_click
        def _(event: Any) -> None:
            modal.close()
            if event.client_id == self.operator_id:
                self.session.new_learner()
                client.add_notification("New learner", "The actor starts from scratch.", auto_close_seconds=4.0)

        @no.on_click
        def _(event: Any) -> None:
            modal.close()

    def on_reset(self, client_id: int) -> None:
        """Start a new trial."""
        with self.session.lock:
            self.session.reset_trial()

    def on_learner_file(self, client_id: int, kind: str, name: str) -> None:
        """Save or load the learner named ``name`` in the server's learners folder.

        The page names a learner, never a path (``web.files``); a user error
        becomes a notification, not a traceback.
        """
        client = self._panels.get(client_id)
        try:
            if kind == "save":
                file = self.learners.save(self.session, name)
            else:
                file = self.learners.load(self.session, name)
            title, body, colour = f"Learner {'saved' if kind == 'save' else 'loaded'}", file, "green"
        except (TeleopError, OSError, ValueError) as exc:
            _log.warning("learner %s failed: %s", kind, exc)
            title, body, colour = f"Could not {kind} the learner", str(exc), "red"
        if kind == "save":
            text = self._learners_text()
            with self._lock:
                for panel in self._panels.values():
                    panel.handles["learners"].content = text
        if client is not None:
            client.client.add_notification(title, body, auto_close_seconds=5.0, color=colour)

    def _learners_text(self) -> str:
        names = self.learners.names()
        return ("In the learners folder: " + ", ".join(f"`{n[:-4]}`" for n in names)) if names else \
            "*No saved learner yet.*"

    def on_record(self, client_id: int, on: bool) -> None:
        """The record toggle: start recording into the server's folder, or stop.

        Only the two Session methods run here (the recorder's writer thread does
        the writing); the folder (:attr:`record_dir`) is created if missing and
        the server names the file. A failure becomes a notification; every panel
        then shows the real state.

        Args:
            client_id: The operator's browser.
            on: The toggle's new state.
        """
        panel = self._panels.get(client_id)
        note: tuple[str, str, str] | None = None
        with self._rec_lock:
            try:
                if on and recording_path(self.session) is None:
                    d = self.record_dir
                    try:
                        d.mkdir(parents=True, exist_ok=True)
                    except OSError as exc:
                        raise RecordingError(f"cannot create the recording folder: {exc.strerror or exc}") from exc
                    if not d.is_dir():
                        raise RecordingError("the recording folder is not a folder")
                    path = start_recording(self.session, d)
                    self.recording_failure = None
                    note = ("Recording", path.name, "blue")
                elif not on and recording_path(self.session) is not None:
                    path = stop_recording(self.session)
                    note = ("Recording saved", path.name if path is not None else "", "green")
            except (TeleopError, OSError) as exc:
                _log.warning("record toggle (%s) failed: %s", "on" if on else "off", exc)
                note = ("Could not start recording" if on else "Recording failed", str(exc), "red")
        self._sync_recording()
        if note is not None and panel is not None:
            panel.client.add_notification(note[0], note[1], auto_close_seconds=6.0, color=note[2])

    def _watch_recording(self) -> None:
        """Notice within a fraction of a second when the recorder stopped writing (disk full, disk gone)."""
        while not self._stop.wait(0.2):
            try:
                self._check_recording()
            except Exception:  # noqa: BLE001 - the watch must outlive a bug in one check
                self._frame_errors.exception("recording watch", "checking the recording failed")

    def _check_recording(self) -> None:
        """Stop a recording whose writer failed, and say so in every panel and to ``on_recording_failed``."""
        recorder = recording_of(self.session)
        error = None if recorder is None else recorder.recorder.error
        if not error:
            return
        with self._rec_lock:
            if recording_of(self.session) is not recorder:
                return  # stopped meanwhile (the toggle, or the server's end)
            name = recorder.path.name
            try:
                stop_recording(self.session)
            except TeleopError:
                pass  # it says what `error` says: the file holds what was written before
            self.recording_failure = f"{name}: {error}"
        _log.error("the recording %s failed: %s; the session goes on without it", name, error)
        if self.on_recording_failed is not None:
            self.on_recording_failed(self.recording_failure)
        self._sync_recording()
        with self._lock:
            clients = [p.client for p in self._panels.values()]
        for client in clients:
            client.add_notification("Recording failed", f"{self.recording_failure}. The session goes on; the file "
                                    "holds what was written before.", auto_close_seconds=10.0, color="red")

    def _recording_text(self, path: Path | None) -> str:
        if path is not None:
            return f"Recording to `{path.name}`"
        if self.recording_failure is not None:
            return f"**Recording failed:** {self.recording_failure}. Not recording."
        return f"*Not recording.* Files go to the server's folder `{self.record_dir.name or self.record_dir}`."

    def _sync_recording(self) -> None:
        """Show the session's recording state (toggle, file) in every panel."""
        recording = recording_path(self.session)
        with self._lock:
            self._shown_recording = recording
            text = self._recording_text(recording)
            for panel in self._panels.values():
                hd = panel.handles
                hd["record"].value = recording is not None
                hd["record_file"].content = text

    def on_handover(self, client_id: int, label: str) -> None:
        """The operator hands control to ``"browser <id>"``."""
        try:
            target = int(label.rsplit(" ", 1)[-1])
        except ValueError:
            return
        with self._lock:
            if client_id != self._operator or target not in self._heirs_locked(but=client_id):
                return
            panel = self._panels.get(client_id)
            if panel is not None:
                panel.dragging = False
            self._set_operator_locked(target)

    def _reject(self, what: str, value: Any) -> None:
        self.rejected_inputs += 1
        _log.warning("ignored an unknown %s from a browser: %r", what, value)

    def _sync_panels(self, source: int | None) -> None:
        """Show the current settings in every panel.

        The panel an input came from already holds the value (viser stores it
        before the callback runs), so assigning it again sends nothing.
        """
        with self._lock:
            s = self._settings
            for panel in self._panels.values():
                hd = panel.handles
                hd["min_weight"].value = s.min_weight
                hd["stochastic"].value = s.stochastic_k
                hd["max_time"].value = s.max_time
                hd["orbit"].value = s.orbit
                hd["k"].value = s.k
                hd["k"].disabled = self._slider_disabled(panel.client.client_id)
                hd["k_mode"].value = _key_for(_K_MODES, s.k_mode)
                hd["slot"].value = s.slot
                hd["released"].value = _key_for(_RELEASED, s.when_released)
                hd["learning"].value = s.learning
                hd["exploration"].value = s.exploration

    # -- render thread -------------------------------------------------------------
    def _gripper_xz(self) -> np.ndarray:
        with self.session.lock:
            return np.asarray(self.session.task.sim.gripper_xz(), dtype=float).copy()

    def _render_loop(self) -> None:
        """Draw the arm right after every control step; overlays at least ``render_hz``.

        The arm's state only changes inside a step, so drawing on the step's
        event sends each new pose at once instead of up to one render period
        later, and a wake-up without a new step redraws only what a person's
        input can change between steps (the target marker, the handle) and the
        panels when they are due: drawing the unchanged arm again costs CPU
        (and the GIL the control thread needs) for nothing.
        """
        if self.config.server_priority:
            request_realtime(self.config.server_priority)  # it shares the GIL with the control step
        period = 1.0 / self.config.render_hz
        bars_period = 1.0 / self.config.bars_hz
        status_period = 1.0 / self.config.status_hz
        last_bars = last_status = -np.inf
        last_step = -1
        stepped = self.loop.stepped
        while not self._stop.is_set():
            stepped.wait(period)
            stepped.clear()
            if self._stop.is_set():
                break
            now = time.perf_counter()
            step = self.loop.steps
            do_scene = step != last_step
            do_bars = now - last_bars >= bars_period * 0.9
            do_status = now - last_status >= status_period * 0.9
            try:
                self._render_frame(do_bars, do_status, do_scene=do_scene)
            except Exception as exc:  # keep drawing; a broken frame must not freeze the page
                # The next frame fails the same way: one traceback per kind, then a count.
                self._frame_errors.exception(f"render: {type(exc).__name__}", "render frame failed")
            last_step = step
            if do_bars:
                last_bars = now
            if do_status:
                last_status = now

    def _render_frame(self, do_bars: bool, do_status: bool, *, do_scene: bool = True) -> None:
        t0 = time.perf_counter()
        s = self.session
        with s.lock:  # copy only; drawing happens outside the lock
            if do_scene:
                data = s.task.sim.data
                xpos = data.xpos.copy()
                xmat = data.xmat.copy()
                mocap_pos = data.mocap_pos.copy()
                mocap_quat = data.mocap_quat.copy()
            gripper = np.asarray(s.task.sim.gripper_xz(), dtype=float).copy()
            step = self.loop.steps
            forecast = self._forecast_locked() if do_bars else None
        active = bool(self.mouse.active)
        target = self.mouse.target
        with self.server.atomic():
            if do_scene:
                self.scene.update_from_arrays(
                    xpos[None], xmat.reshape(1, -1, 3, 3), mocap_pos[None], mocap_quat[None]
                )
                self.clock_probe.position = (float(step), 0.0, 0.0)
            # The handle moves in the same batch as the arm: it never trails the gripper.
            self._update_handles(gripper)
            if forecast is not None:
                self._draw_bars(*forecast)
            dragged = active and target is not None and self.mouse.dragging
            if dragged:
                self.target_marker.position = (float(target[0]), self.plane_y - _FRONT, float(target[1]))
            self.target_marker.visible = dragged
        if do_status:
            self._update_status(active)
            if recording_path(self.session) != self._shown_recording:  # e.g. stopped by a failed write
                self._sync_recording()
        if do_scene:
            self.render_times.append(time.perf_counter() - t0)
            if len(self.render_times) > 2000:
                del self.render_times[:1000]

    def _forecast_locked(self) -> tuple[np.ndarray, np.ndarray, str | None]:
        """(gripper, predicted path, slot it heads for) of the actor alone; caller holds session.lock."""
        s = self.session
        obs = s.task.observe()
        horizon = max(1, round(self.config.bars_horizon / s.task.sim.config.control_dt))
        path = np.asarray(s.predict_from(obs.s, horizon), dtype=float)
        heading = None
        if obs.held:
            tip = np.asarray(obs.peg_tip, dtype=float)[[0, 2]] - np.asarray(obs.gripper_xz, dtype=float)
            heading = s.task.geometry.heading_slot(path, tip)
        self._heading = heading
        return np.asarray(obs.gripper_xz, dtype=float), path, heading

    def _draw_bars(self, gripper: np.ndarray, path: np.ndarray, heading: str | None) -> None:
        """Bars at equal arc length along the forecast (Figure 4), and an X at its end
        coloured by the slot it heads for (grey: not clear yet)."""
        n = self.MAX_BARS
        y = self.plane_y - _FRONT
        pts = forecast_points(np.vstack([gripper, path]), self.config.bar_spacing, n)
        segs = np.zeros((n + 2, 2, 3))
        end = path[-1] if len(path) and np.all(np.isfinite(path[-1])) else gripper
        if len(pts):
            segs[: len(pts)] = bar_segments(pts, self.config.bar_half_length, y)
        segs[len(pts):n] = [end[0], y, end[1]]  # parked: zero length at the end, out of sight under the X
        r = self.config.bar_half_length * 0.8
        for i, (dx, dz) in enumerate(((1.0, 1.0), (1.0, -1.0))):
            segs[n + i] = [[end[0] - r * dx, y, end[1] - r * dz], [end[0] + r * dx, y, end[1] + r * dz]]
        colours = self._bar_colours
        colours[n:] = _SLOT_COLOURS.get(heading or "", (120, 120, 120))
        self.bars.points = segs
        self.bars.colors = colours

    def _update_handles(self, gripper: np.ndarray) -> None:
        now = time.monotonic()
        live = self.server.get_clients()
        with self._lock:
            for cid, panel in self._panels.items():
                g = panel.grip_handle
                if g is None or cid not in live:  # gone: its disconnect callback is on the way
                    continue
                want = np.array([gripper[0], self.plane_y - _HANDLE_FRONT, gripper[1]])
                if np.all(np.isfinite(want)) and np.max(np.abs(np.asarray(g.position) - want)) > 5e-4:
                    g.position = want
                if panel.dragging:
                    # The person holds the button still: nothing arrives from the
                    # browser, yet the drag is live. Re-send the held target so the
                    # inbox's staleness only catches browsers that are gone.
                    if (
                        panel.last_target is not None
                        and now - panel.last_keepalive > 1.0 / self.config.keepalive_hz
                        and now - panel.last_motion < self.config.hold_limit
                    ):
                        panel.last_keepalive = now
                        self.mouse.set_target(panel.last_target, client_id=cid)

    def _update_status(self, active: bool) -> None:
        st = self.session.status()
        loop = self.loop.stats()
        trial = getattr(st, "trial", "?")
        t = _finite_float(getattr(st, "t", float("nan")))
        k = _finite_float(getattr(st, "k", float("nan")))
        k_learned = _finite_float(getattr(st, "k_learned", float("nan")))
        share = _finite_float(getattr(st, "supervisor_share", float("nan")))
        outcomes = getattr(st, "outcomes", None) or getattr(st, "last_outcomes", ()) or ()
        waiting = bool(getattr(st, "waiting", False))
        with self._lock:
            slot = self._settings.slot
            released = self._settings.when_released
            heading = self._heading
            operator = self._operator
        cap = _finite_float(getattr(st, "max_time", float("nan")))
        # One short line each, so the panel below does not jump as the numbers change.
        if waiting:
            head = f"**Trial {trial}** waits at home · target **{slot}**"
        elif t is not None:
            head = f"**Trial {trial}** · {t:.1f} s" + (f" of {cap:.0f}" if cap is not None else "") + f" · target **{slot}**"
        else:
            head = f"**Trial {trial}**"
        lines = [head, "Driving: " + self.driver_text(active, k, waiting, released, operator)]
        if k_learned is not None:
            lines.append(f"Learned k here: **{k_learned:.2f}** (the actor's earned share at this state)")
        if heading is None:
            lines.append("Actor heads for: — (no peg in hand, or not clear yet)")
        elif heading == slot:
            lines.append(f"Actor heads for: **{heading}** slot, the target")
        else:
            lines.append(f"Actor heads for: **{heading}** slot, **not the target**")
        lines += [
            (f"Supervised: {100 * share:.0f} % of this trial" if share is not None else "Supervised: —")
            + " · outcomes: " + (", ".join(str(o) for o in reversed(list(outcomes)[-3:])) or "—"),
            f"Real time: {100 * loop.overrun_fraction:.1f} % late or missed ({loop.missed_periods} of {loop.periods})",
        ]
        if getattr(st, "awaiting_release", False):
            lines.insert(1, "**Peg in the slot:** open the gripper [H] to finish the trial")
        if loop.error:
            lines.append(f"**Control loop stopped:** {loop.error}")
        self.status_md.content = "  \n".join(lines)
        curve = list(getattr(self.session, "learning_curve", []) or [])
        if len(curve) != self._curve_len:
            self._curve_len = len(curve)
            arr = np.asarray(curve, dtype=float).reshape(-1, 2)
            self.curve.data = (arr[:, 0], arr[:, 1])
            self.curve.visible = len(arr) > 0
            self._curve_hint.visible = len(arr) == 0

    def driver_text(self, active: bool, k: float | None, waiting: bool, released: str,
                    operator: int | None) -> str:
        """Who drives now and with what weight, for the status line."""
        if operator is None:
            return "**nobody**: no operator is connected, the arm stands still"
        if waiting:
            return "**waiting for you**: drag the gripper, press I J K L or G, or Start [Space] to let the actor go"
        if active:
            k = 0.0 if k is None else k
            if self.mouse.dragging or self.mouse.keys:
                if k <= 0.0:
                    return f"**you**, your weight **100 %** (k = {k:.2f})"
                return f"**you and the actor**: your weight **{100 * (1 - k):.0f} %** (k = {k:.2f})"
            return "**you**: grip command (k = 0)"
        if released == "actor":
            return "**the actor** alone (k = 1)"
        return "**nobody**: the arm holds still"


def _key_for(table: dict[str, str], value: str) -> str:
    for k, v in table.items():
        if v == value:
            return k
    return next(iter(table))


_LOOPBACK = ("127.0.0.1", "localhost", "::1")


def serve(
    *,
    host: str = "127.0.0.1",
    port: int = 8080,
    slot: str = "upper",
    load_learner: str | Path | None = None,
    seed: int = 0,
    web_config: WebConfig | None = None,
    record: str | Path | None = None,
    learners: str | Path | None = None,
    token: str | None = None,
    no_token: bool = False,
    allow_hosts: tuple[str, ...] = (),
    max_clients: int | None = None,
    until: Callable[[], bool] | None = None,
    out: Callable[[str], None] = print,
    max_time: float = DEFAULT_MAX_TIME,
) -> int:
    """Serve the teleoperation app until Ctrl-C (or ``until()`` turns true).

    Args:
        host: Interface to bind; anything but loopback prints a warning.
        port: TCP port (0 = any free port).
        slot: Initial target slot.
        load_learner: Optional ``.npz`` learner to start from.
        seed: Master seed of the session.
        web_config: Drawing settings (host and port are taken from the arguments).
        record: Directory to record the session into from the start (created if
            missing; one ``session-YYYYmmdd-HHMMSS.mcap``); also the record
            toggle's directory. None: not recording until the toggle is turned on,
            which records into :data:`DEFAULT_RECORD_DIR`.
        learners: The folder the page saves learners into and loads them from
            (``web.files.DEFAULT_LEARNER_DIR`` when None).
        token: The operator link's token (``--token``); a random one when None.
            The watch link's token is derived from it (``web.security.Tokens``).
        no_token: Serve without tokens, every page may steer (loopback only).
        allow_hosts: Host names besides ``localhost`` to answer to (a reverse proxy's).
        max_clients: Browsers connected at once at most (``WebConfig.max_clients`` when None).
        until: Polled twice a second; True stops the server (tests, benchmarks).
        out: Where the URL and status lines go.
        max_time: A trial's time limit [s] (the panel changes it for later trials).

    Returns:
        Exit status 0. Apart from closing a running recording (so the file gets
        its footer) nothing is saved on the way out, so an interrupt leaves no
        half-written file behind.

    Raises:
        ConfigError: Bad slot, port, token, learner file or learners folder.
        RecordingError: ``record`` cannot be created or written.
    """
    from dataclasses import replace

    if load_learner is not None and not Path(load_learner).is_file():
        raise ConfigError(f"--load-learner: no such file {str(load_learner)!r}")
    if no_token and token is not None:
        raise ConfigError("--token and --no-token exclude each other")
    tokens = (security.Tokens.disabled() if no_token
              else security.Tokens.from_operator(token) if token is not None else security.Tokens.generate())
    limits = {} if max_clients is None else {"max_clients": max_clients}
    cfg = replace(web_config or WebConfig(), host=host, port=port, allow_hosts=tuple(allow_hosts), **limits)
    # Before anything starts: --no-token off loopback, a bad --allow-host.
    security.AccessPolicy(tokens=tokens, bind_host=host, allow_hosts=cfg.allow_hosts, max_clients=cfg.max_clients)
    learner_dir = Path(learners if learners is not None else DEFAULT_LEARNER_DIR).expanduser()
    if learner_dir.exists() and not learner_dir.is_dir():
        raise ConfigError(f"--learners: {str(learner_dir)!r} is a file; give a folder")
    session, mouse = make_session(slot, seed=seed, load_learner=load_learner, max_time=max_time)
    if record is not None:
        # Before the server starts: a bad directory is one error line, no server.
        rec_dir = Path(record).expanduser()
        if rec_dir.exists() and not rec_dir.is_dir():
            raise RecordingError(f"--record: {str(record)!r} is a file; give a directory")
        try:
            rec_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise RecordingError(f"--record: cannot create the directory {str(record)!r} "
                                 f"({exc.strerror or exc})") from exc
        try:
            path = start_recording(session, rec_dir)
        except TeleopError as exc:
            raise RecordingError(f"--record: cannot record into {str(record)!r}: {exc}") from exc
        out(f"teleop: recording to {path}")
    try:
        check_host(host, port)
        rec_shown = str(record) if record is not None else DEFAULT_RECORD_DIR
        if host not in _LOOPBACK:
            out(f"warning: serving on {host!r}: anyone who can reach this machine and has the operator link can "
                f"steer the arm, save and load learners in {str(learner_dir)!r} and start and stop recordings in "
                f"{rec_shown!r}; the token in the link is all that stops them, and plain http shows it to anyone "
                "on the way: put a TLS proxy in front (docs/remote.md)")
        if not tokens.enabled:
            out("warning: --no-token: any page or program on this machine that finds the port can steer the arm, "
                "save and load learners and record")
        app = TeleopApp(session, mouse, cfg, record_dir=record, learner_dir=learner_dir, tokens=tokens)
    except BaseException:
        stop_recording(session)
        raise
    app.on_recording_failed = lambda why: out(
        f"teleop: the recording failed: {why}; the session goes on without it (turn Record on for a new file)")
    previous = stop_on_signals()
    try:
        app.start()
        note_port_taken(port, app.port, out)
        if app.watch_url is not None:
            out(f"teleop: watch-only link (sees the arm, steers nothing): {app.watch_url}")
            out(f"teleop: open {app.url} in a browser to operate; keep this link secret (Ctrl-C stops)")
        else:
            out(f"teleop: open {app.url} in a browser (Ctrl-C stops)")
        while until is None or not until():
            time.sleep(0.5)
            err = app.stats().error
            if err:
                out(f"teleop: the control loop stopped: {err}")
                break
    except KeyboardInterrupt:
        pass
    finally:
        ignore_signals()  # a second Ctrl-C must not cut the recording's footer off
        try:
            st = app.stats()
            app.stop()  # the control loop ends first: the file ends after a whole step
            try:
                saved = stop_recording(session)
                if saved is not None:
                    out(f"teleop: recording saved to {saved}")
            except TeleopError as exc:
                out(f"teleop: the recording failed: {exc}")
            out(
                f"teleop: stopped after {st.steps} control steps; {st.overruns} finished late; "
                f"{st.missed_periods} of {st.periods} control periods ({100 * st.overrun_fraction:.2f} %) "
                "were late or missed (the status panel's count)"
            )
        finally:
            restore_signals(previous)
    return 0


_SIGNALS = ("SIGINT", "SIGTERM")


def stop_on_signals() -> dict[int, Any]:
    """Ctrl-C and SIGTERM both end :func:`serve` through its ``KeyboardInterrupt`` path.

    SIGINT is re-armed explicitly because a process started in the background
    of a non-interactive shell inherits it ignored.

    Returns:
        The handlers replaced, for :func:`restore_signals` (empty off the main thread).
    """
    import signal

    if threading.current_thread() is not threading.main_thread():
        return {}

    def _interrupt(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    previous: dict[int, Any] = {}
    for name in _SIGNALS:
        num = getattr(signal, name)
        previous[num] = signal.signal(num, _interrupt)
    return previous


def ignore_signals() -> None:
    """Ignore Ctrl-C and SIGTERM while :func:`serve` shuts down (main thread only)."""
    import signal

    if threading.current_thread() is threading.main_thread():
        for name in _SIGNALS:
            signal.signal(getattr(signal, name), signal.SIG_IGN)


def restore_signals(previous: dict[int, Any]) -> None:
    """Put back the handlers :func:`stop_on_signals` replaced."""
    import signal

    for num, handler in previous.items():
        signal.signal(num, handler if handler is not None else signal.SIG_DFL)

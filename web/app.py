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
import threading
from contextlib import nullcontext
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

import mujoco
import numpy as np
from mjviser import ViserMujocoScene

from teleop.errors import ConfigError
from teleop.supervisors.mouse import BROWSER_MAX_TIME, person_session
from teleop.tasks.peg import SLOTS
from web import security
from web.files import DEFAULT_LEARNER_DIR, LearnerFolder
from web.oncelog import OncePerKind
from web.inputs import InputsMixin
from web.panels import Panel, PanelsMixin
from web.render import RenderMixin
from web.address import check_host
from web.runner import LoopStats, RealTimeLoop, realtime_threads, request_priority
from web.scene import SlotMarker, _find_named, drawing_model, frame_camera, slot_positions

if TYPE_CHECKING:
    from teleop.session import Session

__all__ = ["DEFAULT_RECORD_DIR", "SLOTS", "TeleopApp", "WebConfig", "make_session"]

_log = logging.getLogger(__name__)


DEFAULT_MAX_TIME = BROWSER_MAX_TIME
"""A browser trial's time limit [s]: a person needs longer than the scripted supervisor's 30 s."""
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
    it over at once. The drag is released at once either way. The default leaves a
    reload on a busy machine time to come back (docs/benchmarks.md)."""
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
    """SCHED_RR priority (1..99) asked for the control thread alone, 0 for none: it
    keeps browsers on the same machine from delaying the steps (docs/benchmarks.md).
    The thread sleeps most of each period, and Linux caps real-time threads at
    95 % of a core, so a runaway step cannot freeze the machine."""
    server_priority: int = 5
    """SCHED_RR priority (1..99, below ``realtime_priority``) for the server's other
    threads (viser's event loop and pool, the render thread), 0 for none. They share
    the GIL with the control thread: one preempted by a browser while holding it
    stalls the control step (see ``web.runner.realtime_threads``). Together they use
    about a tenth of a core."""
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


class TeleopApp(PanelsMixin, InputsMixin, RenderMixin):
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
        session: Session,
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
        self._panels: dict[int, Panel] = {}
        self._operator: int | None = None
        self._vacated: int | None = None
        """The operator that left, while its role waits for a reload (``WebConfig.operator_grace``)."""
        self._orbit = False
        """Left drags on empty space orbit the view (a view preference, not a session setting)."""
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
    @property
    def settings(self) -> Any:
        """The session's settings as the panels show them: the app keeps no copy of its own
        (``Session.settings``, with the slot and time limit in force filled in)."""
        st = self.session.settings
        slot = st.slot if st.slot not in (None, "random") else self.session.task.target
        limit = st.max_time if st.max_time is not None else float(self.session.task.config.max_time)
        return replace(st, slot=slot, max_time=limit)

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
        self.slot_marker.place(self.settings.slot)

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

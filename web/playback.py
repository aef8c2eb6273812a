"""Browser playback of a recorded session: ``teleop replay FILE --serve``.

The scene is drawn with mjviser (``ViserMujocoScene``) from the recorded qpos
(``mj_forward`` after setting it), with a timeline: play, pause, speed, and a
slider to scrub to any control step; the recorded k, supervisor action and
trial, the bars the person saw (rebuilt from the learner snapshot in the
recording, :func:`teleop.replay.recorded_bars`) and the events (trial starts
and ends with their outcomes, k changes, operator changes) as they happened.

Timeline position i shows the world at the *start* of control step i: the
state the person looked at when step i was decided, together with that step's
k, aS and bars. The recording holds the state after every step; the state at
the start of a trial is its recorded post-reset state.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from pathlib import Path
from typing import Any, Callable

import mujoco
import numpy as np
import viser
from mjviser import ViserMujocoScene

from teleop.errors import ConfigError
from teleop.replay import RecordedSession, load, recorded_bars
from teleop.sim import load_model
from teleop.paths import scene_path
from web import security
from web.address import check_host, note_port_taken
from web.scene import SlotMarker, bar_segments, frame_camera, slot_positions
from web.serving import restore_signals, stop_on_signals

__all__ = ["PlaybackApp", "SPEEDS", "serve"]

_log = logging.getLogger(__name__)

SPEEDS: dict[str, float] = {"0.25x": 0.25, "0.5x": 0.5, "1x": 1.0, "2x": 2.0, "4x": 4.0, "8x": 8.0}
"""Playback speeds offered, label -> factor of real time."""

_FRONT = 0.07
"""Bars sit this far in front of the arm's plane, towards the camera, as in the live app [m]."""


class PlaybackApp:
    """A viser server that plays one recording back.

    Args:
        recording: The recording, laid out by :func:`teleop.replay.load`.
        model_path: The scene it was recorded with; None for the built-in one.
        host: Interface to bind.
        port: TCP port (0 = any free one; see :attr:`port`).
        env_map: Draw the environment map (off in tests: software WebGL is slow).
        shadows: Cast shadows.
        render_hz: Frames per second while playing.
    """

    def __init__(self, recording: RecordedSession, *, model_path: str | Path | None = None,
                 host: str = "127.0.0.1", port: int = 8080, env_map: bool = True, shadows: bool = True,
                 render_hz: float = 30.0, tokens: security.Tokens | None = None) -> None:
        if not recording.steps:
            raise ConfigError(f"{str(recording.recording.path)!r} holds no control steps to play back")
        self.rs = recording
        self.model = load_model(model_path if model_path is not None else scene_path())
        self.data = mujoco.MjData(self.model)
        self.n = len(recording.steps)
        self.dt = recording.control_dt
        self.render_hz = float(render_hz)
        self._start_qpos = self._start_states()
        self.bars, self.bars_valid = recorded_bars(recording)
        self._lock = threading.RLock()
        self._index = 0
        self._playing = False
        self._speed = 1.0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.renders = 0
        """Frames drawn so far (for tests and the status line)."""

        check_host(host, port)
        # A link with a token, as for teleop serve: the page drives the shared timeline.
        self.tokens = tokens if tokens is not None else security.Tokens.generate()
        self.guard = security.Guard(security.AccessPolicy(tokens=self.tokens, bind_host=host))
        self._host = host
        self.server = security.start_server(self.guard, host=host, port=port)
        self.server.gui.configure_theme(control_width="medium", show_share_button=False, brand_color=(40, 90, 170))
        self.server.gui.set_panel_label("teleop replay")
        self.scene = ViserMujocoScene(self.server, self.model, num_envs=1)
        self.scene.camera_tracking_enabled = False
        if not env_map:
            self.server.scene.configure_environment_map(None)
        self.server.scene.configure_default_lights(True, cast_shadow=shadows)
        self._plane_y = self._gripper_plane_y()
        self._set_camera()
        h = self.bars.shape[1]
        self.bars_handle = self.server.scene.add_line_segments(
            "/playback/bars", points=bar_segments(np.zeros((h, 2)), 0.012, self._plane_y - _FRONT),
            colors=(255, 110, 0), thickness=0.006, visible=False,
        )
        # The slot the person had chosen at each step (never shown to the actor), as the live UI marks it.
        self.slot_marker = SlotMarker(self.server.scene, "/playback/slot_marker",
                                      slot_positions(self.model, self.data), self._plane_y)
        self._build_gui()
        self.show(0)

    # -- data ------------------------------------------------------------------------
    def _start_states(self) -> np.ndarray:
        """qpos at the start of every step, (n, nq)."""
        m = self.model
        nq = m.nq
        out = np.full((self.n, nq), np.nan)
        scratch = mujoco.MjData(m)
        spec = mujoco.mjtState.mjSTATE_INTEGRATION

        def qpos_of(state: Any) -> np.ndarray:
            mujoco.mj_setState(m, scratch, np.asarray(state, dtype=np.float64), spec)
            return scratch.qpos.copy()

        prev = qpos_of(self.rs.initial_state)
        for i, st in enumerate(self.rs.steps):
            if st.reset and st.trial in self.rs.trial_starts:
                prev = qpos_of(self.rs.trial_starts[st.trial]["state"])
            out[i] = prev
            if st.qpos is not None and st.qpos.shape == (nq,):
                prev = st.qpos
        return out

    def _gripper_plane_y(self) -> float:
        i = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, "gripper")
        self.data.qpos[:] = self._start_qpos[0]
        mujoco.mj_forward(self.model, self.data)
        return float(self.data.site_xpos[i][1]) if i >= 0 else 0.0

    def _set_camera(self) -> None:
        frame_camera(self.server, self._plane_y)  # as the live UI frames it

    # -- GUI ---------------------------------------------------------------------------
    def _build_gui(self) -> None:
        gui = self.server.gui
        rec = self.rs.recording
        gui.add_markdown(f"**{rec.path.name}** · {self.n} steps · {self.n * self.dt:.1f} s"
                         + (" · *cut off*" if rec.truncated else ""))
        with gui.add_folder("Timeline"):
            self.play_button = gui.add_button("Play", icon=viser.Icon.PLAYER_PLAY)
            self.pause_button = gui.add_button("Pause", icon=viser.Icon.PLAYER_PAUSE)
            self.speed = gui.add_dropdown("Speed", tuple(SPEEDS), initial_value="1x")
            # Numbered from 1, as the status's "Step i / n" (``index`` counts from 0).
            self.slider = gui.add_slider("Step", min=1, max=max(self.n, 2), step=1, initial_value=1)
            self.prev_trial = gui.add_button("Previous trial")
            self.next_trial = gui.add_button("Next trial")
        self.status_md = gui.add_markdown("")
        self.events_md = gui.add_markdown("")

        self.play_button.on_click(lambda _: self.play())
        self.pause_button.on_click(lambda _: self.pause())
        self.prev_trial.on_click(lambda _: self.jump_trial(-1))
        self.next_trial.on_click(lambda _: self.jump_trial(+1))

        @self.speed.on_update
        def _(event: Any) -> None:
            self.set_speed(SPEEDS.get(str(self.speed.value), 1.0))

        @self.slider.on_update
        def _(event: Any) -> None:
            if event.client_id is None:
                return  # set by the playback itself
            self.show(int(self.slider.value) - 1)

    # -- control (any thread) -------------------------------------------------------------
    @property
    def port(self) -> int:
        return int(self.server.get_port())

    @property
    def url(self) -> str:
        """The link to the playback (it carries the token)."""
        return _url(self)

    @property
    def index(self) -> int:
        """The timeline position shown (control step index within the recording)."""
        with self._lock:
            return self._index

    @property
    def playing(self) -> bool:
        with self._lock:
            return self._playing

    def play(self) -> None:
        with self._lock:
            if self._index >= self.n - 1:
                self._index = 0  # play again from the start
            self._playing = True
            self._show_status()

    def pause(self) -> None:
        with self._lock:
            self._playing = False
            self._show_status()

    def set_speed(self, factor: float) -> None:
        if not (math.isfinite(factor) and factor > 0):
            raise ConfigError(f"playback speed must be a positive factor, got {factor!r}")
        with self._lock:
            self._speed = float(factor)
            self._show_status()

    def _show_status(self) -> None:
        """Redraw the status line (playing or paused, the speed) at the current step; under the lock."""
        self.status_md.content = self._status(self.rs.steps[self._index], self._index)

    def jump_trial(self, direction: int) -> None:
        """Go to the start of the previous (-1) or next (+1) trial."""
        starts = [i for i, st in enumerate(self.rs.steps) if st.reset or i == 0]
        with self._lock:
            i = self._index
        if direction > 0:
            target = next((s for s in starts if s > i), self.n - 1)
        else:
            target = max((s for s in starts if s < i), default=0)
        self.show(target)

    def show(self, index: int) -> None:
        """Draw timeline position ``index`` (clamped to the recording)."""
        index = min(max(int(index), 0), self.n - 1)
        with self._lock:
            self._index = index
            st = self.rs.steps[index]
            self.data.qpos[:] = self._start_qpos[index]
            mujoco.mj_forward(self.model, self.data)
            with self.server.atomic():
                self.scene.update_from_mjdata(self.data)
                if index < self.bars_valid:
                    self.bars_handle.points = bar_segments(self.bars[index], 0.012, self._plane_y - _FRONT)
                    self.bars_handle.visible = True
                else:
                    self.bars_handle.visible = False
                self.slot_marker.place(st.slot)
            if int(self.slider.value) != index + 1:
                self.slider.value = index + 1
            self._show_status()
            self.events_md.content = self._events(st.t)
            self.renders += 1

    def _trial_t0(self, trial: int, index: int) -> float:
        """Session time at which ``trial`` began: its start event; for a trial already
        under way when recording began, its end's time less its duration; else the
        time of its first recorded step (before ``index``)."""
        start = self.rs.trial_starts.get(trial)
        if start is not None:
            return float(start["t"])
        end = self.rs.trial_ends.get(trial)
        if end is not None and end.get("time_s") is not None:
            return float(end["t"]) - float(end["time_s"])
        first = next((i for i in range(index, -1, -1) if self.rs.steps[i].trial != trial), -1) + 1
        return float(self.rs.steps[first].t)

    def _status(self, st: Any, index: int) -> str:
        trial_t = st.t - self._trial_t0(st.trial, index)
        a_s = "inactive" if st.a_super is None else "[" + ", ".join(f"{v:+.3f}" for v in st.a_super) + "]"
        end = self.rs.trial_ends.get(st.trial)
        outcome = f" · ended: **{end['outcome']}** after {end['time_s']:.2f} s" if end else ""
        bars = "" if index < self.bars_valid else " · bars: not available"
        return "  \n".join([
            f"**Step {index + 1} / {self.n}** · session t = {st.t:.2f} s · {'playing' if self._playing else 'paused'}"
            f" ({self._speed:g}x)",
            f"**Trial {st.trial}** · {trial_t:.2f} s in · target **{st.slot}**{outcome}",
            f"k = **{st.k:.3f}** · supervisor {a_s}{bars}",
        ])

    def _events(self, t: float) -> str:
        shown = []
        for e in self.rs.events:
            if e["t"] > t + 1e-9:
                break
            kind = e["kind"]
            if kind == "trial_start":
                shown.append(f"{e['t']:.2f} s · trial {e['trial']} starts ({e.get('slot')})")
            elif kind == "trial_end":
                shown.append(f"{e['t']:.2f} s · trial {e['trial']} ends: **{e['outcome']}**")
            elif kind == "k_change":
                shown.append(f"{e['t']:.2f} s · k: {e.get('mode')} (slider {e.get('slider')})")
            elif kind == "settings":
                shown.append(f"{e['t']:.2f} s · settings: k {e.get('k_mode')} (slider {e.get('k')}), "
                             f"learning {'on' if e.get('learning') else 'off'}, released: {e.get('when_released')}")
            elif kind == "operator_change":
                who = e.get("client_id")
                shown.append(f"{e['t']:.2f} s · operator: " + ("none (the operator's page left)" if who is None
                                                                else f"browser {who}"))
            elif kind == "note":
                shown.append(f"{e['t']:.2f} s · {e.get('text', 'note')}"
                             + (f": {e['setting']} = {e.get('value')}" if "setting" in e and "value" in e else ""))
        return "**Events**  \n" + ("  \n".join(shown[-8:]) if shown else "—")

    # -- threads ---------------------------------------------------------------------------
    def start(self) -> None:
        """Start the playback thread (the server is already serving)."""
        self._thread = threading.Thread(target=self._run, name="teleop-playback", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
        self.server.stop()

    def _run(self) -> None:
        period = 1.0 / self.render_hz
        position = float(self._index)
        last = time.perf_counter()
        while not self._stop.is_set():
            now = time.perf_counter()
            elapsed, last = now - last, now
            with self._lock:
                playing, speed, index = self._playing, self._speed, self._index
            if playing:
                if int(position) != index:
                    position = float(index)  # scrubbed meanwhile
                position += elapsed * speed / self.dt
                target = min(int(position), self.n - 1)
                try:
                    if target != index:
                        self.show(target)
                    if target >= self.n - 1:
                        self.pause()
                        self.show(target)
                except Exception:  # keep playing; a broken frame must not stop the thread
                    _log.exception("playback frame failed")
            else:
                position = float(index)
            self._stop.wait(period)


def _url(app: PlaybackApp) -> str:
    shown = "127.0.0.1" if app._host in ("", "0.0.0.0", "::") else f"[{app._host}]" if ":" in app._host else app._host
    return f"http://{shown}:{app.port}{app.tokens.path('operator')}"


def serve(path: str | Path, *, model_path: str | Path | None = None, host: str = "127.0.0.1", port: int = 8080,
          until: Callable[[], bool] | None = None, out: Callable[[str], None] = print) -> int:
    """Play a recording back in the browser until Ctrl-C (or ``until()``).

    Raises:
        RecordingError: Not a recording, damaged, incompatible or another model.
    """
    rs = load(path, model_path)
    app = PlaybackApp(rs, model_path=model_path, host=host, port=port)
    previous = stop_on_signals()  # SIGTERM too, as for teleop serve
    try:
        app.start()
        note_port_taken(port, app.port, out)
        if rs.recording.truncated:
            out(f"teleop: {rs.recording.path} was cut off (a crash or a partial copy): playing what it recovered")
        out(f"teleop: replaying {rs.recording.path} ({app.n} steps) at {app.url} (Ctrl-C stops)")
        while until is None or not until():
            time.sleep(0.5)
    except KeyboardInterrupt:
        out("teleop: stopped")
    finally:
        app.stop()
        restore_signals(previous)
    return 0

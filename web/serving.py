"""``teleop serve``: check the address, build the app, print the links, stop cleanly on signals."""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import replace
from pathlib import Path
from typing import Any, Callable


from teleop.errors import ConfigError, RecordingError, TeleopError
from teleop.recording.session import start_recording, stop_recording
from web import security
from web.files import DEFAULT_LEARNER_DIR
from web.address import LOOPBACK, check_host, note_port_taken
from web.app import DEFAULT_MAX_TIME, DEFAULT_RECORD_DIR, TeleopApp, WebConfig, make_session

__all__ = ["ignore_signals", "restore_signals", "serve", "stop_on_signals"]

_log = logging.getLogger("web.app")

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
        if host not in LOOPBACK:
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

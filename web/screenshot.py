"""A screenshot of the running teleoperation UI (``python -m web.screenshot docs/ui.png``).

Starts the app on a free loopback port with an actor taught by a dozen scripted
trials into the upper slot, opens it in headless chromium, lets the actor carry
the peg (Start), then takes over with a drag on the gripper's handle, so the
person driving, the actor's forecast bars and the slot it heads for are all on
show, and saves the page.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

__all__ = ["main", "take_screenshot", "taught_learner"]


def taught_learner(path: Path, trials: int = 12, slot: str = "upper", seed: int = 0) -> Path:
    """Save a learner taught by ``trials`` fully supervised scripted trials (k = 0)."""
    from teleop.session import SessionConfig
    from teleop.supervisors import ScriptedSupervisor
    from teleop.tasks.peg import peg_session

    session = peg_session(SessionConfig(slot=slot, k=0.0, seed=seed), visual=False)
    session.set_supervisor(ScriptedSupervisor(session.task.geometry, session.task.sim.config))
    for _ in range(trials):
        session.run_trial()
    session.save_learner(path)
    return path


def take_screenshot(path: str | Path, *, width: int = 1280, height: int = 800, env_map: bool = True,
                    shadows: bool = True, factory: str = "web.app:make_session",
                    load_learner: str | None = None) -> Path:
    """Save a PNG of the UI with the actor carrying the peg and the operator taking over.

    Args:
        path: Output PNG.
        width: Viewport width [px].
        height: Viewport height [px].
        env_map: Draw with the environment map.
        shadows: Draw shadows.
        factory: ``module:function`` returning ``(session, mouse)``.
        load_learner: A saved learner; None teaches one (:func:`taught_learner`).
    """
    from playwright.sync_api import sync_playwright

    from web.app import TeleopApp, WebConfig
    from web.bench_web import _READY_JS, _factory, _press_handle
    from web.browser import launch

    session, mouse = _factory(factory)()
    with tempfile.TemporaryDirectory() as tmp:
        session.load_learner(load_learner or taught_learner(Path(tmp) / "learner.npz"))
    session.set_learning(False)  # the picture shows the taught actor, unchanged by the drag
    app = TeleopApp(session, mouse, WebConfig(port=0, env_map=env_map, shadows=shadows))
    app.start()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        with sync_playwright() as pw:
            browser = launch(pw, nice=10)  # as if on another machine: the server keeps its CPU
            page = browser.new_page(viewport={"width": width, "height": height})
            page.goto(app.url)
            page.wait_for_function(_READY_JS, timeout=60_000)
            deadline = time.monotonic() + 20
            while app.operator_id is None and time.monotonic() < deadline:
                time.sleep(0.05)
            page.wait_for_function(
                "() => !!window.__viserMutable.nodeRefFromName['/teleop/handle']", timeout=20_000
            )
            time.sleep(6.0)  # the environment map fades in
            # The software-WebGL warning is for us, not for the picture.
            page.evaluate(
                "() => document.querySelectorAll('.mantine-Notification-closeButton')"
                ".forEach(b => { const n = b.closest('[class*=Notification-root]') || b.parentElement;"
                " n.style.display = 'none'; })"
            )
            app.on_start(app.operator_id)  # the actor picks up the peg and carries it
            deadline = time.monotonic() + 40
            while time.monotonic() < deadline:
                with session.lock:
                    obs = session.task.observe()
                if obs.held and obs.gripper_xz[0] > 0.38:
                    break
                time.sleep(0.02)
            # The arm holds there (a slow software-rendered page must not miss the moment),
            # and the person takes over.
            app.on_when_released(app.operator_id, "hold still")
            time.sleep(1.0)
            uv = _press_handle(page)
            for i in range(1, 4):  # a small drag: the actor's plan from here stays in view
                page.mouse.move(uv[0] + 2 * i, uv[1] + 1 * i)
                page.wait_for_timeout(40)
            page.wait_for_timeout(1200)
            page.screenshot(path=str(out))
            page.mouse.up()
            browser.close()
    finally:
        app.stop()
    return out


def main(argv: list[str] | None = None) -> int:
    """Command line: ``python -m web.screenshot OUT.png [--width W --height H]``."""
    p = argparse.ArgumentParser(prog="python -m web.screenshot", description=__doc__.splitlines()[0])
    p.add_argument("out", nargs="?", default="docs/ui.png")
    p.add_argument("--width", type=int, default=1280)
    p.add_argument("--height", type=int, default=800)
    p.add_argument("--no-env-map", action="store_true")
    p.add_argument("--load-learner", default=None, help="a saved learner (default: one taught by 12 scripted trials)")
    p.add_argument("--factory", default="web.app:make_session", help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    path = take_screenshot(a.out, width=a.width, height=a.height, env_map=not a.no_env_map, factory=a.factory,
                           load_learner=a.load_learner)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

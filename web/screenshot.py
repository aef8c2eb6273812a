"""A screenshot of the running teleoperation UI (``python -m web.screenshot docs/ui.png``).

Starts the app on a free loopback port, opens it in headless chromium, holds a
drag on the gripper's handle for a moment (so the supervisor, target marker and bars are
all on show), and saves the page.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

__all__ = ["main", "take_screenshot"]


def take_screenshot(path: str | Path, *, width: int = 1280, height: int = 800, env_map: bool = True,
                    shadows: bool = True, factory: str = "web.app:make_session",
                    load_learner: str | None = None) -> Path:
    """Save a PNG of the UI with an operator mid-drag.

    Args:
        path: Output PNG.
        width: Viewport width [px].
        height: Viewport height [px].
        env_map: Draw with the environment map.
        shadows: Draw shadows.
        factory: ``module:function`` returning ``(session, mouse)``.
        load_learner: Optional ``.npz`` learner, so the bars show a trained actor.
    """
    from playwright.sync_api import sync_playwright

    from web.app import TeleopApp, WebConfig
    from web.bench_web import _READY_JS, _factory, _press_handle
    from web.browser import launch

    session, mouse = _factory(factory)()
    if load_learner:
        session.load_learner(load_learner)
    # The arm holds at home until the drag, so the bars show the actor's plan from
    # there. Learning is off: at k = 0 a drag that barely moves would teach the actor
    # to stand still within a second (Eq. 1), and the bars would collapse.
    session.set_when_released("hold")
    session.set_learning(False)
    app = TeleopApp(session, mouse, WebConfig(port=0, env_map=env_map, shadows=shadows))
    app.start()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        with sync_playwright() as pw:
            browser = launch(pw, nice=10)  # as if on another machine: the server keeps its CPU
            page = browser.new_page(viewport={"width": width, "height": height})
            page.goto(f"http://127.0.0.1:{app.port}/")
            page.wait_for_function(_READY_JS, timeout=60_000)
            deadline = time.monotonic() + 20
            while app.operator_id is None and time.monotonic() < deadline:
                time.sleep(0.05)
            page.wait_for_function(
                "() => !!window.__viserMutable.nodeRefFromName['/teleop/handle']", timeout=20_000
            )
            time.sleep(2.0)
            # The software-WebGL warning is for us, not for the picture.
            page.evaluate(
                "() => document.querySelectorAll('.mantine-Notification-closeButton')"
                ".forEach(b => { const n = b.closest('[class*=Notification-root]') || b.parentElement;"
                " n.style.display = 'none'; })"
            )
            time.sleep(0.5)
            uv = _press_handle(page)
            for i in range(1, 6):  # a small drag: the arm stays near home, where the actor has a plan
                page.mouse.move(uv[0] + 2 * i, uv[1] + 1 * i)
                page.wait_for_timeout(40)
            page.wait_for_timeout(1000)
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
    p.add_argument("--load-learner", default=None, help="a saved learner, so the bars show a trained actor")
    p.add_argument("--factory", default="web.app:make_session", help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    path = take_screenshot(a.out, width=a.width, height=a.height, env_map=not a.no_env_map, factory=a.factory,
                           load_learner=a.load_learner)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

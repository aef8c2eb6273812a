"""Headless Chromium for the benchmarks, the screenshot script and the tests.

Debian's ``chromium`` driven by playwright with ``executable_path``: no browser
download. The flags keep it from reaching out to the network (a closed machine
refuses those connections) and run it without a GPU (WebGL by SwiftShader).
"""

from __future__ import annotations

import shutil

__all__ = ["CHROMIUM_ARGS", "OFFLINE_ARGS", "RENDER_ARGS", "chromium_path", "launch"]

OFFLINE_ARGS: tuple[str, ...] = (
    "--no-sandbox",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
)
"""Flags that keep Chromium from reaching out to the network."""
RENDER_ARGS: tuple[str, ...] = ("--disable-gpu",)
"""Flags for drawing without a GPU."""
CHROMIUM_ARGS: tuple[str, ...] = OFFLINE_ARGS + RENDER_ARGS
"""Command-line flags for a headless, offline, GPU-less Chromium."""


def chromium_path() -> str:
    """The Chromium executable: ``chromium`` on PATH, else Debian's ``/usr/bin/chromium``."""
    return shutil.which("chromium") or "/usr/bin/chromium"


def launch(playwright):
    """Launch headless Chromium with :data:`CHROMIUM_ARGS` from a started playwright."""
    return playwright.chromium.launch(executable_path=chromium_path(), headless=True, args=list(CHROMIUM_ARGS))

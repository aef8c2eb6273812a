"""Headless Chromium for the benchmarks, the screenshot script and the tests.

Debian's ``chromium`` driven by playwright with ``executable_path``: no browser
download. The flags keep it from reaching out to the network (a closed machine
refuses those connections) and run it without a GPU (WebGL by SwiftShader).
"""

from __future__ import annotations

import atexit
import os
import shlex
import shutil
import tempfile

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
RENDER_ARGS: tuple[str, ...] = ("--use-angle=swiftshader", "--enable-unsafe-swiftshader")
"""Flags for drawing without a GPU: WebGL and compositing by SwiftShader in the GPU process.

``--disable-gpu`` also draws WebGL in SwiftShader but composites in software, so
every frame is read back into the page's main thread, which then holds pointer
events: a mouse move reached the gizmo's handler 71 ms after it was sent (p50),
against 30 ms with these flags (``teleop bench web`` measures it end to end).
"""
CHROMIUM_ARGS: tuple[str, ...] = OFFLINE_ARGS + RENDER_ARGS
"""Command-line flags for a headless, offline, GPU-less Chromium."""


def chromium_path() -> str:
    """The Chromium executable: ``chromium`` on PATH, else Debian's ``/usr/bin/chromium``."""
    return shutil.which("chromium") or "/usr/bin/chromium"


def _niced_executable(nice: int) -> str:
    """A wrapper script that starts Chromium at ``nice`` and keeps it there.

    Chromium, when it may (as root), gives its browser and GPU processes nice
    -8 and its renderers 0 or +5 whatever it was started at; without the
    privilege to lower nice values (CAP_SYS_NICE) it stays at ``nice`` or
    above, which is what ``setpriv`` takes away here.
    """
    folder = tempfile.mkdtemp(prefix="teleop-chromium-")
    atexit.register(shutil.rmtree, folder, True)
    path = os.path.join(folder, "chromium")
    drop = ""
    if os.geteuid() == 0 and shutil.which("setpriv"):
        drop = "setpriv --inh-caps=-sys_nice --bounding-set=-sys_nice -- "
    with open(path, "w") as f:
        f.write(f'#!/bin/sh\nexec {drop}nice -n {int(nice)} {shlex.quote(chromium_path())} "$@"\n')
    os.chmod(path, 0o755)
    return path


def launch(playwright, args: tuple[str, ...] | None = None, *, nice: int | None = None):
    """Launch headless Chromium from a started playwright.

    Args:
        playwright: A started ``sync_playwright()``.
        args: Command-line flags; :data:`CHROMIUM_ARGS` when None.
        nice: Run every Chromium process at this nice value added to ours, and
            keep it from raising its own priority (None: Chromium's own choice).
    """
    exe = chromium_path() if nice is None else _niced_executable(nice)
    return playwright.chromium.launch(executable_path=exe, headless=True,
                                      args=list(CHROMIUM_ARGS if args is None else args))

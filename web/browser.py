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

__all__ = ["CHROMIUM_ARGS", "LLVMPIPE_ARGS", "OFFLINE_ARGS", "RENDER_ARGS", "chromium_path", "fastest_render_args",
           "launch", "webgl_renderer"]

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

Not ``--disable-gpu``: it composites in software, reading every frame back into
the page's main thread, which then holds pointer events (docs/benchmarks.md).
"""
CHROMIUM_ARGS: tuple[str, ...] = OFFLINE_ARGS + RENDER_ARGS
"""Command-line flags for a headless, offline, GPU-less Chromium."""
LLVMPIPE_ARGS: tuple[str, ...] = ("--use-gl=angle", "--use-angle=gl-egl", "--ozone-platform=headless",
                                  "--ignore-gpu-blocklist")
"""Flags for WebGL by Mesa's llvmpipe (OpenGL ES through EGL without a display) instead of SwiftShader.

Where Mesa is installed (Debian's ``libgl1-mesa-dri`` and ``libegl1``), llvmpipe
draws the app's scene in about half SwiftShader's time on the same two cores, so
the page shows a new pose sooner: nearer to what a browser with a GPU does. Without
Mesa, Chromium starts with no WebGL at all; :func:`fastest_render_args` checks.
"""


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


_RENDERER_JS = """() => { const gl = document.createElement('canvas').getContext('webgl2');
  if (!gl) return null; const e = gl.getExtension('WEBGL_debug_renderer_info');
  return e ? gl.getParameter(e.UNMASKED_RENDERER_WEBGL) : gl.getParameter(gl.RENDERER); }"""


def webgl_renderer(page) -> str | None:
    """The WebGL 2 renderer a page gets (e.g. ``ANGLE (..., llvmpipe ...)``), or None without WebGL."""
    return page.evaluate(_RENDERER_JS)


def fastest_render_args(playwright) -> tuple[tuple[str, ...], str]:
    """The fastest software WebGL this machine offers: (Chromium flags, renderer name).

    Mesa's llvmpipe if a Chromium started with :data:`LLVMPIPE_ARGS` gets it,
    else SwiftShader (:data:`CHROMIUM_ARGS`).
    """
    args = OFFLINE_ARGS + LLVMPIPE_ARGS
    try:
        browser = launch(playwright, args)
        try:
            renderer = webgl_renderer(browser.new_page())
        finally:
            browser.close()
    except Exception:  # noqa: BLE001 - any failure to start means: not this renderer
        renderer = None
    if renderer and "llvmpipe" in renderer:
        return args, renderer
    return CHROMIUM_ARGS, "SwiftShader"

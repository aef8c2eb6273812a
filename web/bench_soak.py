"""``teleop bench soak``: a long ``teleop serve --record`` with two browsers, then 100 reconnects.

The server runs as it would for a person (``teleop serve --record DIR`` in a
child process, its default drawing settings), with an operator page and a
watcher page in headless Chromium (``web.browser``; at nice +10, they share the
machine with the server). Nobody drags: the actor drives, so trials run to
their time limit and the learner and the recording keep working. After a
warm-up, the run samples every few seconds the server's resident size, its
count of late or missed control periods (the status panel's), the trial and the
recording's size. Then a raw client (``web.wsclient``, the watch link) connects
and leaves 100 times. Every figure is a difference or ratio against its own
baseline from the same run: RSS against the end of the warm-up, the late share
of the last part against the warm-up's, bytes per trial of the last trials
against the first ones, RSS after the cycles against before them and against
the start.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from web.browser import launch
from web.wsclient import open_raw

__all__ = ["SoakResult", "bench_soak"]

_VIEWPORT = {"width": 640, "height": 480}
_BROWSER_NICE = 10
_LATE = re.compile(r"Real time: [\d.]+ % late or missed \((\d+) of (\d+)\)")
_TRIAL = re.compile(r"Trial (\d+)")


@dataclass
class SoakResult:
    """What the soak measured (every list is one entry per sample)."""

    minutes: float
    warmup_s: float
    t: list[float] = field(default_factory=list)
    """Seconds since the end of the warm-up [s]."""
    rss_mb: list[float] = field(default_factory=list)
    """The server's resident set size [MB]."""
    late: list[int] = field(default_factory=list)
    periods: list[int] = field(default_factory=list)
    trial: list[int] = field(default_factory=list)
    file_bytes: list[int] = field(default_factory=list)
    rss_start_mb: float = float("nan")
    """Right after the two pages connected."""
    rss_warm_mb: float = float("nan")
    """At the end of the warm-up: the baseline of the run's growth."""
    rss_before_cycles_mb: float = float("nan")
    rss_after_cycles_mb: float = float("nan")
    cycles: int = 0
    cycle_s: float = float("nan")
    """Mean time of one connect/disconnect cycle [s]."""
    final_line: str = ""


def _rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def _status(page) -> tuple[int, int, int] | None:
    """(late periods, periods, trial) from the operator page's status panel."""
    text = page.inner_text("body")
    late, trial = _LATE.search(text), _TRIAL.search(text)
    if late is None or trial is None:
        return None
    return int(late.group(1)), int(late.group(2)), int(trial.group(1))


def _per_trial(trials: list[int], sizes: list[int]) -> list[float]:
    """Bytes the recording grew by in each whole trial seen (from the first sample in a trial to the next)."""
    first_at: dict[int, int] = {}
    for n, size in zip(trials, sizes):
        first_at.setdefault(n, size)
    ns = sorted(first_at)
    return [float(first_at[b] - first_at[a]) for a, b in zip(ns, ns[1:]) if b == a + 1]


def bench_soak(minutes: float = 30.0, cycles: int = 100, sample_s: float = 10.0) -> SoakResult:
    """Run the soak and return its figures (see the module docstring)."""
    from playwright.sync_api import sync_playwright

    work = Path(tempfile.mkdtemp(prefix="teleop-soak-"))
    rec_dir = work / "recordings"
    proc = subprocess.Popen(
        [sys.executable, "-m", "teleop.cli", "serve", "--port", "0", "--record", str(rec_dir),
         "--learners", str(work / "learners")],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, cwd=work,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    result = SoakResult(minutes=minutes, warmup_s=min(60.0, 0.2 * 60.0 * minutes))
    try:
        assert proc.stdout is not None
        op_url = watch_url = None
        for line in proc.stdout:
            if "watch-only link" in line:
                watch_url = line.split()[-1]
            if "teleop: open http" in line:
                op_url = line.split()[2]
                break
        if op_url is None or watch_url is None:
            raise RuntimeError("teleop serve did not print its links")
        recording = next(rec_dir.iterdir())
        with sync_playwright() as pw:
            browser = launch(pw, nice=_BROWSER_NICE)
            pages = []
            for url in (op_url, watch_url):
                page = browser.new_context(viewport=_VIEWPORT).new_page()
                page.set_default_timeout(60_000)
                page.goto(url)
                page.wait_for_function("() => document.body && document.body.innerText.includes('Trial')",
                                       timeout=120_000)
                pages.append(page)
            operator = pages[0]
            result.rss_start_mb = _rss_mb(proc.pid)
            print(f"  pages connected; warming up for {result.warmup_s:.0f} s", flush=True)
            time.sleep(result.warmup_s)
            result.rss_warm_mb = _rss_mb(proc.pid)
            t0 = time.monotonic()
            end = t0 + 60.0 * minutes
            while time.monotonic() < end:
                st = _status(operator)
                if st is not None:
                    result.t.append(time.monotonic() - t0)
                    result.rss_mb.append(_rss_mb(proc.pid))
                    result.late.append(st[0])
                    result.periods.append(st[1])
                    result.trial.append(st[2])
                    result.file_bytes.append(recording.stat().st_size)
                time.sleep(min(sample_s, max(0.0, end - time.monotonic())))
            for page in pages:
                page.context.close()
            browser.close()
        time.sleep(3.0)  # the server frees what the pages used
        result.rss_before_cycles_mb = _rss_mb(proc.pid)
        ws = watch_url.replace("http://", "ws://")
        c0 = time.monotonic()
        for _ in range(cycles):
            client = open_raw(ws)
            deadline = time.monotonic() + 10.0
            while client.frames < 3 and time.monotonic() < deadline:  # the scene, the panel: connected
                time.sleep(0.01)
            client.close()
        result.cycles = cycles
        result.cycle_s = (time.monotonic() - c0) / cycles
        time.sleep(3.0)  # the trim after the last disconnect
        result.rss_after_cycles_mb = _rss_mb(proc.pid)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                out, _ = proc.communicate(timeout=60)
            except subprocess.TimeoutExpired:
                proc.kill()
                out, _ = proc.communicate()
            result.final_line = next((ln for ln in out.splitlines() if "stopped after" in ln), "")
    return result


def print_soak(r: SoakResult) -> None:
    """The figures, each against its own baseline from the same run."""
    print(f"teleop bench soak: {r.minutes:g} min of teleop serve --record with an operator and a watcher page, "
          f"after {r.warmup_s:.0f} s of warm-up; then {r.cycles} connect/disconnect cycles")
    if not r.t:
        print("  no samples (the status panel never showed)")
        return
    growth = r.rss_mb[-1] - r.rss_warm_mb
    peak = max(r.rss_mb) - r.rss_warm_mb
    print(f"  RSS: {r.rss_warm_mb:.0f} MB after the warm-up; {growth:+.1f} MB at the end of the run "
          f"(peak {peak:+.1f} MB)   aim: under +2 MB")
    n = len(r.t)
    q = max(1, n // 4)
    warm_late = r.late[0] / max(1, r.periods[0])
    last_late = (r.late[-1] - r.late[-q - 1]) / max(1, r.periods[-1] - r.periods[-q - 1]) if n > q else float("nan")
    whole = (r.late[-1] - r.late[0]) / max(1, r.periods[-1] - r.periods[0])
    ratio = last_late / warm_late if warm_late > 0 else float("nan")
    print(f"  late or missed control periods: warm-up {100 * warm_late:.2f} %, whole run {100 * whole:.2f} %, "
          f"last quarter {100 * last_late:.2f} % (ratio to the warm-up {ratio:.2f}x)")
    per = _per_trial(r.trial, r.file_bytes)
    if len(per) >= 2:
        k = max(1, len(per) // 3)
        first, last = sum(per[:k]) / k, sum(per[-k:]) / k
        print(f"  recording: {len(per)} whole trials, {first / 1e3:.0f} kB per trial in the first {k}, "
              f"{last / 1e3:.0f} kB in the last {k} (ratio {last / first:.2f}x); {r.file_bytes[-1] / 1e6:.1f} MB in all")
    else:
        print(f"  recording: {r.file_bytes[-1] / 1e6:.1f} MB; too few whole trials for a per-trial figure")
    print(f"  {r.cycles} connect/disconnect cycles ({1000 * r.cycle_s:.0f} ms each): RSS "
          f"{r.rss_before_cycles_mb:.0f} -> {r.rss_after_cycles_mb:.0f} MB "
          f"({r.rss_after_cycles_mb - r.rss_before_cycles_mb:+.1f} MB); "
          f"{r.rss_after_cycles_mb - r.rss_start_mb:+.1f} MB against the start   aim: within 10 MB of the start")
    if r.final_line:
        print(f"  server: {r.final_line.removeprefix('teleop: ')}")


def cli_main(minutes: float | None = None) -> int:
    """``teleop bench soak [--minutes M]``."""
    r = bench_soak(minutes=30.0 if minutes is None else minutes)
    print_soak(r)
    return 0

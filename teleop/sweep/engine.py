"""Runs a sweep's cells as Ray tasks, keeps what finished, and resumes.

Ray core, not Ray Tune (docs/scaling.md says why): a cell is one task that runs one
``teleop`` command into a temporary folder on whichever node it lands and returns
the files the command wrote; the driver puts them in ``DIR/cells/ID/`` as one set,
``results.json`` last. A cell is done when its results.json is there, so
``--resume`` skips exactly the cells that finished, and a task whose worker died
(Ray runs it again, up to ``max_retries`` times) leaves nothing behind.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

from teleop.errors import ConfigError
from teleop.paths import write_files
from teleop.sweep.spec import Cell, SweepSpec

__all__ = ["SweepConfig", "SweepReport", "run_sweep", "done_cells"]

Execute = Callable[[Sequence[str]], int]
"""Runs one command line (after ``teleop``) and returns its exit status: ``teleop.cli.main``."""


@dataclass(frozen=True)
class SweepConfig:
    """One ``teleop sweep``."""

    spec: SweepSpec
    out: Path
    address: str = "local"
    """``local`` (Ray embedded, shut down at the end), ``auto`` or ``HOST:PORT`` (a running cluster)."""
    workers: int | None = None
    """Cells at once (None: every CPU of this machine, or of the cluster)."""
    resume: bool = False
    max_retries: int = 3
    """Times Ray runs a cell again whose worker process died."""
    progress: bool = True


@dataclass
class SweepReport:
    """What a sweep did."""

    cells: int
    skipped: int = 0
    """Done before this sweep started (``--resume``)."""
    computed: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)
    """Cell -> why (its command's exit status and last line, or Ray's error)."""
    attempts: dict[str, int] = field(default_factory=dict)
    """Cell -> worker processes it started on (more than 1: retried)."""
    workers: int = 0
    ray_start_s: float = 0.0
    """ray.init until the first task answered (0 when Ray was already running)."""
    wall_s: float = 0.0
    """From the first cell submitted to the last one written."""
    interrupted: bool = False


def cell_dir(out: Path, cell: Cell) -> Path:
    return out / "cells" / cell.id


def done_cells(out: Path, spec: SweepSpec) -> list[Cell]:
    """The cells whose results.json is written (whole: it is put in place by a rename)."""
    return [c for c in spec.cells if (cell_dir(out, c) / "results.json").is_file()]


def _check_out(cfg: SweepConfig) -> None:
    """Refuses a folder holding another sweep, or this one without ``--resume``."""
    plan = cfg.out / "sweep.json"
    if not plan.is_file():
        if cfg.out.is_dir() and (cfg.out / "cells").exists():
            raise ConfigError(f"--out {str(cfg.out)!r} holds cells but no sweep.json; give another --out")
        return
    try:
        old = json.loads(plan.read_text())["spec"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ConfigError(f"--out {str(cfg.out)!r}: unreadable sweep.json ({exc}); give another --out") from None
    if not cfg.resume:
        raise ConfigError(f"--out {str(cfg.out)!r} holds a sweep already: --resume continues it, "
                          "or give another --out")
    new = json.loads(json.dumps(cfg.spec.as_dict()))  # as JSON would read it back
    if old != new:
        what = "experiment" if old.get("experiment") != new["experiment"] else (
            "flags" if old.get("flags") != new["flags"] else "grid")
        raise ConfigError(f"--resume: {str(cfg.out)!r} holds a different sweep (its {what} differ from "
                          f"{cfg.spec.source}'s); give another --out")


def _connect(cfg: SweepConfig) -> tuple[bool, int, float]:
    """Starts or joins Ray; returns (whether we must shut it down, workers, start-up seconds)."""
    import logging

    import ray

    t0 = time.perf_counter()
    if ray.is_initialized():  # a caller's Ray (tests, a notebook): used as it is, left running
        cpus = int(ray.cluster_resources().get("CPU", 1))
        return False, cfg.workers or max(cpus, 1), 0.0
    kwargs: dict[str, Any] = dict(include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING,
                                  configure_logging=True)
    if cfg.address == "local":
        workers = cfg.workers or os.cpu_count() or 1
        ray.init(num_cpus=workers, **kwargs)
    else:
        _check_reachable(cfg.address)
        try:
            ray.init(address=cfg.address, **kwargs)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            raise ConfigError(f"--address {cfg.address}: cannot join a Ray cluster there: "
                              f"{str(exc).splitlines()[0] if str(exc) else type(exc).__name__}") from None
        cpus = int(ray.cluster_resources().get("CPU", 0))
        if cpus < 1:
            ray.shutdown()
            raise ConfigError(f"--address {cfg.address}: the cluster has no CPUs to run cells on")
        workers = cfg.workers or cpus
    _ray_objects()
    ray.get(_ping.remote())  # the first worker process is up: the rest of start-up is Ray's, not ours
    return True, workers, time.perf_counter() - t0


def _check_reachable(address: str, timeout: float = 5.0) -> None:
    """A ConfigError unless something listens at HOST:PORT: Ray itself would wait for minutes."""
    import socket

    if address == "auto" or address.startswith("ray://"):
        return
    host, _, port = address.rpartition(":")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout):
            pass
    except (OSError, ValueError) as exc:
        raise ConfigError(f"--address {address}: no Ray head answers there ({exc.strerror or exc}); start one "
                          f"with ray start --head --port {port}") from None


def _remote(fn=None, **options):
    import ray

    return ray.remote(**options)(fn) if fn is not None else ray.remote(**options)


def _ping_fn() -> int:
    return os.getpid()


class _Board:
    """A small actor the cells report to: which worker process runs a cell, and its trials."""

    def __init__(self) -> None:
        self.cells: dict[str, dict[str, Any]] = {}

    def started(self, cell: str, pid: int, node: str) -> None:
        old = self.cells.get(cell, {})
        self.cells[cell] = {"pid": pid, "node": node, "done": 0, "total": 0, "attempts": old.get("attempts", 0) + 1}

    def progress(self, cell: str, pid: int, done: int, total: int) -> None:
        entry = self.cells.get(cell)
        if entry is not None and entry["pid"] == pid:  # not a late word from a killed attempt
            entry["done"], entry["total"] = max(entry["done"], done), total

    def state(self) -> dict[str, dict[str, Any]]:
        return self.cells


def _run_cell(execute: Execute, argv: Sequence[str], cell: str, board: Any, cwd: str) -> dict[str, Any]:
    """A Ray task: runs one cell's command into a temporary folder and returns what it wrote.

    It runs in the driver's folder ``cwd`` where that exists (this machine), so that a
    relative path in the spec means what it means on the command line."""
    import contextlib
    import io
    import socket
    import tempfile

    from teleop import progress

    pid = os.getpid()
    board.started.remote(cell, pid, socket.gethostname())
    last = [0.0]

    def listener(done: int, total: int) -> None:
        now = time.monotonic()
        if done >= total or now - last[0] > 0.2:  # a remote call per trial would be a lot for short trials
            last[0] = now
            board.progress.remote(cell, pid, done, total)

    log = io.StringIO()
    home = os.getcwd()
    with tempfile.TemporaryDirectory(prefix="teleop-cell-") as tmp:
        t0 = time.perf_counter()
        try:
            if os.path.isdir(cwd):
                os.chdir(cwd)
            with progress.listening(listener), contextlib.redirect_stdout(log), contextlib.redirect_stderr(log):
                code = execute([*argv, "--out", tmp])
        finally:
            os.chdir(home)
        wall = time.perf_counter() - t0
        files = {}
        for name in sorted(os.listdir(tmp)):
            path = os.path.join(tmp, name)
            if os.path.isfile(path) and not name.startswith("."):
                with open(path, "rb") as f:
                    files[name] = f.read()
    return {"code": int(code), "files": files, "log": log.getvalue(), "wall_s": wall, "pid": pid}


_ping = None
_task = None
_board_cls = None


def _ray_objects():
    """The remote functions and actor class, made once Ray is imported."""
    global _ping, _task, _board_cls
    if _task is None:
        _ping = _remote(_ping_fn, num_cpus=1)
        _board_cls = _remote(_Board, num_cpus=0)
        _task = _remote(_run_cell, num_cpus=1)
    return _task, _board_cls


def _write_cell(cfg: SweepConfig, cell: Cell, answer: dict[str, Any], attempts: int) -> None:
    """A finished cell's files, its log and timing, as one set; results.json last."""
    folder = cell_dir(cfg.out, cell)
    logs = cfg.out / "logs"
    meta = {"cell": cell.id, "argv": list(cell.argv), "exit_status": answer["code"], "wall_s": answer["wall_s"],
            "attempts": attempts}
    writers: dict[Path, Callable[[Path], None]] = {
        logs / f"{cell.id}.txt": lambda p: p.write_text(answer["log"]),
        logs / f"{cell.id}.json": lambda p: p.write_text(json.dumps(meta, indent=1) + "\n"),
    }
    files = answer["files"]
    for name in sorted(files, key=lambda n: n == "results.json"):
        writers[folder / name] = lambda p, data=files[name]: p.write_bytes(data)
    write_files(writers)


def _failure(answer: dict[str, Any]) -> str:
    lines = [ln for ln in answer["log"].replace("\r", "\n").splitlines() if ln.strip()]
    return f"exit status {answer['code']}" + (f": {lines[-1].strip()}" if lines else "")


def run_sweep(cfg: SweepConfig, execute: Execute, *, metric: Callable[[Cell, Path], float | None] | None = None,
              metric_name: str = "", on_update: Callable[[dict[str, Any]], None] | None = None) -> SweepReport:
    """Runs every cell not yet done; writes DIR/sweep.json first, the cells as they finish.

    Args:
        execute: Runs one command line (``teleop.cli.main``); it runs in the Ray workers.
        metric: A finished cell's final metric (lower is better), for the running best.
        on_update: Called in the driver with the board's state (cell -> pid, trials, attempts)
            every time it is polled (about twice a second); tests kill a worker from here.

    Ctrl-C cancels the running cells (their workers are killed), keeps every finished
    one, shuts Ray down if it started it, and raises KeyboardInterrupt.
    """
    from tqdm import tqdm

    _check_out(cfg)
    spec = cfg.spec
    finished = {c.id for c in done_cells(cfg.out, spec)}
    report = SweepReport(cells=len(spec.cells), skipped=len(finished))

    def write_plan() -> None:  # once Ray is up: a sweep that never started leaves no folder
        write_files({cfg.out / "sweep.json": lambda p: p.write_text(json.dumps(
            {"spec": spec.as_dict(), "source": spec.source}, indent=1) + "\n")})

    todo = [c for c in spec.cells if c.id not in finished]
    best: tuple[float, str] | None = None
    if metric is not None:
        for c in spec.cells:
            if c.id in finished:
                value = metric(c, cell_dir(cfg.out, c))
                if value is not None and math.isfinite(value) and (best is None or value < best[0]):
                    best = (value, c.id)
    if not todo:
        write_plan()
        return report
    import ray

    owned = False
    bar = None
    inflight: dict[Any, Cell] = {}
    try:
        owned, workers, report.ray_start_s = _connect(cfg)
        report.workers = workers
        write_plan()
        task, board_cls = _ray_objects()
        board = board_cls.remote()
        task = task.options(max_retries=cfg.max_retries, retry_exceptions=False)
        bar = tqdm(total=len(spec.cells), initial=len(finished), unit="cell", desc="sweep", file=sys.stderr,
                   disable=not cfg.progress, dynamic_ncols=True, leave=True)
        queue = list(todo)
        t0 = time.perf_counter()
        while queue or inflight:
            while queue and len(inflight) < workers:
                cell = queue.pop(0)
                inflight[task.remote(execute, cell.argv, cell.id, board, os.getcwd())] = cell
            ready, _ = ray.wait(list(inflight), num_returns=1, timeout=0.5)
            state = ray.get(board.state.remote())
            for ref in ready:
                cell = inflight.pop(ref)
                attempts = state.get(cell.id, {}).get("attempts", 1)
                report.attempts[cell.id] = attempts
                try:
                    answer = ray.get(ref)
                except ray.exceptions.RayError as exc:  # its worker died more than max_retries times
                    report.failed[cell.id] = f"{type(exc).__name__} after {attempts} attempts"
                    bar.update(1)
                    continue
                if "results.json" not in answer["files"]:
                    report.failed[cell.id] = _failure(answer)
                    _write_cell(cfg, cell, {**answer, "files": {}}, attempts)  # its log, for the reason
                else:
                    _write_cell(cfg, cell, answer, attempts)
                    report.computed.append(cell.id)
                    if answer["code"] != 0:
                        report.failed[cell.id] = _failure(answer) + " (results.json written)"
                    value = metric(cell, cell_dir(cfg.out, cell)) if metric is not None else None
                    if value is not None and math.isfinite(value) and (best is None or value < best[0]):
                        best = (value, cell.id)
                bar.update(1)
            running = [state[c.id] for c in inflight.values() if c.id in state]
            text = (f"running {len(inflight)}, trials {sum(s['done'] for s in running)}/"
                    f"{sum(s['total'] for s in running)}")
            if best is not None:
                text += f" | best {metric_name} {best[0]:.4g} ({best[1]})"
            if report.failed:
                text += f" | failed {len(report.failed)}"
            bar.set_postfix_str(text, refresh=True)
            if on_update is not None:
                on_update(state)
        report.wall_s = time.perf_counter() - t0
    except KeyboardInterrupt:
        report.interrupted = True
        for ref in inflight:
            try:
                ray.cancel(ref, force=True)
            except Exception:  # noqa: BLE001 - already finished or gone: nothing to cancel
                pass
        raise
    finally:
        if bar is not None:
            bar.close()
        if owned:
            ray.shutdown()
    return report

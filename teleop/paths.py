"""Where the package's data lives, whether installed editable or from a wheel; writing results."""

from __future__ import annotations

import os
import signal
import threading
from pathlib import Path
from typing import Callable, Mapping

__all__ = ["models_dir", "scene_path", "write_together"]


def models_dir() -> Path:
    """The folder holding the MJCF models (``scene.xml``, ``arm.xml``, ``board.xml``)."""
    here = Path(__file__).resolve().parent
    packaged = here / "models"  # wheels carry models/ inside the package
    if (packaged / "scene.xml").is_file():
        return packaged
    return here.parent / "models"  # editable install: the repository's models/


def scene_path() -> Path:
    """The built-in scene, ``models/scene.xml``."""
    return models_dir() / "scene.xml"


def write_together(folder: Path, writers: Mapping[str, Callable[[Path], None]]) -> None:
    """Write a command's result files into ``folder`` (created if missing) as one set.

    Each writer writes its file to a temporary path in ``folder``; only when all have
    succeeded are they renamed into place, with Ctrl-C held back meanwhile. A crash
    or an interrupt leaves the previous set (or none), never new results next to an
    old figure, and never a half-written file.

    Args:
        folder: The output directory.
        writers: File name -> function writing that file to the path it is given.
    """
    folder.mkdir(parents=True, exist_ok=True)
    temps: dict[str, Path] = {}
    try:
        for name, write in writers.items():
            tmp = folder / f".{name}.tmp{os.getpid()}{Path(name).suffix}"
            temps[name] = tmp
            write(tmp)
            with open(tmp, "rb+") as f:
                os.fsync(f.fileno())
        main = threading.current_thread() is threading.main_thread()
        old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM}) if main else None
        try:
            for name, tmp in temps.items():
                os.replace(tmp, folder / name)
            temps.clear()
        finally:
            if old is not None:
                signal.pthread_sigmask(signal.SIG_SETMASK, old)
    finally:
        for tmp in temps.values():
            tmp.unlink(missing_ok=True)

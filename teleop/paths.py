"""Where the package's data lives, whether installed editable or from a wheel; reading
the files a user names without hanging on them; writing results whole or not at all."""

from __future__ import annotations

import contextlib
import fcntl
import os
import signal
import stat
import threading
from pathlib import Path
from typing import BinaryIO, Callable, Iterator, Mapping

from teleop.errors import TeleopError

__all__ = ["file_kind", "models_dir", "open_regular", "read_regular", "scene_path", "signals_deferred",
           "write_files", "write_together"]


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


# ====================================================================== reading


def file_kind(mode: int) -> str:
    """What a ``st_mode`` is, in words: "a regular file", "a directory", "a FIFO (named pipe)", ..."""
    for test, name in ((stat.S_ISREG, "a regular file"), (stat.S_ISDIR, "a directory"),
                       (stat.S_ISFIFO, "a FIFO (named pipe)"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a regular file"


def open_regular(path: str | Path, what: str, error: type[TeleopError]) -> BinaryIO:
    """Open ``path`` for reading if it is a regular file, never blocking on it.

    A FIFO, a device, a socket or ``/proc/self/fd/0`` (a pipe or a terminal) is
    refused before it is opened for real: reading one can block forever or never
    end (``/dev/zero``). The file is opened with ``O_NONBLOCK``, so even one that
    turns into a FIFO between the check and the open cannot block, and checked
    again on the descriptor itself.

    Args:
        path: The file a user named.
        what: What it should be, for messages ("recording", "learner file").
        error: The exception raised (one line naming ``path``, its kind and what is allowed).

    Returns:
        The open file (binary, buffered, blocking reads: a regular file never blocks).
    """
    name = str(path)
    try:
        mode = os.stat(path).st_mode
        if not stat.S_ISREG(mode):
            raise error(_not_regular(what, name, mode))
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_NOCTTY | os.O_CLOEXEC)
    except OSError as exc:
        raise error(f"cannot read {what} {name!r}: {exc.strerror or exc}") from None
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):  # replaced between the stat and the open
            raise error(_not_regular(what, name, mode))
        fcntl.fcntl(fd, fcntl.F_SETFL, fcntl.fcntl(fd, fcntl.F_GETFL) & ~os.O_NONBLOCK)
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def _not_regular(what: str, name: str, mode: int) -> str:
    return f"cannot read {what} {name!r}: it is {file_kind(mode)}; only a regular file is read"


def read_regular(path: str | Path, what: str, error: type[TeleopError], limit: int,
                 check_head: Callable[[bytes], None] | None = None, head_size: int = 8) -> bytes:
    """The content of a regular file (:func:`open_regular`) of at most ``limit`` bytes.

    ``check_head`` (if given) sees the first ``head_size`` bytes, and the size is
    checked, before the rest is read: a file of the wrong kind or size costs one
    small read, whatever its size.

    Raises:
        error: Not a regular file, unreadable, larger than ``limit``, or refused by ``check_head``.
    """
    name = str(path)
    with open_regular(path, what, error) as f:
        try:
            head = f.read(head_size)
            if check_head is not None:
                check_head(head)
            size = os.fstat(f.fileno()).st_size
            if size > limit:
                raise error(f"{what} {name!r} is {size} bytes; teleop reads at most {limit} ({_mib(limit)})")
            rest = f.read(limit + 1 - len(head))  # a file that grew since fstat stops at the limit
        except OSError as exc:
            raise error(f"cannot read {what} {name!r}: {exc.strerror or exc}") from None
    if len(head) + len(rest) > limit:
        raise error(f"{what} {name!r} grew past {limit} bytes ({_mib(limit)}) while it was read")
    return head + rest


def _mib(n: int) -> str:
    return f"{n / (1 << 30):g} GiB" if n >= 1 << 30 else f"{n / (1 << 20):g} MiB"


# ====================================================================== writing


@contextlib.contextmanager
def signals_deferred() -> Iterator[None]:
    """Hold SIGINT and SIGTERM back for the duration of the block, then deliver them.

    Python runs signal handlers in the main thread only, so replacing the
    handlers there defers a signal whichever thread the OS hands it to (a mask on
    the main thread alone does not: another thread takes the signal and the main
    thread still runs the handler). A signal that came meanwhile is raised again
    as the block ends: Ctrl-C is a KeyboardInterrupt then, SIGTERM ends the
    process as it would have. Outside the main thread this does nothing (signals
    are the main thread's business there).
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    held = (signal.SIGINT, signal.SIGTERM)
    old = {s: signal.signal(s, lambda signum, _frame: caught.append(signum)) for s in held}
    try:
        yield
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)
        if caught:
            signal.raise_signal(caught[0])


def write_files(writers: Mapping[Path, Callable[[Path], None]], *, replace: bool = True) -> None:
    """Write several files, in any folders, as one set: all new or all as they were.

    Each writer writes its file to a temporary path next to its target (the
    folders are created if missing); only when every one has succeeded and is on
    disk (fsync) are they renamed into place, in the order given, with SIGINT and
    SIGTERM held back meanwhile (:func:`signals_deferred`). A failure or an
    interrupt before that leaves every target as it was, and never a half-written
    file. Give the file that names the others (``results.json``) last: only a
    power cut between two renames could leave it old next to a new one.

    Args:
        writers: Target path -> function writing that file to the path it is given.
        replace: Replace existing targets; False: a target that exists is an error
            (FileExistsError) and none of the set is put in place.
    """
    temps: dict[Path, Path] = {}
    placed: list[Path] = []
    try:
        for target, write in writers.items():
            target = Path(target)
            target.parent.mkdir(parents=True, exist_ok=True)
            tmp = target.parent / f".{target.name}.tmp{os.getpid()}{target.suffix}"
            temps[target] = tmp
            write(tmp)
            with open(tmp, "rb+") as f:
                os.fsync(f.fileno())
        with signals_deferred():
            try:
                for target, tmp in temps.items():
                    if replace:
                        os.replace(tmp, target)
                    else:
                        os.link(tmp, target)  # fails if the target exists, unlike a rename
                        placed.append(target)
            except OSError:
                for target in placed:  # none of the set, then
                    target.unlink(missing_ok=True)
                raise
            if replace:
                temps.clear()
        for folder in {t.parent for t in writers}:
            _fsync_dir(Path(folder))
    finally:
        for tmp in temps.values():
            tmp.unlink(missing_ok=True)


def _fsync_dir(folder: Path) -> None:
    """Make the renames in ``folder`` durable (where the file system allows it)."""
    try:
        fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:  # the files are in place; only their durability across a power cut is unsure
        pass
    finally:
        os.close(fd)


def write_together(folder: Path, writers: Mapping[str, Callable[[Path], None]]) -> None:
    """Write a command's result files into ``folder`` (created if missing) as one set
    (:func:`write_files`): a crash or an interrupt leaves the previous set (or none),
    never new results next to an old figure, and never a half-written file.

    Args:
        folder: The output directory.
        writers: File name -> function writing that file to the path it is given.
    """
    write_files({Path(folder) / name: write for name, write in writers.items()})

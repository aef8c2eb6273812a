"""The server's folders, as the page sees them: names inside them, never paths.

A page may save and load learners by name in the learners folder the server
was given (``teleop serve --learners DIR``) and start recordings, which the
server names, in its recording folder (``--record DIR``). A name is a few
letters, digits, ``.``, ``_`` and ``-``; anything that could leave the folder
(``/``, ``..``, ``~``, a NUL) is refused before the file system is asked. Only
regular files are read, opened without following a symlink and without
waiting on a FIFO or a device, and the texts a page sees name files in the
folder only: they never tell whether some other path exists.
"""

from __future__ import annotations

import errno
import os
import re
import stat
from pathlib import Path
from typing import Any

from teleop.errors import ConfigError, TeleopError

__all__ = ["DEFAULT_LEARNER_DIR", "LEARNER_NAME_HELP", "LearnerFolder", "learner_name"]

DEFAULT_LEARNER_DIR = "learners"
"""Folder the page saves learners into and loads them from unless ``--learners DIR`` chose another."""
LEARNER_NAME_HELP = "letters, digits, '.', '_' and '-' (up to 60, not starting with '.')"
_NAME = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9._-]{0,63}")
_MAX_LEARNER_BYTES = 256 * 1024 * 1024
"""A learner larger than this is refused before it is read (the arm's is about 1 MB)."""


def learner_name(text: Any) -> str:
    """The file name for a learner the page named: ``NAME`` or ``NAME.npz`` -> ``NAME.npz``.

    Raises:
        ConfigError: The name is empty or not of :data:`LEARNER_NAME_HELP`.
    """
    name = text.strip() if isinstance(text, str) else ""
    if not name:
        raise ConfigError("give the learner a name, e.g. learner")
    file = name if name.endswith(".npz") else name + ".npz"
    if not _NAME.fullmatch(file) or ".." in name:
        raise ConfigError(f"a learner's name is {LEARNER_NAME_HELP}; it is kept in the server's learners folder")
    return file


class LearnerFolder:
    """Saves and loads a session's learner by name in one folder.

    Args:
        root: The folder (created when the first learner is saved).
    """

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root).expanduser()

    def __repr__(self) -> str:
        return f"LearnerFolder({str(self.root)!r})"

    def names(self, limit: int = 12) -> list[str]:
        """Learners in the folder (regular ``.npz`` files), newest first."""
        found: list[tuple[float, str]] = []
        try:
            with os.scandir(self.root) as it:
                for entry in it:
                    if entry.name.endswith(".npz") and _NAME.fullmatch(entry.name) and entry.is_file(follow_symlinks=False):
                        found.append((entry.stat(follow_symlinks=False).st_mtime, entry.name))
        except OSError:
            return []
        return [n for _, n in sorted(found, reverse=True)[:limit]]

    def save(self, session: Any, text: Any) -> str:
        """Save ``session``'s learner as ``text`` (replacing a learner of that name).

        Returns:
            The file name used.

        Raises:
            ConfigError: A bad name, a name taken by something that is not a
                learner file, or the folder cannot be written.
        """
        name = learner_name(text)
        try:
            self.root.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConfigError(f"cannot create the learners folder: {exc.strerror or exc}") from None
        target = self.root / name
        try:
            st = os.lstat(target)
        except FileNotFoundError:
            pass
        except OSError as exc:
            raise ConfigError(f"cannot save {name!r}: {exc.strerror or exc}") from None
        else:
            if not stat.S_ISREG(st.st_mode):  # a symlink, a FIFO, a folder: never written through
                raise ConfigError(f"{name!r} in the learners folder is not a learner file; choose another name")
        try:
            session.save_learner(target)
        except TeleopError as exc:
            raise ConfigError(_in_folder(str(exc), target, name)) from None
        return name

    def load(self, session: Any, text: Any) -> str:
        """Load the learner named ``text`` into ``session``.

        Returns:
            The file name loaded.

        Raises:
            ConfigError: A bad name, no such learner, or not a learner file.
        """
        name = learner_name(text)
        flags = os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0)
        try:
            fd = os.open(self.root / name, flags)  # O_NONBLOCK: a FIFO does not wait for a writer
        except FileNotFoundError:
            raise ConfigError(f"there is no learner {name!r} in the learners folder") from None
        except OSError as exc:
            if exc.errno == errno.ELOOP:
                raise ConfigError(f"{name!r} in the learners folder is a symlink; it is not followed") from None
            raise ConfigError(f"cannot open {name!r}: {exc.strerror or exc}") from None
        try:
            st = os.fstat(fd)
            if not stat.S_ISREG(st.st_mode):
                raise ConfigError(f"{name!r} in the learners folder is not a regular file")
            if st.st_size > _MAX_LEARNER_BYTES:
                raise ConfigError(f"{name!r} is {st.st_size / 1e6:.0f} MB, larger than a learner can be")
            # Read through the descriptor just checked, so the file cannot be swapped in between.
            via = f"/proc/self/fd/{fd}" if os.path.isdir("/proc/self/fd") else str(self.root / name)
            try:
                session.load_learner(via)
            except TeleopError as exc:
                raise ConfigError(_in_folder(str(exc), Path(via), name)) from None
        finally:
            os.close(fd)
        return name


def _in_folder(message: str, path: Path, name: str) -> str:
    """An error about ``path`` told with the learner's name instead of its path."""
    for shown in (repr(str(path)), str(path)):
        message = message.replace(shown, repr(name))
    return message

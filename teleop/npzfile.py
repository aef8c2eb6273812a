"""Learner files: ``.npz`` archives read with limits, and the check before one is replaced.

A learner file may come from anywhere (a colleague, a download): every array is
read with a size limit and without pickles, and a save never replaces a file
that is not a learner.
"""

from __future__ import annotations

import math
import os
import stat
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from teleop.errors import ConfigError
from teleop.paths import file_kind, open_regular

__all__ = ["MAX_LEARNER_BYTES", "check_replaceable", "load_extra"]

MAX_LEARNER_BYTES = 1 << 30
"""Largest learner file read [bytes]."""


def check_replaceable(path: str | Path) -> None:
    """Refuse to save a learner over a file that is not one.

    Saving replaces the file at ``path``; that is wanted for an older learner and
    never for anything else: a recording (perhaps the one being written), a
    figure, a typo'd source file. A missing or empty file is fine.

    Raises:
        ConfigError: ``path`` is a directory, or an existing file that is not a learner file.
    """
    path = Path(path)
    if path.is_dir():
        raise ConfigError(f"{str(path)!r} is a directory; give a file name for the learner")
    try:
        mode = os.stat(path).st_mode
    except OSError:  # missing, or unreadable: then writing reports what is wrong
        return
    if not stat.S_ISREG(mode):  # a FIFO would block the open, a device take the learner away
        raise ConfigError(f"will not save a learner to {str(path)!r}: it is {file_kind(mode)}; "
                          "give a new file or a learner file")
    try:
        with open_regular(path, "learner file", ConfigError) as f:
            head = f.read(8)
            if head.startswith(b"PK\x03\x04"):  # a zip, as np.savez writes
                try:
                    with zipfile.ZipFile(f) as z:
                        if "meta.npy" in z.namelist():
                            return
                except (zipfile.BadZipFile, OSError, ValueError):
                    pass
    except ConfigError:
        return  # unreadable: writing reports what is wrong
    if not head:
        return
    what = "an MCAP recording" if head.startswith(b"\x89MCAP") else "not a learner file"
    raise ConfigError(f"will not replace {str(path)!r}: it is {what}; give a new file or a learner file")


def load_extra(path: str | Path) -> dict[str, np.ndarray]:
    """The ``extra`` arrays a learner file holds (:meth:`SupervisedActorCritic.save`); {} for none.

    Raises:
        ConfigError: The file cannot be read as a learner file.
    """
    where = f"learner file {str(path)!r}"
    with _open_npz(path, where) as z:
        names = [n[: -len(".npy")] for n in z.namelist() if n.startswith("extra_") and n.endswith(".npy")]
        out = {k[len("extra_"):]: v for k, v in _npz_arrays(z, names, where).items()}
    for key, value in out.items():
        if value.dtype.kind == "f" and not np.all(np.isfinite(value)):
            raise ConfigError(f"{where}: extra_{key} holds NaN or infinite values")
    return out


class _Npz:
    """A learner file opened as a zip (:func:`_open_npz`), closed with its file."""

    def __init__(self, f: Any, z: zipfile.ZipFile) -> None:
        self._f, self.z = f, z

    def __enter__(self) -> zipfile.ZipFile:
        return self.z

    def __exit__(self, *exc: Any) -> None:
        self.z.close()
        self._f.close()


def _open_npz(path: str | Path, where: str) -> _Npz:
    """``path`` as a zip archive if it is a regular file of at most :data:`MAX_LEARNER_BYTES`.

    Raises:
        ConfigError: Missing, not a regular file (a FIFO or a device is never opened
            for real: :func:`teleop.paths.open_regular`), too large, or not a zip.
    """
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        raise ConfigError(f"{where} does not exist") from None
    except OSError as exc:
        raise ConfigError(f"cannot read {where}: {exc.strerror or exc}") from None
    if stat.S_ISDIR(mode):
        raise ConfigError(f"{where} is a directory, not a saved learner")
    f = open_regular(path, "learner file", ConfigError)
    try:
        size = os.fstat(f.fileno()).st_size
        head = f.read(4)
        if head != b"PK\x03\x04":  # np.load would try unpickling anything that is not .npy or .npz
            raise ConfigError(f"{where} is not a teleop learner file (not an .npz archive)")
        if size > MAX_LEARNER_BYTES:
            raise ConfigError(f"{where} is {size} bytes; teleop reads learner files of at most {MAX_LEARNER_BYTES}")
        f.seek(0)
        return _Npz(f, zipfile.ZipFile(f))
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        f.close()
        raise ConfigError(f"{where} is not a readable .npz file: {exc}") from None
    except BaseException:
        f.close()
        raise


def _npz_arrays(z: zipfile.ZipFile, names: Any, where: str, limits: dict[str, int] | None = None
                ) -> dict[str, np.ndarray]:
    """The arrays ``names`` of an opened ``.npz``, each header checked before its data is read.

    An ``.npy`` header names a shape, and numpy allocates it before reading: an array
    must hold the bytes its header claims, within the member's stored size (itself
    within the file's), and within ``limits[name]`` [bytes] where given. No pickles.
    """
    from numpy.lib import format as npy

    out: dict[str, np.ndarray] = {}
    try:
        for key in names:
            info = z.getinfo(f"{key}.npy")
            limit = (limits or {}).get(key, MAX_LEARNER_BYTES)
            with z.open(info) as m:
                version = npy.read_magic(m)
                read_header = npy.read_array_header_1_0 if version == (1, 0) else npy.read_array_header_2_0
                shape, _fortran, dtype = read_header(m)
                claimed = math.prod(shape) * dtype.itemsize
                if dtype.hasobject or claimed > min(info.file_size, limit):
                    raise ConfigError(f"{where}: {key} claims {claimed} bytes of {dtype}, above the "
                                      f"{min(info.file_size, limit)} it may hold")
            with z.open(info) as m:
                out[key] = npy.read_array(m, allow_pickle=False)
    except ConfigError:
        raise
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, NotImplementedError) as exc:
        raise ConfigError(f"{where} is not a readable .npz file: {exc}") from None
    return out

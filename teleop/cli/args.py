"""Argument types and the parser class of the ``teleop`` command: every value a flag
takes is checked here, so that a bad one is one line naming the flag."""

from __future__ import annotations

import argparse
import os
import re
import tempfile
from pathlib import Path

from teleop.errors import ConfigError


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line, not a usage block.

    A value such as ``-1e3`` or ``-1,0,0`` is a value, not an option: argparse's own
    test for negative numbers knows only ``-1`` and ``-1.5``.
    """

    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault("allow_abbrev", False)  # --trial is not --trials: a typo is an error, not a guess
        super().__init__(*args, **kwargs)
        # (private in argparse, but read at parse time in every version we support)
        self._negative_number_matcher = _NEGATIVE_VALUE

    def error(self, message: str) -> None:  # noqa: D401 - argparse API
        raise UsageError(self.prog, f"{message} (see '{self.prog} --help')")


class UsageError(ConfigError):
    """A command line that does not parse; printed as ``PROG: error: MESSAGE``."""

    def __init__(self, prog: str, message: str) -> None:
        super().__init__(message)
        self.prog = prog


_NEGATIVE_VALUE = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?([,:].*)?$")
"""A token that starts with a minus and a number: ``-1``, ``-.5``, ``-1e3``, ``-1,0,0``, ``-1:1:0.2``."""


def plural(n: int, one: str, many: str | None = None) -> str:
    """``"1 trial"``, ``"3 trials"``."""
    return f"{n} {one if n == 1 else (many or one + 's')}"


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    return _int_in(text, 1, None, "a positive integer")


MAX_RUN_TRIALS = 1_000_000
"""Most trials one ``teleop run`` runs: results.json keeps every one (and at a few
tenths of a second each, a million trials is days of work)."""


def run_trials_int(text: str) -> int:
    """argparse type: a number of ``teleop run`` trials, 1..:data:`MAX_RUN_TRIALS`."""
    return _int_in(text, 1, MAX_RUN_TRIALS, f"a positive integer up to {MAX_RUN_TRIALS}")


def _int_in(text: str, lo: int, hi: int | None, what: str) -> int:
    """An integer in [lo, hi] (hi None: no upper bound), or ArgumentTypeError naming ``what``."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
    if value < lo or (hi is not None and value > hi):
        raise argparse.ArgumentTypeError(f"expected {what}, got {value}")
    return value


def time_limit(text: str) -> float:
    """argparse type: a trial's time limit, 5..600 s."""
    value = finite_float(text)
    if not 5.0 <= value <= 600.0:
        raise argparse.ArgumentTypeError(f"expected a time limit of 5..600 s, got {text}")
    return value


def seed_int(text: str) -> int:
    """argparse type: an integer >= 0 (a seed)."""
    return _int_in(text, 0, None, "an integer >= 0")


def port_int(text: str) -> int:
    """argparse type: a TCP port, 0..65535 (0: any free port)."""
    return _int_in(text, 0, 65535, "a port number 0..65535")


def _creatable(path: Path, text: str) -> None:
    """Raises ArgumentTypeError unless ``path`` could be created: its nearest existing
    ancestor is a writable directory. Creates nothing."""
    parent = path.absolute().parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise argparse.ArgumentTypeError(f"cannot write to {text!r}: {str(parent)!r} is not a directory")
    _probe(parent, text)


def _probe(folder: Path, text: str) -> None:
    """Raises ArgumentTypeError unless a file can be created in ``folder`` (tried, then removed).

    A real attempt: permission bits say nothing for root, or for /proc.
    """
    try:
        fd, name = tempfile.mkstemp(prefix=".teleop-write-test-", dir=folder)
        os.close(fd)
        os.unlink(name)
    except OSError as exc:
        raise argparse.ArgumentTypeError(f"cannot write to {text!r}: {exc.strerror or exc}") from None


def out_dir(text: str) -> Path:
    """argparse type: a directory that exists and is writable, or can be created.

    Creates nothing (a command that fails later leaves no empty folder); the
    command creates it when it writes its results.
    """
    path = Path(text)
    if path.exists():
        if not path.is_dir():
            raise argparse.ArgumentTypeError(f"cannot write to {text!r}: it is a file, not a directory")
        _probe(path, text)
    else:
        _creatable(path, text)
    return path


def new_file(text: str) -> Path:
    """argparse type: a file that can be written (replaced if it exists), checked before any work."""
    path = Path(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{text!r} is a directory; give a file name")
    if path.exists():
        _probe(path.absolute().parent, text)  # it is replaced through a new file next to it
    else:
        _creatable(path, text)
    return path


def record_target(text: str) -> Path:
    """argparse type: a new recording file, or an existing folder to put one in."""
    if not text.strip():
        raise argparse.ArgumentTypeError("give a file name (or a folder) for the recording")
    return Path(text)


def learner_file(text: str) -> Path:
    """argparse type: where to save a learner: a new file, or an older learner it replaces
    (never a recording or any other file), checked before any work."""
    from teleop.npzfile import check_replaceable

    path = new_file(text)
    try:
        check_replaceable(path)
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return path


def k_value(text: str) -> float | str:
    """argparse type: "auto", "trust" or a number in [0, 1]."""
    if text in ("auto", "trust"):
        return text
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected 'auto', 'trust' or a number in [0, 1], got {text!r}") from None
    if not 0.0 <= value <= 1.0:  # also rejects NaN
        raise argparse.ArgumentTypeError(f"expected 'auto', 'trust' or a number in [0, 1], got {text}")
    return value


def finite_float(text: str) -> float:
    """argparse type: a finite number."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if value != value or value in (float("inf"), float("-inf")):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text}")
    return value


def nonneg_float(text: str) -> float:
    """argparse type: a finite number >= 0."""
    value = finite_float(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text}")
    return value


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    value = finite_float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text}")
    return value


def unit_float(text: str) -> float:
    """argparse type: a number in [0, 1]."""
    value = finite_float(text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1], got {text}")
    return value


def corr_float(text: str) -> float:
    """argparse type: a correlation in [0, 1)."""
    value = finite_float(text)
    if not 0.0 <= value < 1.0:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1), got {text}")
    return value


def sigma_triple(text: str) -> tuple[float, float, float]:
    """argparse type: three numbers >= 0 separated by commas (σ of vx, vz, grip)."""
    parts = text.split(",")
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"expected three numbers VX,VZ,GRIP, got {text!r}")
    return tuple(nonneg_float(p.strip()) for p in parts)  # type: ignore[return-value]


def anneal_triple(text: str) -> tuple[float, float, float] | tuple[()]:
    """argparse type: START,END,FACTOR (trials, trials, a number in [0, 1]), or ``off`` (returned as ())."""
    if text.strip().lower() == "off":
        return ()
    parts = text.split(",")
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"expected START,END,FACTOR or off, got {text!r}")
    start, end, factor = nonneg_float(parts[0].strip()), nonneg_float(parts[1].strip()), unit_float(parts[2].strip())
    if not start < end:
        raise argparse.ArgumentTypeError(f"expected START < END, got {text!r}")
    return (start, end, factor)


def existing_file(text: str) -> Path:
    """argparse type: a path to an existing regular file (never a FIFO or a device, whose
    reading can block or never end)."""
    import stat

    from teleop.paths import file_kind

    path = Path(text)
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        raise argparse.ArgumentTypeError(f"no such file: {text}") from None
    except OSError as exc:
        raise argparse.ArgumentTypeError(f"cannot read {text!r}: {exc.strerror or exc}") from None
    if stat.S_ISDIR(mode):
        raise argparse.ArgumentTypeError(f"{text!r} is a directory, not a file")
    if not stat.S_ISREG(mode):
        raise argparse.ArgumentTypeError(f"{text!r} is {file_kind(mode)}; only a regular file is read")
    return path


_LEARNER_FLAGS = ("alpha", "beta", "gamma", "lam", "sigma", "td_scale", "rule", "critic_init", "actor_delta_clip",
                  "explore_corr", "td_anneal")
"""The ``LearnerConfig`` fields ``teleop run`` takes as flags (``--td-scale`` for ``td_scale``)."""


def field_docs(cls: type) -> dict[str, str]:
    """The first line of each field's docstring in a dataclass's source (attribute docstrings)."""
    import ast
    import inspect

    try:
        tree = ast.parse(inspect.getsource(cls))
    except (OSError, TypeError, SyntaxError):
        return {}
    body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
    out: dict[str, str] = {}
    for a, b in zip(body, body[1:]):
        if (isinstance(a, ast.AnnAssign) and isinstance(a.target, ast.Name) and isinstance(b, ast.Expr)
                and isinstance(b.value, ast.Constant) and isinstance(b.value.value, str)):
            out[a.target.id] = b.value.value.strip().split("\n")[0].rstrip(".")
    return out


def _help(cls: type, name: str, default: object) -> str:
    """A flag's help: the field's docstring and the default in force."""
    if isinstance(default, tuple):
        default = ",".join(f"{v:g}" for v in default)
    elif default is None:
        default = "off"
    return f"{field_docs(cls).get(name, name)} (default {default})".replace("%", "%%")


def nonneg_int(text: str) -> int:
    """argparse type: an integer >= 0."""
    return _int_in(text, 0, None, "an integer >= 0")

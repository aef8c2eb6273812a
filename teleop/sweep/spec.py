"""A sweep's SPEC: a small TOML file naming an experiment, its fixed flags and a grid.

```toml
experiment = "run"                      # a teleop subcommand: run or ship
[flags]                                 # the same for every cell
trials = 300
sigma = "0.0075,0.0075,0.02"            # or [0.0075, 0.0075, 0.02]
[grid]                                  # one cell per combination, in this order
slot = ["upper", "middle", "lower"]
seed = { start = 0, count = 10 }        # seeds 0..9
```

A key is the command's flag without its dashes (``td-scale`` or ``td_scale``); a value
becomes the flag's text (``true`` gives a bare switch, ``false`` leaves it out, a list
is joined by commas). Each cell is the argument list of one ``teleop EXPERIMENT``
command; the command's own parser checks it (:mod:`teleop.cli.sweep`), so nothing
here knows a flag's meaning.
"""

from __future__ import annotations

import itertools
import math
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from teleop.errors import ConfigError

__all__ = ["EXPERIMENTS", "Cell", "SweepSpec", "load_spec", "spec_from_dict"]

EXPERIMENTS = ("run", "ship")
"""The subcommands a sweep runs; one more (``gym``) is one more name here and its
columns in :mod:`teleop.sweep.results`."""

MANAGED = {"out": "the sweep gives each cell its own folder (give --out to teleop sweep)",
           "record": "every cell would write the same recording",
           "save-learner": "every cell would write the same learner file",
           "help": "it is not an experiment's parameter"}
"""Flags a spec may not set, and why."""

MAX_CELLS = 100_000
"""Most cells one sweep holds (each has a folder and a row group of results)."""


@dataclass(frozen=True)
class Cell:
    """One command of the sweep."""

    id: str
    """Its name, also its folder's: ``slot=upper,seed=3`` (``cell`` without a grid)."""
    params: dict[str, Any]
    """Grid axis -> this cell's value (as written in the SPEC)."""
    argv: tuple[str, ...]
    """``("run", "--slot", "upper", ...)``: the command line after ``teleop``, without ``--out``."""
    keys: dict[str, str]
    """Flag (``--slot``) -> the SPEC key that set it (``grid.slot``), for messages."""


@dataclass(frozen=True)
class SweepSpec:
    """A parsed SPEC."""

    source: str
    """Where it came from, for messages (the file's name)."""
    experiment: str
    flags: dict[str, Any]
    """Flag name -> value, the same in every cell."""
    grid: dict[str, list[Any]]
    """Axis name -> its values, in the SPEC's order."""
    cells: tuple[Cell, ...]

    def as_dict(self) -> dict[str, Any]:
        """The spec as plain data (kept in the sweep's folder to recognise it on ``--resume``)."""
        return {"experiment": self.experiment, "flags": self.flags, "grid": self.grid,
                "cells": [{"id": c.id, "params": c.params, "argv": list(c.argv)} for c in self.cells]}


def load_spec(path: Path) -> SweepSpec:
    """Read and check a SPEC file; a ConfigError (one line, naming the key) if it is not one."""
    from teleop.paths import read_regular

    data = read_regular(path, "sweep spec", ConfigError, limit=1 << 20)
    try:
        raw = tomllib.loads(data.decode("utf-8"))
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a text file (expected TOML)") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    return spec_from_dict(raw, str(path))


def spec_from_dict(raw: dict[str, Any], source: str = "spec") -> SweepSpec:
    """Check a SPEC's content (as TOML gives it) and build its cells."""
    def fail(key: str, why: str) -> ConfigError:
        return ConfigError(f"{source}: {key}: {why}")

    unknown = [k for k in raw if k not in ("experiment", "flags", "grid")]
    if unknown:
        raise fail(unknown[0], "unknown key; a spec has experiment, [flags] and [grid]")
    experiment = raw.get("experiment")
    if experiment is None:
        raise fail("experiment", f"missing; one of {', '.join(EXPERIMENTS)}")
    if experiment not in EXPERIMENTS:
        raise fail("experiment", f"unknown experiment {experiment!r}; valid: {', '.join(EXPERIMENTS)}")
    flags_raw = raw.get("flags", {})
    grid_raw = raw.get("grid", {})
    for name, table in (("flags", flags_raw), ("grid", grid_raw)):
        if not isinstance(table, dict):
            raise fail(name, "must be a table ([flags] or [grid])")
    flags: dict[str, Any] = {}
    for key, value in flags_raw.items():
        name = _flag_name(key, f"flags.{key}", fail)
        if isinstance(value, dict):
            raise fail(f"flags.{key}", "a fixed flag takes one value, not a table (a range belongs in [grid])")
        _token(value, f"flags.{key}", fail)
        flags[name] = value
    grid: dict[str, list[Any]] = {}
    for key, value in grid_raw.items():
        name = _flag_name(key, f"grid.{key}", fail)
        if name in flags:
            raise fail(f"grid.{key}", f"also set in [flags] (as {name!r}); give it in one place")
        if name in grid:
            raise fail(f"grid.{key}", f"given twice (as {name!r})")
        values = _axis(value, f"grid.{key}", fail)
        for v in values:
            _token(v, f"grid.{key}", fail)
        if len(set(map(_text, values))) != len(values):
            raise fail(f"grid.{key}", "a value is repeated")
        grid[name] = values
    n = math.prod(len(v) for v in grid.values())
    if n > MAX_CELLS:
        raise fail("grid", f"{n} cells; a sweep holds at most {MAX_CELLS}")
    cells = []
    seen: set[str] = set()
    for combo in itertools.product(*grid.values()):
        params = dict(zip(grid, combo))
        argv: list[str] = [experiment]
        keys: dict[str, str] = {}
        for name, value, key in ([(k, v, f"flags.{k}") for k, v in flags.items()]
                                 + [(k, v, f"grid.{k}") for k, v in params.items()]):
            flag = "--" + name
            keys[flag] = key
            if value is True:
                argv.append(flag)
            elif value is not False:
                argv += [flag, _text(value)]
        cell_id = _cell_id(params)
        if cell_id in seen:  # two values that differ only in characters a folder name cannot hold
            cell_id = f"{cell_id}#{len(cells)}"
        seen.add(cell_id)
        cells.append(Cell(cell_id, params, tuple(argv), keys))
    return SweepSpec(source, experiment, flags, grid, tuple(cells))


def _flag_name(key: str, where: str, fail) -> str:
    """``td_scale`` or ``td-scale`` -> ``td-scale``; refuses names a sweep manages."""
    name = key.strip().replace("_", "-")
    if not re.fullmatch(r"[a-z0-9][a-z0-9-]*", name):
        raise fail(where, "not a flag name (write it without dashes, e.g. td-scale)")
    if name in MANAGED:
        raise fail(where, f"a sweep cannot set --{name}: {MANAGED[name]}")
    return name


def _axis(value: Any, where: str, fail) -> list[Any]:
    """An axis's values: a list, or ``{start = A, count = N}`` (A, A+1, ..., A+N-1)."""
    if isinstance(value, dict):
        extra = set(value) - {"start", "count"}
        if extra or "count" not in value:
            raise fail(where, "a range is { start = A, count = N } (A, A+1, ..., A+N-1)")
        start, count = value.get("start", 0), value["count"]
        for k, v in (("start", start), ("count", count)):
            if isinstance(v, bool) or not isinstance(v, int):
                raise fail(f"{where}.{k}", f"expected an integer, got {v!r}")
        if count < 1:
            raise fail(where, f"empty axis (count = {count})")
        if count > MAX_CELLS:
            raise fail(where, f"count = {count}; a sweep holds at most {MAX_CELLS} cells")
        return list(range(start, start + count))
    if not isinstance(value, list):
        raise fail(where, f"an axis is a list of values or {{ start = A, count = N }}, got {value!r}")
    if not value:
        raise fail(where, "empty axis: give at least one value")
    return list(value)


def _token(value: Any, where: str, fail) -> None:
    """Refuses a value that has no command-line text (a table, a date, a nested list)."""
    if isinstance(value, bool):
        return
    if isinstance(value, list):
        if not value or not all(isinstance(v, (int, float, str)) and not isinstance(v, bool) for v in value):
            raise fail(where, f"a list value is a non-empty list of numbers or strings, got {value!r}")
        return
    if isinstance(value, float) and not math.isfinite(value):
        return  # the command's own check refuses it, with its own words
    if not isinstance(value, (int, float, str)):
        raise fail(where, f"expected a number, a string, true/false or a list, got {value!r}")


def _text(value: Any) -> str:
    """A value as the command line writes it."""
    if isinstance(value, list):
        return ",".join(_text(v) for v in value)
    if isinstance(value, bool):
        return "true" if value else "false"
    return str(value)  # repr of a float: 0.5, 1e-05; the command parses it back exactly


def _cell_id(params: dict[str, Any]) -> str:
    if not params:
        return "cell"
    text = ",".join(f"{k}={_text(v)}" for k, v in params.items())
    return re.sub(r"[^A-Za-z0-9=,._+-]", "_", text)[:200]

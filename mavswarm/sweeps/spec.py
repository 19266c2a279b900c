"""The sweep file: a base mission, a grid and cases of dotted-key overrides, runs and a seed.

Cells are every grid point (the cartesian product of `grid`, keys in file order, the last key
varying fastest) crossed with every case (cases innermost). A case's key overrides the grid's
value for the same key; cells whose final overrides coincide are merged into one (first
occurrence kept), so `cases: [{}, {scheme.kind: d2d}]` keeps the plain grid and adds d2d
cells. `set` overrides are applied to every cell before grid and cases. Every cell is built
as a mission mapping and validated by the mission loader before anything runs.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import itertools
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from mavswarm import __version__
from mavswarm.mission import Mission, MissionError, parse_mission

TOP_KEYS = ("name", "mission", "runs", "seed", "set", "grid", "cases", "unit_runs", "plots")
LAYOUTS = ("sweep", "d2d-vs-bs", "bs-vs-dt", "loss")  # figure layouts (mavswarm.experiments)
MAX_CELLS = 100_000
MAX_RUNS = 1_000_000  # per cell
_SWEEP_LEVEL = ("runs",)  # mission keys a sweep sets at its top level only


class SweepError(MissionError):
    """A sweep file that cannot be run: names the cell, the dotted key and the value."""


@dataclass(frozen=True)
class Cell:
    """One setting of a sweep: its index, overrides (dotted key -> value) and mission."""

    index: int
    overrides: tuple[tuple[str, Any], ...]
    mission: Mission

    @property
    def label(self) -> str:
        """Short human label, e.g. 'scheme.kind=dt agents.count=20'."""
        return " ".join(f"{k}={_fmt(v)}" for k, v in self.overrides) or "base"


@dataclass(frozen=True)
class Sweep:
    """A parsed sweep: cells, runs per cell, seed and the swept keys (grid then case keys)."""

    name: str
    runs: int
    seed: int
    cells: tuple[Cell, ...]
    keys: tuple[str, ...]
    unit_runs: int | None
    source: dict

    def values(self, cell: Cell) -> dict[str, Any]:
        """Every swept key's effective value in `cell` (from the cell's full mission)."""
        full = mission_dict(cell.mission)
        return {k: _get(full, k) for k in self.keys}

    def fingerprint(self) -> str:
        """Identity of the results: seed, every cell's mission (runs excluded), version."""
        cells = [_without_runs(mission_dict(c.mission)) for c in self.cells]
        blob = json.dumps({"seed": self.seed, "cells": cells, "version": __version__},
                          sort_keys=True, default=str)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]

    @property
    def target_label(self) -> str:
        """'90pct' after the cells' metrics.fraction, or 'target' when cells differ."""
        fr = {c.mission.metrics.fraction for c in self.cells}
        if len(fr) != 1:
            return "target"
        return f"{next(iter(fr)) * 100:g}pct".replace(".", "p")


def mission_dict(m: Mission) -> dict:
    """A mission as a plain mapping (tuples as lists), the shape a mission file has."""
    return json.loads(json.dumps(dataclasses.asdict(m), default=str))


def _without_runs(d: dict) -> dict:
    return {k: v for k, v in d.items() if k != "runs"}


def _fmt(v: Any) -> str:
    return "null" if v is None else str(v)


def load_sweep(path: str | Path, runs: int | None = None) -> Sweep:
    """Read and validate a sweep YAML file (base mission paths are relative to it)."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise SweepError(f"{p}: cannot read sweep file ({exc.strerror})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise SweepError(f"{p}: not valid YAML ({exc})") from None
    return parse_sweep(data, base_dir=p.parent, runs=runs)


def parse_sweep(data: object, base_dir: Path | None = None, runs: int | None = None) -> Sweep:
    """Build a Sweep from loaded YAML data; every cell is validated as a mission."""
    if not isinstance(data, dict):
        raise SweepError(f"sweep: expected a mapping, got {_short(data)}")
    unknown = sorted(set(data) - set(TOP_KEYS), key=str)
    if unknown:
        raise SweepError(f"{unknown[0]}: unknown sweep key (allowed: {', '.join(TOP_KEYS)})")
    base = _base_mapping(data.get("mission"), base_dir or Path("."))
    n_runs = _count(data.get("runs", 100) if runs is None else runs, "runs", minimum=1)
    if n_runs > MAX_RUNS:
        raise SweepError(f"runs: at most {MAX_RUNS} per cell, got {n_runs}")
    seed = _count(data.get("seed", base.get("seed", 0)), "seed", minimum=0)
    unit_runs = data.get("unit_runs")
    if unit_runs is not None:
        unit_runs = _count(unit_runs, "unit_runs", minimum=1)
    common = _overrides(data.get("set", {}), "set")
    grid = _grid(data.get("grid", {}))
    cases = _cases(data.get("cases"))
    n = math.prod(len(v) for v in grid.values()) * len(cases)
    if n > MAX_CELLS:
        raise SweepError(f"grid x cases: {n} cells, more than the {MAX_CELLS} allowed")
    base = copy.deepcopy(base)
    base["seed"] = seed
    for key, value in common.items():
        _set(base, key, value, "set")
    cells, seen = [], set()
    for point in itertools.product(*grid.values()):
        for ci, case in enumerate(cases):
            over = dict(zip(grid, point, strict=True))
            over.update(case)
            ident = json.dumps(over, sort_keys=True, default=str)
            if ident in seen:
                continue
            seen.add(ident)
            cells.append(_cell(len(cells), base, over, ci if len(cases) > 1 else None))
    keys = tuple(dict.fromkeys([*grid, *(k for c in cases for k in c)]))
    name = data.get("name", "sweep")
    if not isinstance(name, str):
        raise SweepError(f"name: expected a string, got {_short(name)}")
    if data.get("plots", "sweep") not in LAYOUTS:
        raise SweepError(f"plots: one of {', '.join(LAYOUTS)}, got {_short(data['plots'])}")
    source = {k: data[k] for k in TOP_KEYS if k in data and k != "mission"}
    source["mission"] = base
    return Sweep(name, n_runs, seed, tuple(cells), keys, unit_runs, source)


def _cell(index: int, base: dict, over: dict[str, Any], case: int | None) -> Cell:
    where = f"cell {index}" + (f" (case {case})" if case is not None else "")
    label = ", ".join(f"{k}={_short(v)}" for k, v in over.items()) or "no overrides"
    mapping = copy.deepcopy(base)
    for key, value in over.items():
        _set(mapping, key, value, where)
    return Cell(index, tuple(over.items()), _validate(mapping, f"{where} [{label}]"))


def _validate(mapping: dict, where: str) -> Mission:
    """The one call into the mission loader: a mission mapping -> Mission, or SweepError."""
    try:
        return parse_mission(mapping)
    except MissionError as exc:
        raise SweepError(f"{where}: {exc}") from None


def _base_mapping(value: object, base_dir: Path) -> dict:
    if value is None:
        return {}
    if isinstance(value, dict):
        return value
    if not isinstance(value, str):
        raise SweepError(f"mission: expected a path or a mapping, got {_short(value)}")
    p = base_dir / value
    try:
        data = yaml.safe_load(p.read_text())
    except OSError as exc:
        raise SweepError(f"mission: cannot read {p} ({exc.strerror})") from None
    except yaml.YAMLError as exc:
        raise SweepError(f"mission: {p} is not valid YAML ({exc})") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise SweepError(f"mission: {p} is not a mapping, got {_short(data)}")
    _validate(copy.deepcopy(data), f"mission: {p}")  # the base alone must be valid too
    return data


def _count(value: object, key: str, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise SweepError(f"{key}: expected an integer >= {minimum}, got {_short(value)}")
    return value


def _check_key(key: object, where: str) -> str:
    if not isinstance(key, str) or not key or any(not part for part in key.split(".")):
        raise SweepError(f"{where}: a key must be a dotted mission path, got {_short(key)}")
    if key in _SWEEP_LEVEL:
        raise SweepError(f"{where}.{key}: set at the sweep's top level, not per cell")
    return key


def _overrides(value: object, where: str) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise SweepError(f"{where}: expected a mapping of dotted keys, got {_short(value)}")
    return {_check_key(k, where): v for k, v in value.items()}


def _grid(value: object) -> dict[str, list]:
    out = {}
    for key, values in _overrides(value, "grid").items():
        if not isinstance(values, list) or not values:
            raise SweepError(f"grid.{key}: expected a non-empty list of values, got "
                             f"{_short(values)}")
        out[key] = values
    return out


def _cases(value: object) -> list[dict[str, Any]]:
    if value is None:
        return [{}]
    if not isinstance(value, list) or not value:
        raise SweepError(f"cases: expected a non-empty list of mappings, got {_short(value)}")
    return [_overrides(c, f"cases[{i}]") for i, c in enumerate(value)]


def _set(mapping: dict, key: str, value: Any, where: str) -> None:
    """Set dotted `key` in nested `mapping`, creating sections as needed."""
    node = mapping
    parts = key.split(".")
    for i, part in enumerate(parts[:-1]):
        child = node.get(part)
        if child is None:
            child = node[part] = {}
        elif not isinstance(child, dict):
            section = ".".join(parts[: i + 1])
            raise SweepError(f"{where}: {key}={_short(value)}: {section} is not a section "
                             f"(it is {_short(child)})")
        else:
            child = node[part] = dict(child)
        node = child
    node[parts[-1]] = value


def _get(mapping: Mapping, key: str) -> Any:
    node: Any = mapping
    for part in key.split("."):
        node = node.get(part) if isinstance(node, Mapping) else None
    return node


def _short(value: object, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."

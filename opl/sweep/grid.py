"""Sweep files and their cases, as pure functions: a SWEEP.toml dict in, a `Sweep` out; the cases it
expands to; a scene dict with a case's values applied; a case's id; the Pareto front of the figures.

A sweep names one scene (`scene = "panel.toml"`) or several (`scenes = [...]`), and the scene keys it
varies, dotted as `table.key` ("gun.standoff_mm", "part.paint.facing"):
- `[grid]`: each key maps to a list of values; the cases are the product of the lists;
- `[zip]`: keys whose lists (all of one length) are taken element by element, crossed with the grid.
Every scene gets every combination. Nothing here reads a file (`opl.sweep.case.load_sweep` does).
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

from opl.errors import ConfigError

TOP_KEYS = ("scene", "scenes", "grid", "zip")


@dataclass(frozen=True)
class Sweep:
    """A validated sweep file. source: its name in messages; base_dir: the folder its scene paths are
    relative to; scenes: the scene paths as written; grid, zipped: (dotted key, values) in file order."""

    source: str
    base_dir: Path
    scenes: tuple[str, ...]
    grid: tuple[tuple[str, tuple], ...]
    zipped: tuple[tuple[str, tuple], ...]

    @property
    def keys(self) -> tuple[str, ...]:
        """The varied keys: the grid's, then the zip's (the CSV's parameter columns)."""
        return tuple(k for k, _ in self.grid) + tuple(k for k, _ in self.zipped)

    def scene_path(self, scene: str) -> Path:
        path = Path(scene)
        return path if path.is_absolute() else (self.base_dir / path).resolve()


def _shown(value) -> str:
    return json.dumps(value) if isinstance(value, (str, bool, list, dict)) or value is None else str(value)


def _flatten(table: dict, prefix: str = "") -> list[tuple[str, Any]]:
    """A [grid] or [zip] table as (dotted key, value): a quoted key ("gun.standoff_mm") and TOML's own
    dotted key (gun.standoff_mm, a nested table) give the same."""
    out = []
    for key, value in table.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out += _flatten(value, name + ".")
        else:
            out.append((name, value))
    return out


def _varied(data: dict, name: str, source: str) -> tuple[tuple[str, tuple], ...]:
    table = data.get(name, {})
    if not isinstance(table, dict):
        raise ConfigError(f"{source}: [{name}] must be a table of dotted scene keys, got {_shown(table)}")
    out = []
    for key, values in _flatten(table):
        parts = key.split(".")
        if len(parts) < 2 or not all(p.strip() for p in parts):
            raise ConfigError(f"{source}: [{name}] \"{key}\": not a dotted scene key (table.key, e.g. "
                              f"\"gun.standoff_mm\")")
        if not isinstance(values, list) or not values:
            raise ConfigError(f"{source}: [{name}] \"{key}\" = {_shown(values)} must be a non-empty list of values")
        out.append((key, tuple(values)))
    return tuple(out)


def parse_sweep(data: dict, source: str = "sweep.toml", base_dir: Path | str = ".") -> Sweep:
    """Validate a sweep dict (as tomllib returns it); source names the file in messages."""
    for key in data:
        if key not in TOP_KEYS:
            raise ConfigError(f"{source}: {key}: unknown key (known: {', '.join(TOP_KEYS)})")
    if "scene" in data and "scenes" in data:
        raise ConfigError(f"{source}: give either scene or scenes, not both")
    if "scene" in data:
        if not isinstance(data["scene"], str) or not data["scene"].strip():
            raise ConfigError(f"{source}: scene = {_shown(data['scene'])} must be the path of a scene file")
        scenes = (data["scene"],)
    elif "scenes" in data:
        scenes = data["scenes"]
        if (not isinstance(scenes, list) or not scenes
                or not all(isinstance(s, str) and s.strip() for s in scenes)):
            raise ConfigError(f"{source}: scenes = {_shown(scenes)} must be a non-empty list of scene file paths")
        scenes = tuple(scenes)
    else:
        raise ConfigError(f"{source}: no scene (give scene = \"part.toml\" or scenes = [\"a.toml\", ...])")
    grid, zipped = _varied(data, "grid", source), _varied(data, "zip", source)
    keys = [k for k, _ in grid] + [k for k, _ in zipped]
    for i, a in enumerate(keys):
        for b in keys[i + 1:]:
            if a == b:
                raise ConfigError(f"{source}: \"{a}\" is in both [grid] and [zip]")
            if b.startswith(a + ".") or a.startswith(b + "."):
                raise ConfigError(f"{source}: \"{a}\" and \"{b}\": one key is inside the other")
    if zipped and len({len(v) for _, v in zipped}) > 1:
        lengths = ", ".join(f"\"{k}\" has {len(v)}" for k, v in zipped)
        raise ConfigError(f"{source}: [zip] lists must be of one length: {lengths}")
    return Sweep(source, Path(base_dir), scenes, grid, zipped)


def expand(sweep: Sweep) -> list[dict[str, Any]]:
    """The parameter sets, {dotted key: value} in `sweep.keys` order: the grid's product (the last key
    varying fastest) crossed with the zip's rows; [{}] where nothing varies."""
    grid_rows = itertools.product(*(values for _, values in sweep.grid))
    zip_rows = list(zip(*(values for _, values in sweep.zipped))) if sweep.zipped else [()]
    gk, zk = [k for k, _ in sweep.grid], [k for k, _ in sweep.zipped]
    return [dict(zip(gk, g)) | dict(zip(zk, z)) for g in grid_rows for z in zip_rows]


def apply_params(scene_data: dict, params: dict[str, Any]) -> dict:
    """A copy of a scene dict (as tomllib read it) with each dotted key set to its value, tables created
    where missing. Raises ValueError where a key goes through a value that is not a table."""
    data = copy.deepcopy(scene_data)
    for key, value in params.items():
        *tables, leaf = key.split(".")
        node = data
        for i, name in enumerate(tables):
            node = node.setdefault(name, {})
            if not isinstance(node, dict):
                raise ValueError(f"\"{key}\": {'.'.join(tables[:i + 1])} is not a table in the scene")
        node[leaf] = copy.deepcopy(value)
    return data


def unknown_key_prefixes(key: str, scene_source: str) -> list[str]:
    """How `opl.scene`'s loader begins its message when a table or key on the dotted key's path is
    unknown ("panel.toml: [gun] standof_mm: unknown key"), from the top table down."""
    parts = key.split(".")
    out = []
    for i, name in enumerate(parts):
        where = f"[{'.'.join(parts[:i])}] {name}" if i else name
        out.append(f"{scene_source}: {where}: unknown key")
    return out


def case_id(scene_stem: str, params: dict[str, Any], digests: dict[str, str], version: str) -> str:
    """`<scene stem>-<12 hex>`: a hash of the parameters (by key, whatever their order or table), the
    input files' contents (digests: {role: sha256 hex}, e.g. scene, mesh, urdf) and opl's version."""
    text = json.dumps({"params": params, "files": digests, "opl": version}, sort_keys=True,
                      separators=(",", ":"), allow_nan=False)
    stem = "".join(c if c.isalnum() or c in "-_." else "_" for c in scene_stem) or "scene"
    return f"{stem}-{hashlib.sha256(text.encode()).hexdigest()[:12]}"


def pareto_front(cycle_time_s: Sequence[float], within_fraction: Sequence[float]) -> list[int]:
    """Indices of the cases no other case beats (a shorter or equal cycle and a larger or equal film
    within tolerance, better in one), by increasing cycle time."""
    points = sorted(range(len(cycle_time_s)), key=lambda i: (cycle_time_s[i], -within_fraction[i]))
    front, best = [], -float("inf")
    for i in points:
        if within_fraction[i] > best:
            front.append(i)
            best = within_fraction[i]
    return front

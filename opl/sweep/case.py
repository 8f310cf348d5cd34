"""A sweep's cases on disk: reading the sweep file, the cases with their ids, and `run_case`, the one
function every backend runs (a normal `opl run` of one case into its own folder, in one process).

A case's folder is DIR/cases/<case id>/ with a run's usual outputs and, written last and atomically,
`case.json` (CASE_MARKER): a case is finished only where that file names it, so a sweep that was
interrupted or is run again reuses every finished case whose id (inputs) is unchanged.
"""

from __future__ import annotations

import hashlib
import json
import time
import tomllib
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from opl.errors import ConfigError, OplError
from opl.scene import read_toml_file
from opl.sweep.grid import Sweep, apply_params, case_id, expand, parse_sweep, unknown_key_prefixes

#: Written into a case's folder after all its outputs: the case is finished.
CASE_MARKER = "case.json"
#: The figures of a case, in the CSV's order (from its report.json, `figures_of`).
FIGURES = ("within_tolerance_area_fraction", "cycle_time_s", "gun_on_time_s", "sprayed_mm3",
           "transfer_efficiency", "unreachable_strokes_count")


@dataclass(frozen=True)
class CaseTask:
    """One case, complete (picklable, for any backend): the scene file's bytes as hashed, where it was
    (its relative paths resolve there), the values to apply, the folder to write."""

    case_id: str
    scene: str  # as the sweep file names it
    scene_path: str
    scene_bytes: bytes = field(repr=False)
    params: dict[str, Any]
    case_dir: str
    recording: bool = False


@dataclass(frozen=True)
class CaseOutcome:
    """What a case gave: status "ok" or "failed", the one-line error of a failed one, the figures of a
    finished one (FIGURES), its wall time (scene to outputs written, s), whether an earlier sweep ran it
    (reused), and the traceback of a failure that is a bug in OPL."""

    case_id: str
    status: str
    error: str = ""
    figures: dict[str, Any] = field(default_factory=dict)
    wall_s: float | None = None
    reused: bool = False
    bug_traceback: str = ""


def load_sweep(path: str | Path) -> Sweep:
    """Read and check a sweep file (its scenes must exist)."""
    path = Path(path)
    data = read_toml_file(path, "sweep")
    sweep = parse_sweep(data, source=path.name, base_dir=path.resolve().parent)
    for scene in sweep.scenes:
        if not sweep.scene_path(scene).is_file():
            key = "scene" if len(sweep.scenes) == 1 and "scene" in data else "scenes"
            raise ConfigError(f"{sweep.source}: {key} {json.dumps(scene)}: scene file not found "
                              f"({sweep.scene_path(scene)})")
    return sweep


def _digest(path: Path, cache: dict[Path, str]) -> str:
    if path not in cache:
        try:
            cache[path] = hashlib.sha256(path.read_bytes()).hexdigest()
        except OSError:
            cache[path] = "missing"  # the case fails on it, with the loader's message
    return cache[path]


def _input_file(data: dict, table: str, key: str, base_dir: Path) -> Path | None:
    value = data.get(table, {}).get(key) if isinstance(data.get(table), dict) else None
    if not isinstance(value, str):
        return None
    p = Path(value)
    return p if p.is_absolute() else (base_dir / p).resolve()


def plan_cases(sweep: Sweep, out_dir: Path, recording: bool = False) -> list[CaseTask]:
    """Every case of the sweep, in order (scene by scene, then `expand`'s order), with its id: a hash of
    its values, the bytes of its scene, mesh and robot files, and opl's version. A varied key that the
    scene loader does not know (a typo) is an error of the sweep file, not of each case."""
    from opl import __version__

    cache: dict[Path, str] = {}
    tasks, seen = [], set()
    for scene in sweep.scenes:
        path = sweep.scene_path(scene)
        raw = path.read_bytes()
        try:
            data = tomllib.loads(raw.decode())
        except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
            raise ConfigError(f"{sweep.source}: scene {json.dumps(scene)}: not valid TOML ({exc})") from None
        for params in expand(sweep):
            try:
                case_data = apply_params(data, params)
            except ValueError as exc:
                raise ConfigError(f"{sweep.source}: {exc} ({path.name})") from None
            _check_keys(sweep, params, case_data, path)
            files = {"scene": hashlib.sha256(raw).hexdigest()}
            for role, table, key in (("mesh", "part", "mesh"), ("urdf", "robot", "urdf")):
                f = _input_file(case_data, table, key, path.parent)
                if f is not None:
                    files[role] = _digest(f, cache)
            cid = case_id(path.stem, params, files, __version__)
            if cid in seen:
                continue  # the same scene twice: one case
            seen.add(cid)
            tasks.append(CaseTask(cid, scene, str(path), raw, params, str(Path(out_dir) / "cases" / cid),
                                  recording))
    return tasks


def _check_keys(sweep: Sweep, params: dict, case_data: dict, path: Path) -> None:
    from opl.scene import parse_scene

    try:
        parse_scene(case_data, source=path.name, base_dir=path.parent)
    except OplError as exc:
        for key in params:
            if any(str(exc).startswith(p) for p in unknown_key_prefixes(key, path.name)):
                table = "grid" if key in dict(sweep.grid) else "zip"
                raise ConfigError(f"{sweep.source}: [{table}] \"{key}\": the scene has no such key ({exc})") from None


def figures_of(report: dict) -> dict[str, Any]:
    """A case's figures (FIGURES) from its report.json."""
    paint = report["paint"]
    return {
        "within_tolerance_area_fraction": report["thickness"]["within_tolerance_area_fraction"],
        "cycle_time_s": report["cycle_time_s"],
        "gun_on_time_s": report["gun_on_time_s"],
        "sprayed_mm3": paint["sprayed_mm3"],
        "transfer_efficiency": paint["transfer_efficiency"],
        "unreachable_strokes_count": len(report["unreachable_strokes"]),
    }


def finished(task: CaseTask) -> CaseOutcome | None:
    """The outcome of a case an earlier sweep finished (its marker names it and its outputs are there,
    with a recording where this sweep wants one), or None."""
    folder = Path(task.case_dir)
    try:
        marker = json.loads((folder / CASE_MARKER).read_text())
        report = json.loads((folder / "report.json").read_text())
    except (OSError, ValueError):
        return None
    if marker.get("case_id") != task.case_id or (task.recording and not marker.get("recording")):
        return None
    try:
        return CaseOutcome(task.case_id, "ok", figures=figures_of(report), wall_s=marker.get("wall_s"), reused=True)
    except (KeyError, TypeError):
        return None


def case_scene(task: CaseTask):
    """The case's Scene: its scene file's dict with the case's values applied, then validated."""
    from opl.scene import parse_scene

    path = Path(task.scene_path)
    try:
        data = tomllib.loads(task.scene_bytes.decode())
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"{path.name}: not valid TOML ({exc})") from None
    try:
        data = apply_params(data, task.params)
    except ValueError as exc:
        raise ConfigError(f"{path.name}: {exc}") from None
    return parse_scene(data, source=path.name, base_dir=path.parent)


def _one_line(text: str) -> str:
    return " ".join(text.split())


def run_case(task: CaseTask) -> CaseOutcome:
    """Run one case into its folder as `opl run` would, in this process only (no helper, no forked
    writer: the sweep's other workers have the other cores), and write its marker last. Never raises for
    the case's own failure (an OplError, or a bug: the outcome says which); Ctrl-C goes through."""
    from opl import __version__
    from opl.run.outputs import write_json, write_outputs
    from opl.run.pipeline import run_scene
    from opl.workers import Helper

    start = time.perf_counter()
    folder = Path(task.case_dir)
    try:
        (folder / CASE_MARKER).unlink(missing_ok=True)  # rewritten below: until then, not finished
        scene = case_scene(task)
        result = run_scene(scene, show_progress=False, helper=Helper())
        _, report = write_outputs(result, folder, recording=task.recording, helper=None, fork=False)
        wall = time.perf_counter() - start
        write_json(folder / CASE_MARKER, {"case_id": task.case_id, "scene": task.scene, "params": task.params,
                                          "opl_version": __version__, "recording": task.recording,
                                          "wall_s": round(wall, 3)})
        return CaseOutcome(task.case_id, "ok", figures=figures_of(report), wall_s=round(wall, 3))
    except OplError as exc:
        return CaseOutcome(task.case_id, "failed", _one_line(str(exc)), wall_s=round(time.perf_counter() - start, 3))
    except Exception as exc:  # noqa: BLE001 - a bug in OPL fails this case, not the sweep; its traceback is kept
        return CaseOutcome(task.case_id, "failed", _one_line(f"bug in opl: {type(exc).__name__}: {exc}"),
                           wall_s=round(time.perf_counter() - start, 3), bug_traceback=traceback.format_exc())

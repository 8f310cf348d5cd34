"""The gun file that `opl calibrate` writes and a scene reads (`[gun] file = "GUN.toml"`).

It holds one `[gun]` table with exactly the keys a scene's `[gun]` takes (model, its parameters at
standoff_mm, the measured transfer_efficiency if there is one), and a `[fit]` table with the figures and
the stripes the gun came from, which scene loading does not read. The TOML is written here (a flat file:
strings, numbers, booleans, arrays of them, tables and arrays of tables); floats keep Python's shortest
round-trip form, so reading the file gives back the fitted numbers bit for bit.
"""

from __future__ import annotations

import json
import math

from opl.calibration.fit import CalibrationFit, ModelComparison


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)  # a TOML basic string: JSON's escapes are TOML's
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    raise TypeError(f"no TOML form for {type(v).__name__}")


def _plain(v):
    """numpy scalars to Python numbers."""
    if hasattr(v, "item") and not isinstance(v, (list, tuple, str)):
        return v.item()
    return v


def toml_text(tables: dict[str, dict], header: str = "") -> str:
    """TOML for {table name: {key: value}}; a value that is a list of dicts becomes an array of tables
    [[name.key]], None values are left out (TOML has no null)."""
    lines = [f"# {line}" for line in header.splitlines()]
    for name, table in tables.items():
        if lines:
            lines.append("")
        lines.append(f"[{name}]")
        arrays = []
        subtables = []
        for key, value in table.items():
            value = _plain(value)
            if value is None:
                continue
            if isinstance(value, dict):
                subtables.append((key, value))
            elif isinstance(value, (list, tuple)) and value and all(isinstance(x, dict) for x in value):
                arrays.append((key, value))
            else:
                lines.append(f"{key} = {_value(value)}")
        for key, sub in subtables:
            lines += ["", f"[{name}.{key}]"]
            lines += [f"{k} = {_value(_plain(v))}" for k, v in sub.items() if _plain(v) is not None]
        for key, items in arrays:
            for item in items:
                lines += ["", f"[[{name}.{key}]]"]
                lines += [f"{k} = {_value(_plain(v))}" for k, v in item.items() if _plain(v) is not None]
    return "\n".join(lines) + "\n"


def gun_table(fit: CalibrationFit) -> dict:
    """The [gun] table: model, standoff_mm, the parameters, transfer_efficiency (if measured)."""
    if fit.gun is None:
        raise ValueError("the fit does not separate every parameter; there is no gun to write")
    table = {"model": fit.model, "standoff_mm": float(fit.standoff_mm)}
    table.update({k: float(v) for k, v in fit.params.items()})
    if fit.transfer_efficiency is not None:
        table["transfer_efficiency"] = float(fit.transfer_efficiency)
    return table


def gun_file_text(fit: CalibrationFit, source: str, comparison: ModelComparison | None = None) -> str:
    """The whole gun file for a fit of the stripes in `source` (a file name)."""
    fit_table = {
        "source": source,
        "rmse_mm": fit.rmse_mm,
        "r2": fit.r2,
        "aic": fit.aic,
        "bic": fit.bic,
        "readings": fit.readings,
        "fitted_parameters": fit.k,
        "fixed": sorted(fit.fixed),
        "stderr": {k: v for k, v in fit.stderr.items() if v is not None},
        "stripes": [s.as_dict() for s in fit.stripes],
    }
    if comparison is not None:
        fit_table["selected_by"] = comparison.criterion
        fit_table["models"] = comparison.as_dict()
    header = (f"Gun calibrated by `opl calibrate` from {source} ({len(fit.stripes)} stripes, {fit.readings} "
              f"readings).\nA scene uses it with [gun] file = \"<this file>\"; scene loading reads [gun] only.")
    return toml_text({"gun": gun_table(fit), "fit": fit_table}, header)

"""STRIPES.csv, the input of `opl calibrate`: one row per gauge reading across a test stroke.

Columns (any order, a header row first): stripe (an id), x_mm (offset across the stroke from its centre
line), thickness_mm (>= 0), speed_mm_s (> 0), standoff_mm, gun_rotation_deg (0: the gun's long footprint
axis across the stroke, 90: along it), and optionally flow_mm3_s (> 0, the paint flow leaving the gun;
may be left empty on stripes without a measurement). Speed, standoff, rotation and flow are one stroke's:
constant over a stripe's rows. A bad file is a one-line ConfigError naming the file, the line, the
column, the stripe and the value.
"""

from __future__ import annotations

import csv
import math
import os
from pathlib import Path

import numpy as np

from opl.calibration.stripes import Stripe, check_stripes
from opl.errors import ConfigError
from opl.scene import STANDOFF_RANGE_MM

REQUIRED_COLUMNS = ("stripe", "x_mm", "thickness_mm", "speed_mm_s", "standoff_mm", "gun_rotation_deg")
OPTIONAL_COLUMNS = ("flow_mm3_s",)
#: Columns that describe the stroke, constant within a stripe.
STROKE_COLUMNS = ("speed_mm_s", "standoff_mm", "gun_rotation_deg", "flow_mm3_s")


def _number(name: str, line: int, column: str, stripe: str, text: str, *, lo=None, lo_open=False) -> float:
    where = f"{name} line {line} (stripe {stripe}): {column}"
    try:
        value = float(text)
    except ValueError:
        raise ConfigError(f"{where} = {text!r} is not a number") from None
    if not math.isfinite(value):
        raise ConfigError(f"{where} = {text} must be finite")
    if lo is not None and (value <= lo if lo_open else value < lo):
        raise ConfigError(f"{where} = {text} must be {'>' if lo_open else '>='} {lo:g}")
    return value


def read_stripes_csv(path: str | os.PathLike) -> list[Stripe]:
    """The stripes of a STRIPES.csv, in the order they first appear, checked (`check_stripes`)."""
    path = Path(path)
    name = path.name
    try:
        with open(path, newline="", encoding="utf-8-sig") as fh:
            rows = list(csv.reader(fh))
    except FileNotFoundError:
        raise ConfigError(f"{path}: stripes file not found") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: a folder, not a stripes file") from None
    except (UnicodeDecodeError, csv.Error) as exc:
        raise ConfigError(f"{name}: not a CSV text file ({exc})") from None
    rows = [r for r in rows if any(cell.strip() for cell in r)]
    if not rows:
        raise ConfigError(f"{name}: empty (want a header row: {','.join(REQUIRED_COLUMNS)}[,flow_mm3_s])")
    header = [h.strip() for h in rows[0]]
    for column in header:
        if column not in REQUIRED_COLUMNS + OPTIONAL_COLUMNS:
            raise ConfigError(f"{name}: column {column!r} is unknown (known: "
                              f"{', '.join(REQUIRED_COLUMNS + OPTIONAL_COLUMNS)})")
        if header.count(column) > 1:
            raise ConfigError(f"{name}: column {column} appears twice")
    for column in REQUIRED_COLUMNS:
        if column not in header:
            raise ConfigError(f"{name}: column {column} is missing (need {', '.join(REQUIRED_COLUMNS)})")
    at = {c: header.index(c) for c in header}
    if len(rows) == 1:
        raise ConfigError(f"{name}: no readings after the header")
    order: list[str] = []
    readings: dict[str, list[tuple[float, float]]] = {}
    stroke: dict[str, dict[str, tuple[float | None, int]]] = {}
    for line, row in enumerate(rows[1:], start=2):
        if len(row) != len(header):
            raise ConfigError(f"{name} line {line}: {len(row)} fields, the header has {len(header)}")
        sid = row[at["stripe"]].strip()
        if not sid:
            raise ConfigError(f"{name} line {line}: stripe is empty")
        num = lambda c, **kw: _number(name, line, c, sid, row[at[c]].strip(), **kw)  # noqa: E731
        x = num("x_mm")
        t = num("thickness_mm", lo=0.0)
        values = {
            "speed_mm_s": num("speed_mm_s", lo=0.0, lo_open=True),
            "standoff_mm": num("standoff_mm", lo=0.0, lo_open=True),
            "gun_rotation_deg": num("gun_rotation_deg"),
            "flow_mm3_s": (num("flow_mm3_s", lo=0.0, lo_open=True)
                           if "flow_mm3_s" in at and row[at["flow_mm3_s"]].strip() else None),
        }
        h = values["standoff_mm"]
        if not STANDOFF_RANGE_MM[0] <= h <= STANDOFF_RANGE_MM[1]:
            raise ConfigError(f"{name} line {line} (stripe {sid}): standoff_mm = {h:g} must be between "
                              f"{STANDOFF_RANGE_MM[0]:g} and {STANDOFF_RANGE_MM[1]:g} mm")
        if sid not in readings:
            order.append(sid)
            readings[sid] = []
            stroke[sid] = {c: (v, line) for c, v in values.items()}
        else:
            for c, v in values.items():
                first, first_line = stroke[sid][c]
                if v != first:
                    shown = lambda u: "empty" if u is None else f"{u:g}"  # noqa: E731
                    raise ConfigError(f"{name} line {line} (stripe {sid}): {c} = {shown(v)}, but line {first_line} "
                                      f"has {shown(first)}: a stripe is one stroke, its {c} one value")
        readings[sid].append((x, t))
    stripes = []
    for sid in order:
        xt = np.array(readings[sid], dtype=float)
        v = {c: val for c, (val, _) in stroke[sid].items()}
        stripes.append(Stripe(name=sid, x_mm=xt[:, 0], thickness_mm=xt[:, 1], speed_mm_s=v["speed_mm_s"],
                              standoff_mm=v["standoff_mm"], rotation_rad=math.radians(v["gun_rotation_deg"]),
                              flow_mm3_s=v["flow_mm3_s"]))
    check_stripes(stripes, name)
    return stripes


def write_stripes_csv(path: str | os.PathLike, stripes: list[Stripe]) -> Path:
    """Write stripes as a STRIPES.csv (atomically; flow_mm3_s only if some stripe has one)."""
    from opl.io.atomic import atomic_open

    flow = any(s.flow_mm3_s is not None for s in stripes)
    path = Path(path)
    with atomic_open(path, "w", newline="") as fh:
        fh.write(",".join(REQUIRED_COLUMNS + (OPTIONAL_COLUMNS if flow else ())) + "\n")
        for s in stripes:
            tail = "" if not flow else "," + ("" if s.flow_mm3_s is None else repr(float(s.flow_mm3_s)))
            for x, t in zip(s.x_mm.tolist(), s.thickness_mm.tolist()):
                fh.write(f"{s.name},{x!r},{t!r},{float(s.speed_mm_s)!r},{float(s.standoff_mm)!r},"
                         f"{s.rotation_deg!r}{tail}\n")
    return path

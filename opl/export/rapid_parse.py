"""A parser for the RAPID that `opl.export.rapid` writes (one MODULE; PERS tooldata, CONST speeddata,
PROCs of MoveL / PaintL / MoveAbsJ / SetDO / SetBrush / ConfJ / ConfL / procedure calls), independent of
the writer: it reads the text back into targets, speeds and gun switches in the order `main` runs them.
Anything outside that subset is a ConfigError naming the file and line.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

from opl.errors import ConfigError

_NUMBER = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")
_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]*")


@dataclass(frozen=True)
class Move:
    """One motion instruction. kind: "MoveL", "PaintL" or "MoveAbsJ"; target: the robtarget
    ([[x,y,z],[q1..q4],[cf1,cf4,cf6,cfx],[eax]]) or jointtarget ([[j1..j6 deg],[eax]]) as nested lists;
    speed: the speeddata's name; time_s: its \\T, speed_mm_s: its \\V (the tcp speed; None without);
    zone: "fine" or a zone name; line: 1-based."""

    kind: str
    target: list
    speed: str
    time_s: float | None
    speed_mm_s: float | None
    zone: str
    tool: str
    line: int


@dataclass(frozen=True)
class GunSwitch:
    """SetDO signal, value (value 0/1) or SetBrush n (signal "brush", value n: 0 is off)."""

    signal: str
    value: int
    line: int


@dataclass
class RapidModule:
    """name; tools {name: tooldata as nested lists}; speeds {name: [v_tcp, v_ori, v_leax, v_reax]};
    procs {name: [Move | GunSwitch | ("call", name) | ("conf", "ConfL", bool)]}."""

    name: str
    tools: dict = field(default_factory=dict)
    speeds: dict = field(default_factory=dict)
    procs: dict = field(default_factory=dict)

    def run_order(self) -> list:
        """The Moves and GunSwitches in the order main runs them (calls expanded)."""
        out: list = []

        def expand(name: str, depth: int) -> None:
            if depth > 16 or name not in self.procs:
                raise ConfigError(f"module {self.name}: PROC {name} called but not defined (or calls nest too deep)")
            for item in self.procs[name]:
                if isinstance(item, tuple) and item[0] == "call":
                    expand(item[1], depth + 1)
                elif isinstance(item, (Move, GunSwitch)):
                    out.append(item)

        expand("main", 0)
        return out


def parse_aggregate(text: str, where: str) -> tuple[list, str]:
    """Parse one RAPID aggregate `[...]` (numbers, TRUE/FALSE, nested) at the start of text; returns
    (value, the rest of text)."""
    pos = 0

    def skip() -> None:
        nonlocal pos
        while pos < len(text) and text[pos] in " \t":
            pos += 1

    def value():
        nonlocal pos
        skip()
        if pos < len(text) and text[pos] == "[":
            pos += 1
            items = []
            skip()
            if pos < len(text) and text[pos] == "]":
                pos += 1
                return items
            while True:
                items.append(value())
                skip()
                if pos < len(text) and text[pos] == ",":
                    pos += 1
                    continue
                if pos < len(text) and text[pos] == "]":
                    pos += 1
                    return items
                raise ConfigError(f"{where}: expected ',' or ']' at {text[pos:pos + 12]!r}")
        for word, v in (("TRUE", True), ("FALSE", False)):
            if text.startswith(word, pos):
                pos += len(word)
                return v
        m = _NUMBER.match(text, pos)
        if not m:
            raise ConfigError(f"{where}: expected a number at {text[pos:pos + 12]!r}")
        pos = m.end()
        return float(m.group())

    v = value()
    return v, text[pos:]


def _args(rest: str, where: str) -> list[tuple[str, dict]]:
    """The comma-separated arguments after a target: [(argument, {switch: value})]."""
    out = []
    for part in rest.split(","):
        part = part.strip()
        if not part:
            continue
        bits = part.split("\\")
        switches = {}
        for b in bits[1:]:
            key, _, val = b.partition(":=")
            switches[key.strip()] = val.strip() if val else True
        out.append((bits[0].strip(), switches))
    return out


def _move(kind: str, body: str, where: str, line: int) -> Move:
    target, rest = parse_aggregate(body, where)
    rest = rest.strip()
    if rest.startswith("\\NoEOffs"):
        rest = rest[len("\\NoEOffs"):]
    if not rest.startswith(","):
        raise ConfigError(f"{where}: {kind} wants a target, then ', speed, zone, tool'")
    args = _args(rest[1:], where)
    if len(args) != 3:
        raise ConfigError(f"{where}: {kind} has {len(args)} arguments after its target, want 3 (speed, zone, tool)")
    (speed, sw), (zone, _), (tool, _) = args
    values = {}
    for key in ("T", "V"):
        try:
            values[key] = None if key not in sw else float(sw[key])
        except (TypeError, ValueError):
            raise ConfigError(f"{where}: \\{key}:={sw[key]!r} is not a number") from None
    if not _NAME.fullmatch(speed) or not _NAME.fullmatch(zone) or not _NAME.fullmatch(tool):
        raise ConfigError(f"{where}: speed, zone and tool must be names, got {speed!r}, {zone!r}, {tool!r}")
    return Move(kind, target, speed, values["T"], values["V"], zone, tool, line)


def parse_rapid(text: str, source: str = "<rapid>") -> RapidModule:
    """Parse a module's text; source names it in errors."""
    module: RapidModule | None = None
    proc: list | None = None
    ended = False
    for n, raw in enumerate(text.splitlines(), start=1):
        where = f"{source}:{n}"
        line = raw.split("!", 1)[0].strip()
        if not line:
            continue
        if ended:
            raise ConfigError(f"{where}: text after ENDMODULE")
        if module is None:
            m = re.fullmatch(r"MODULE\s+([A-Za-z][A-Za-z0-9_]*)", line)
            if not m:
                raise ConfigError(f"{where}: expected 'MODULE name', got {line[:40]!r}")
            module = RapidModule(m.group(1))
            continue
        if line == "ENDMODULE":
            if proc is not None:
                raise ConfigError(f"{where}: ENDMODULE inside a PROC")
            ended = True
            continue
        m = re.fullmatch(r"PROC\s+([A-Za-z][A-Za-z0-9_]*)\(\)", line)
        if m:
            if proc is not None:
                raise ConfigError(f"{where}: PROC inside a PROC")
            proc = module.procs.setdefault(m.group(1), [])
            continue
        if line == "ENDPROC":
            if proc is None:
                raise ConfigError(f"{where}: ENDPROC without PROC")
            proc = None
            continue
        if not line.endswith(";"):
            raise ConfigError(f"{where}: statement without ';': {line[:40]!r}")
        stmt = line[:-1].strip()
        if proc is None:
            m = re.fullmatch(r"(PERS|CONST)\s+(tooldata|speeddata)\s+([A-Za-z][A-Za-z0-9_]*)\s*:=\s*(.*)", stmt)
            if not m:
                raise ConfigError(f"{where}: only PERS tooldata and CONST speeddata are expected outside PROCs")
            value, rest = parse_aggregate(m.group(4), where)
            if rest.strip():
                raise ConfigError(f"{where}: unexpected {rest.strip()[:20]!r} after the value")
            (module.tools if m.group(2) == "tooldata" else module.speeds)[m.group(3)] = value
            continue
        word = _NAME.match(stmt)
        if not word:
            raise ConfigError(f"{where}: not an instruction: {stmt[:40]!r}")
        name, body = word.group(), stmt[word.end():].strip()
        if name in ("MoveL", "PaintL", "MoveAbsJ"):
            proc.append(_move(name, body, where, n))
        elif name in ("SetDO", "SetBrush"):
            parts = [p.strip() for p in body.split(",")]
            try:
                if name == "SetDO" and len(parts) == 2 and _NAME.fullmatch(parts[0]):
                    proc.append(GunSwitch(parts[0], int(parts[1]), n))
                elif name == "SetBrush" and len(parts) == 1:
                    proc.append(GunSwitch("brush", int(parts[0]), n))
                else:
                    raise ValueError
            except ValueError:
                raise ConfigError(f"{where}: {name} {body!r}: want 'SetDO signal, 0|1' or 'SetBrush n'") from None
        elif name in ("ConfJ", "ConfL") and body in ("\\On", "\\Off"):
            proc.append(("conf", name, body == "\\On"))
        elif not body:
            proc.append(("call", name))
        else:
            raise ConfigError(f"{where}: instruction {name!r} is not in the subset opl writes")
    if module is None or not ended:
        raise ConfigError(f"{source}: no complete MODULE ... ENDMODULE")
    if "main" not in module.procs:
        raise ConfigError(f"{source}: no PROC main()")
    return module


def read_rapid(path) -> RapidModule:
    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read ({exc})") from None
    return parse_rapid(text, str(path))

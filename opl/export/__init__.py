"""Robot programs from a run: program.json (the run's strokes and transitions, written by `opl run`) and
one writer per controller language behind `opl export` (`FORMATS`: format name -> writer module).

A writer module has `SUFFIX` (the file name's ending), `Options` (a frozen dataclass of its options,
checked on construction) and `write(program, robot, out_dir, options) -> Path`; `opl export` passes the
options its command line names (`--gun-style`, `--gun-signal`, `--brush`).
"""

from __future__ import annotations

#: `opl export --format NAME`: the module under opl.export that writes it.
FORMATS = {"rapid": "opl.export.rapid"}

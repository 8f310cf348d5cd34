"""A STEP AP214 file written out entity by entity: a 100 x 60 x 20 box with a cylindrical boss (radius
15, height 15) on its top, centred, as one closed B-rep solid in a given length unit.

`python -m tests.planning.step_box` (from the repository root) rewrites tests/data/box_boss.step, the
committed copy in millimetres; the tests also write it in inches to see the unit taken from the file.
The closed forms the tests hold the tessellation to: extents 100 x 60 x 35, area
2 (100 x 60 + 100 x 20 + 60 x 20) + 2 pi r h, volume 100 x 60 x 20 + pi r^2 h (in the file's unit).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

BOX = (100.0, 60.0, 20.0)
BOSS_CENTRE = (50.0, 30.0)
BOSS_RADIUS = 15.0
BOSS_HEIGHT = 15.0
DATA = Path(__file__).resolve().parents[1] / "data" / "box_boss.step"


def closed_forms() -> dict:
    (a, b, c), r, h = BOX, BOSS_RADIUS, BOSS_HEIGHT
    return {"extents": (a, b, c + h), "area": 2 * (a * b + a * c + b * c) + 2 * math.pi * r * h,
            "volume": a * b * c + math.pi * r * r * h}


class _Writer:
    def __init__(self):
        self.lines: list[str] = []

    def add(self, text: str) -> str:
        self.lines.append(text)
        ref = f"#{len(self.lines)}"
        self.lines[-1] = f"{ref}={text};"
        return ref

    def point(self, p) -> str:
        return self.add("CARTESIAN_POINT('',({}))".format(",".join(f"{x:.6f}" for x in p)))

    def direction(self, d) -> str:
        return self.add("DIRECTION('',({}))".format(",".join(f"{x:.6f}" for x in d)))

    def placement(self, origin, axis, ref) -> str:
        return self.add(f"AXIS2_PLACEMENT_3D('',{self.point(origin)},{self.direction(axis)},{self.direction(ref)})")


def _units(w: _Writer, unit: str) -> str:
    """The length unit entity: millimetres, or inches as a conversion from millimetres."""
    mm = w.add("( LENGTH_UNIT() NAMED_UNIT(*) SI_UNIT(.MILLI.,.METRE.) )")
    if unit == "mm":
        return mm
    if unit != "inch":
        raise ValueError(f"unit {unit!r}: want 'mm' or 'inch'")
    dims = w.add("DIMENSIONAL_EXPONENTS(1.,0.,0.,0.,0.,0.,0.)")
    measure = w.add(f"LENGTH_MEASURE_WITH_UNIT(LENGTH_MEASURE(25.4),{mm})")
    return w.add(f"( CONVERSION_BASED_UNIT('INCH',{measure}) LENGTH_UNIT() NAMED_UNIT({dims}) )")


def box_boss_step(unit: str = "mm") -> str:
    """The STEP file's text (module docstring); coordinates are in `unit` ("mm" or "inch")."""
    w = _Writer()
    app = w.add("APPLICATION_CONTEXT('core data for automotive mechanical design processes')")
    w.add(f"APPLICATION_PROTOCOL_DEFINITION('international standard','automotive_design',2000,{app})")
    pc = w.add(f"PRODUCT_CONTEXT('',{app},'mechanical')")
    product = w.add(f"PRODUCT('box_boss','box_boss','',({pc}))")
    formation = w.add(f"PRODUCT_DEFINITION_FORMATION('','',{product})")
    pdc = w.add(f"PRODUCT_DEFINITION_CONTEXT('part definition',{app},'design')")
    definition = w.add(f"PRODUCT_DEFINITION('design','',{formation},{pdc})")
    shape = w.add(f"PRODUCT_DEFINITION_SHAPE('','',{definition})")
    length = _units(w, unit)
    angle = w.add("( NAMED_UNIT(*) PLANE_ANGLE_UNIT() SI_UNIT($,.RADIAN.) )")
    solid_angle = w.add("( NAMED_UNIT(*) SI_UNIT($,.STERADIAN.) SOLID_ANGLE_UNIT() )")
    uncertainty = w.add(f"UNCERTAINTY_MEASURE_WITH_UNIT(LENGTH_MEASURE(1.E-07),{length},'distance_accuracy_value',"
                        "'confusion accuracy')")
    context = w.add(f"( GEOMETRIC_REPRESENTATION_CONTEXT(3) GLOBAL_UNCERTAINTY_ASSIGNED_CONTEXT(({uncertainty})) "
                    f"GLOBAL_UNIT_ASSIGNED_CONTEXT(({length},{angle},{solid_angle})) "
                    "REPRESENTATION_CONTEXT('Context #1','3D Context with UNIT and UNCERTAINTY') )")

    a, b, c = BOX
    cx, cy = BOSS_CENTRE
    r, h = BOSS_RADIUS, BOSS_HEIGHT
    corners = {(i, j, k): (a * i, b * j, c * k) for i in (0, 1) for j in (0, 1) for k in (0, 1)}
    vertex = {key: w.add(f"VERTEX_POINT('',{w.point(p)})") for key, p in corners.items()}
    edges: dict[tuple, str] = {}

    def line_edge(p, q) -> tuple[str, bool]:
        """The edge between corners p and q (made once), and whether it runs p -> q."""
        key = (min(p, q), max(p, q))
        if key not in edges:
            s, e = np.asarray(corners[key[0]]), np.asarray(corners[key[1]])
            d = e - s
            vec = w.add(f"VECTOR('',{w.direction(d / np.linalg.norm(d))},{np.linalg.norm(d):.6f})")
            line = w.add(f"LINE('',{w.point(s)},{vec})")
            edges[key] = w.add(f"EDGE_CURVE('',{vertex[key[0]]},{vertex[key[1]]},{line},.T.)")
        return edges[key], key[0] == p

    def loop(parts) -> str:
        oriented = [w.add(f"ORIENTED_EDGE('',*,*,{e},{'.T.' if sense else '.F.'})") for e, sense in parts]
        return w.add("EDGE_LOOP('',({}))".format(",".join(oriented)))

    def plane_face(corner_keys, normal, ref, inner=None) -> str:
        """A planar face bounded by the corners' polygon, turned counter-clockwise about its normal."""
        pts = np.array([corners[k] for k in corner_keys])
        newell = np.cross(pts - pts.mean(axis=0), np.roll(pts, -1, axis=0) - pts.mean(axis=0)).sum(axis=0)
        keys = list(corner_keys) if newell @ np.asarray(normal) > 0 else list(corner_keys)[::-1]
        outer = loop([line_edge(p, q) for p, q in zip(keys, keys[1:] + keys[:1])])
        bounds = [w.add(f"FACE_OUTER_BOUND('',{outer},.T.)")]
        if inner is not None:
            bounds.append(w.add(f"FACE_BOUND('',{loop(inner)},.T.)"))
        surface = w.add(f"PLANE('',{w.placement(pts[0], normal, ref)})")
        return w.add("ADVANCED_FACE('',({}),{},.T.)".format(",".join(bounds), surface))

    # the boss: two circles about +z (counter-clockwise from +x) joined by a seam line at x = cx + r
    seam_low, seam_high = (cx + r, cy, c), (cx + r, cy, c + h)
    v_low = w.add(f"VERTEX_POINT('',{w.point(seam_low)})")
    v_high = w.add(f"VERTEX_POINT('',{w.point(seam_high)})")
    circles = []
    for z, v in ((c, v_low), (c + h, v_high)):
        circle = w.add(f"CIRCLE('',{w.placement((cx, cy, z), (0, 0, 1), (1, 0, 0))},{r:.6f})")
        circles.append(w.add(f"EDGE_CURVE('',{v},{v},{circle},.T.)"))
    seam_vec = w.add(f"VECTOR('',{w.direction((0, 0, 1))},{h:.6f})")
    seam_line = w.add(f"LINE('',{w.point(seam_low)},{seam_vec})")
    seam = w.add(f"EDGE_CURVE('',{v_low},{v_high},{seam_line},.T.)")

    faces = [
        plane_face([(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)], (0, 0, -1), (1, 0, 0)),
        plane_face([(0, 0, 1), (1, 0, 1), (1, 1, 1), (0, 1, 1)], (0, 0, 1), (1, 0, 0),
                   inner=[(circles[0], False)]),  # the boss's foot: a hole, clockwise about the normal
        plane_face([(0, 0, 0), (1, 0, 0), (1, 0, 1), (0, 0, 1)], (0, -1, 0), (1, 0, 0)),
        plane_face([(0, 1, 0), (1, 1, 0), (1, 1, 1), (0, 1, 1)], (0, 1, 0), (1, 0, 0)),
        plane_face([(0, 0, 0), (0, 1, 0), (0, 1, 1), (0, 0, 1)], (-1, 0, 0), (0, 1, 0)),
        plane_face([(1, 0, 0), (1, 1, 0), (1, 1, 1), (1, 0, 1)], (1, 0, 0), (0, 1, 0)),
    ]
    top_loop = loop([(circles[1], True)])
    top_plane = w.add(f"PLANE('',{w.placement((cx, cy, c + h), (0, 0, 1), (1, 0, 0))})")
    faces.append(w.add("ADVANCED_FACE('',(" + w.add(f"FACE_OUTER_BOUND('',{top_loop},.T.)") + f"),{top_plane},.T.)"))
    # the side, counter-clockwise in (angle, height): along the foot, up the seam, back along the top, down
    side_loop = loop([(circles[0], True), (seam, True), (circles[1], False), (seam, False)])
    cylinder = w.add(f"CYLINDRICAL_SURFACE('',{w.placement((cx, cy, c), (0, 0, 1), (1, 0, 0))},{r:.6f})")
    faces.append(w.add("ADVANCED_FACE('',(" + w.add(f"FACE_OUTER_BOUND('',{side_loop},.T.)") + f"),{cylinder},.T.)"))

    shell = w.add("CLOSED_SHELL('',({}))".format(",".join(faces)))
    brep = w.add(f"MANIFOLD_SOLID_BREP('box_boss',{shell})")
    origin = w.placement((0, 0, 0), (0, 0, 1), (1, 0, 0))
    rep = w.add(f"ADVANCED_BREP_SHAPE_REPRESENTATION('',({origin},{brep}),{context})")
    w.add(f"SHAPE_DEFINITION_REPRESENTATION({shape},{rep})")
    header = ("ISO-10303-21;\nHEADER;\nFILE_DESCRIPTION(('box with a cylindrical boss, for the tests'),'2;1');\n"
              "FILE_NAME('box_boss.step','2000-01-01T00:00:00',(''),(''),'opl tests','opl tests','');\n"
              "FILE_SCHEMA(('AUTOMOTIVE_DESIGN { 1 0 10303 214 1 1 1 1 }'));\nENDSEC;\nDATA;\n")
    return header + "\n".join(w.lines) + "\nENDSEC;\nEND-ISO-10303-21;\n"


if __name__ == "__main__":
    DATA.parent.mkdir(parents=True, exist_ok=True)
    DATA.write_text(box_boss_step("mm"))
    print(f"wrote {DATA}")

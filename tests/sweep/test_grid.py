"""The sweep file's cases and ids, as pure functions: the grid's product, the zip crossed with it, dotted
keys applied to a scene dict, ids that change exactly when an input does, the Pareto front."""

import hashlib
import itertools
import tomllib

import numpy as np
import pytest

from opl.errors import ConfigError
from opl.sweep.grid import apply_params, case_id, expand, pareto_front, parse_sweep


def sweep(text: str):
    return parse_sweep(tomllib.loads(text), "s.toml")


def test_the_grid_is_the_product_with_the_last_key_fastest():
    s = sweep('scene = "a.toml"\n[grid]\n"gun.standoff_mm" = [180.0, 220.0]\n"coating.target_mm" = [0.8, 0.9, 1.0]\n')
    cases = expand(s)
    assert s.keys == ("gun.standoff_mm", "coating.target_mm")
    assert cases == [{"gun.standoff_mm": g, "coating.target_mm": c}
                     for g, c in itertools.product([180.0, 220.0], [0.8, 0.9, 1.0])]


def test_the_zip_goes_element_by_element_crossed_with_the_grid():
    s = sweep('scenes = ["a.toml", "b.toml"]\n[grid]\n"gun.standoff_mm" = [180, 220]\n'
              '[zip]\n"coating.target_mm" = [0.8, 0.9]\n"coating.tolerance" = [0.1, 0.2]\n')
    assert s.scenes == ("a.toml", "b.toml")
    assert expand(s) == [
        {"gun.standoff_mm": 180, "coating.target_mm": 0.8, "coating.tolerance": 0.1},
        {"gun.standoff_mm": 180, "coating.target_mm": 0.9, "coating.tolerance": 0.2},
        {"gun.standoff_mm": 220, "coating.target_mm": 0.8, "coating.tolerance": 0.1},
        {"gun.standoff_mm": 220, "coating.target_mm": 0.9, "coating.tolerance": 0.2},
    ]


def test_toml_dotted_keys_and_quoted_keys_are_the_same_key():
    quoted = sweep('scene = "a.toml"\n[grid]\n"gun.standoff_mm" = [1, 2]\n"part.paint.facing" = ["+x"]\n')
    dotted = sweep('scene = "a.toml"\n[grid]\ngun.standoff_mm = [1, 2]\npart.paint.facing = ["+x"]\n')
    assert quoted.grid == dotted.grid


def test_nothing_varied_is_one_case_per_scene():
    assert expand(sweep('scene = "a.toml"\n')) == [{}]


def test_values_go_into_a_copy_of_the_scene_tables_made_where_missing():
    scene = {"name": "p", "gun": {"preset": "x", "standoff_mm": 200.0}}
    out = apply_params(scene, {"gun.standoff_mm": 180.0, "part.paint.facing": "+x", "planning.seed": 4})
    assert out == {"name": "p", "gun": {"preset": "x", "standoff_mm": 180.0}, "part": {"paint": {"facing": "+x"}},
                   "planning": {"seed": 4}}
    assert scene["gun"]["standoff_mm"] == 200.0  # the scene's own dict is left as it was
    with pytest.raises(ValueError, match="name is not a table"):
        apply_params(scene, {"name.x": 1})


@pytest.mark.parametrize("text, needle", [
    ('[grid]\n"gun.standoff_mm" = [1]\n', "no scene"),
    ('scene = "a.toml"\nscenes = ["b.toml"]\n', "either scene or scenes"),
    ('scenes = []\n', "scenes = [] must be a non-empty list"),
    ('scene = 3\n', "scene = 3 must be the path"),
    ('scene = "a.toml"\nrepeat = 2\n', "repeat: unknown key"),
    ('scene = "a.toml"\ngrid = 3\n', "[grid] must be a table"),
    ('scene = "a.toml"\n[grid]\nstandoff_mm = [1, 2]\n', '"standoff_mm": not a dotted scene key'),
    ('scene = "a.toml"\n[grid]\n"gun.standoff_mm" = 200.0\n', '"gun.standoff_mm" = 200.0 must be a non-empty list'),
    ('scene = "a.toml"\n[grid]\n"gun.standoff_mm" = []\n', "must be a non-empty list"),
    ('scene = "a.toml"\n[zip]\n"gun.standoff_mm" = [1, 2]\n"coating.target_mm" = [0.9]\n',
     '[zip] lists must be of one length: "gun.standoff_mm" has 2, "coating.target_mm" has 1'),
    ('scene = "a.toml"\n[grid]\n"gun.standoff_mm" = [1]\n[zip]\n"gun.standoff_mm" = [2]\n', "in both [grid] and [zip]"),
    ('scene = "a.toml"\n[grid]\n"part.paint" = [{}]\n"part.paint.facing" = ["+x"]\n', "one key is inside the other"),
])
def test_a_bad_sweep_says_where(text, needle):
    with pytest.raises(ConfigError) as err:
        sweep(text)
    assert str(err.value).startswith("s.toml: ")
    assert needle in str(err.value)


FILES = {"scene": "a" * 64, "mesh": "b" * 64}


def test_the_id_is_stable_and_does_not_depend_on_the_keys_order():
    one = case_id("panel", {"gun.standoff_mm": 180.0, "coating.target_mm": 0.9}, FILES, "0.1.0")
    again = case_id("panel", {"coating.target_mm": 0.9, "gun.standoff_mm": 180.0}, dict(FILES), "0.1.0")
    assert one == again
    assert one.startswith("panel-") and len(one) == len("panel-") + 12
    # the hash's input is this canonical JSON: it must not drift between versions of this code, or every
    # earlier sweep's cases would be run again
    text = '{"files":{"mesh":"%s","scene":"%s"},"opl":"0","params":{"gun.standoff_mm":180.0}}' % ("b" * 64, "a" * 64)
    expected = hashlib.sha256(text.encode()).hexdigest()[:12]
    assert case_id("panel", {"gun.standoff_mm": 180.0}, FILES, "0") == f"panel-{expected}"


@pytest.mark.parametrize("params, files, version", [
    ({"gun.standoff_mm": 220.0, "coating.target_mm": 0.9}, FILES, "0.1.0"),  # another value
    ({"gun.standoff_mm": 180, "coating.target_mm": 0.9}, FILES, "0.1.0"),  # an int is not the float
    ({"gun.standoff_mm": 180.0}, FILES, "0.1.0"),  # a key fewer
    ({"gun.standoff_mm": 180.0, "coating.target_mm": 0.9}, FILES | {"mesh": "c" * 64}, "0.1.0"),  # the mesh
    ({"gun.standoff_mm": 180.0, "coating.target_mm": 0.9}, FILES | {"scene": "c" * 64}, "0.1.0"),  # the scene
    ({"gun.standoff_mm": 180.0, "coating.target_mm": 0.9}, FILES, "0.2.0"),  # opl's version
])
def test_the_id_changes_with_every_input(params, files, version):
    base = case_id("panel", {"gun.standoff_mm": 180.0, "coating.target_mm": 0.9}, FILES, "0.1.0")
    assert case_id("panel", params, files, version) != base


def test_the_id_keeps_to_file_name_characters():
    assert case_id("my part/v2", {}, {}, "0").startswith("my_part_v2-")


def test_the_pareto_front_is_what_no_other_point_beats():
    rng = np.random.default_rng(5)
    for n in (1, 2, 7, 40):
        t = np.round(rng.uniform(10, 20, n), 1).tolist()  # rounded: ties in both figures occur
        w = np.round(rng.uniform(0.5, 1.0, n), 2).tolist()
        front = pareto_front(t, w)
        dominated = {i for i in range(n) for j in range(n)
                     if t[j] <= t[i] and w[j] >= w[i] and (t[j] < t[i] or w[j] > w[i])}
        assert set(front) <= set(range(n)) - dominated
        # every undominated point is on the front, or equal to one that is
        for i in set(range(n)) - dominated:
            assert any((t[i], w[i]) == (t[j], w[j]) for j in front)
        assert [t[i] for i in front] == sorted(t[i] for i in front)


def test_the_readmes_sweep_file_has_16_cases_on_the_shipped_scenes(tmp_path):
    """The README's example sweep, on the shipped scenes: every key is one the scenes have."""
    import json
    import re
    from pathlib import Path

    from opl.sweep.case import load_sweep, plan_cases

    root = Path(__file__).resolve().parents[2]
    m = re.search(r"<!-- sweep-example -->\n```toml\n(.*?)```", (root / "README.md").read_text(), re.S)
    assert m, "README.md has no sweep-example block"
    text = re.sub(r'"(\w+\.toml)"', lambda f: json.dumps(str(root / "scenes" / f.group(1))), m.group(1))
    path = tmp_path / "sweep.toml"  # as if beside the shipped scenes
    path.write_text(text)
    tasks = plan_cases(load_sweep(path), tmp_path)
    assert len(tasks) == 16 and len({t.case_id for t in tasks}) == 16
    assert {Path(t.scene).name for t in tasks} == {"panel.toml", "seat.toml"}
    assert tasks[1].params == {"gun.standoff_mm": 180.0, "coating.target_mm": 0.8, "planning.seed": 1,
                               "planning.spacing_tolerance": 0.04}

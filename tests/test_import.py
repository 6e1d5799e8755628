"""Importing user meshes (OBJ / STL / PLY / GLB) into a private user library, and the bad-file errors."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sbgrasp.assets.importer import MeshImportError, guess_units, import_mesh

REPO = Path(__file__).resolve().parents[1]


def _box(extents):
    import trimesh

    return trimesh.creation.box(extents=extents)


def _load_in_pybullet(urdf):
    from sbgrasp.sim.world import World

    with World() as w:
        pb = w.pb
        body = w.load_urdf(urdf, (0, 0, 0.2), flags=pb.URDF_USE_INERTIA_FROM_FILE)
        return pb.getDynamicsInfo(body, -1)[0]


def test_box_in_millimetres_as_stl(user_library, tmp_path):
    from sbgrasp.catalogue import load_catalogue

    path = tmp_path / "box_mm.stl"
    _box([100.0, 60.0, 50.0]).export(path)
    rep = import_mesh(path, "mm_box")
    assert rep.units == "mm" and rep.units_guessed
    assert np.allclose(sorted(rep.bbox_m), [0.05, 0.06, 0.1], atol=1e-6)
    assert rep.mass_from_density and rep.mass_kg == pytest.approx(500.0 * 0.1 * 0.06 * 0.05, rel=1e-3)
    assert rep.folder.parent == user_library
    cat = load_catalogue()
    info = cat.get("mm_box")
    assert info.split == "user" and info.scale_class == "large"
    assert len(info.stable_poses) >= 3
    assert _load_in_pybullet(info.urdf_path) == pytest.approx(rep.mass_kg)
    assert "mm_box" not in load_catalogue(include_user=False)


def test_open_mesh_obj_is_repaired(user_library, tmp_path):
    import trimesh

    box = _box([0.05, 0.04, 0.03])
    faces = box.faces[2:]  # drop one side (two triangles): an open box
    open_box = trimesh.Trimesh(box.vertices, faces, process=False)
    assert not open_box.is_watertight
    path = tmp_path / "open_box.obj"
    open_box.export(path)
    rep = import_mesh(path, "open_box", mass_kg=0.1, units="m")
    assert any("boundary" in r or "holes" in r for r in rep.repairs), rep.repairs
    assert rep.volume_m3 == pytest.approx(0.05 * 0.04 * 0.03, rel=1e-3)
    assert not rep.warnings or all("replaced the existing" not in w for w in rep.warnings)
    meta = json.loads((rep.folder / "meta.json").read_text())
    assert meta["mass_kg"] == pytest.approx(0.1)


def test_ply_in_centimetres_with_scale(user_library, tmp_path):
    import trimesh

    path = tmp_path / "ball.ply"
    trimesh.creation.icosphere(subdivisions=2, radius=3.0).export(path)  # 6 cm ball in cm
    rep = import_mesh(path, "ply_ball", scale=0.5, friction=0.9)
    assert rep.units == "cm"
    assert max(rep.bbox_m) == pytest.approx(0.03, rel=0.01)
    meta = json.loads((rep.folder / "meta.json").read_text())
    assert meta["friction"] == 0.9 and meta["split"] == "user"


def test_glb_concave_mesh_gets_coacd_hulls(user_library, tmp_path):
    import trimesh

    # an L-shaped bracket (concave), metres, as GLB
    a = _box([0.08, 0.02, 0.02])
    b = _box([0.02, 0.06, 0.02])
    b.apply_translation([-0.03, 0.03, 0.0])
    L = trimesh.boolean.union([a, b], engine="manifold")
    path = tmp_path / "bracket.glb"
    L.export(path)
    rep = import_mesh(path, "bracket", mass_kg=0.05)
    assert rep.units == "m"
    assert rep.n_hulls >= 2
    assert 0.95 <= rep.collision_volume_ratio <= 1.15
    assert rep.scale_class == "GDS"  # 20 mm bars, 80 x 60 mm overall


def test_units_guess():
    assert guess_units(0.2)[0] == "m"
    assert guess_units(15.0)[0] == "cm"
    assert guess_units(150.0)[0] == "mm"


@pytest.mark.parametrize("content,msg", [
    (b"", "empty"),
    (bytes(np.random.default_rng(0).integers(0, 256, 3000, dtype=np.uint8)), "could not read|no triangle"),
], ids=["empty", "garbage"])
def test_bad_files(user_library, tmp_path, content, msg):
    path = tmp_path / "bad.stl"
    path.write_bytes(content)
    with pytest.raises(MeshImportError, match=msg):
        import_mesh(path, "bad")


def test_garbage_obj_and_ply(user_library, tmp_path):
    for suffix in (".obj", ".ply", ".glb"):
        path = tmp_path / f"junk{suffix}"
        path.write_bytes(b"\x00\x01garbage\xff" * 50)
        with pytest.raises(MeshImportError):
            import_mesh(path, "junk")


def test_flat_zero_volume_mesh(user_library, tmp_path):
    path = tmp_path / "flat.obj"
    path.write_text("v 0 0 0\nv 0.1 0 0\nv 0.1 0.1 0\nv 0 0.1 0\nv 0.05 0.05 0\n"
                    "f 1 2 5\nf 2 3 5\nf 3 4 5\nf 4 1 5\n")
    with pytest.raises(MeshImportError, match="flat|volume|degenerate"):
        import_mesh(path, "flat")


def test_other_errors(user_library, tmp_path):
    with pytest.raises(MeshImportError, match="not found"):
        import_mesh(tmp_path / "missing.stl", "missing")
    txt = tmp_path / "notes.txt"
    txt.write_text("hello")
    with pytest.raises(MeshImportError, match="unsupported"):
        import_mesh(txt, "notes")
    path = tmp_path / "b.stl"
    _box([0.03, 0.03, 0.03]).export(path)
    with pytest.raises(MeshImportError, match="invalid object name"):
        import_mesh(path, "../evil")
    with pytest.raises(MeshImportError, match="mass"):
        import_mesh(path, "b", mass_kg=-1.0)


def test_name_clash_with_shipped_object(user_library, tmp_path, shipped_catalogue):
    path = tmp_path / "m.stl"
    _box([0.03, 0.03, 0.03]).export(path)
    with pytest.raises(MeshImportError, match="shipped"):
        import_mesh(path, "mug")
    assert not (user_library / "mug").exists()


def test_import_command(user_library, tmp_path, capsys):
    from sbgrasp.assets.commands import register

    path = tmp_path / "cmd_box.stl"
    _box([30.0, 20.0, 10.0]).export(path)  # mm
    parser = argparse.ArgumentParser()
    register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["assets", "import", str(path), "--name", "cmd_box", "--mass", "0.02"])
    assert args.func(args) == 0
    out = capsys.readouterr().out
    assert "units: mm (guessed" in out and "cmd_box" in out
    args = parser.parse_args(["assets", "list", "--json", "--split", "user"])
    assert args.func(args) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["name"] for r in rows] == ["cmd_box"]
    assert set(rows[0]) >= {"name", "family", "scale_class", "split", "bbox_m", "mass_kg", "urdf"}
    assert rows[0]["mass_kg"] == pytest.approx(0.02)


def test_cli_list_and_bad_import(user_library, tmp_path, shipped_catalogue):
    env = dict(os.environ, SBGRASP_USER_LIBRARY=str(user_library))
    out = subprocess.run([sys.executable, "-m", "sbgrasp.cli", "assets", "list", "--json", "--scale-class", "GSS"],
                         capture_output=True, text=True, cwd=REPO, env=env)
    assert out.returncode == 0, out.stderr
    rows = json.loads(out.stdout)
    assert rows and all(r["scale_class"] == "GSS" for r in rows)
    empty = tmp_path / "empty.obj"
    empty.write_text("")
    out = subprocess.run([sys.executable, "-m", "sbgrasp.cli", "assets", "import", str(empty), "--name", "e"],
                         capture_output=True, text=True, cwd=REPO, env=env)
    assert out.returncode != 0 and "empty file" in out.stderr


def test_voxel_remesh_fallback():
    from sbgrasp.assets.importer import voxel_remesh

    box = _box([0.05, 0.04, 0.03])
    out = voxel_remesh(box)
    assert out.is_watertight
    assert out.volume == pytest.approx(box.volume, rel=0.1)


def test_broken_user_entry_is_skipped(user_library, tmp_path):
    from sbgrasp.catalogue import load_catalogue

    bad = user_library / "broken"
    bad.mkdir(parents=True)
    (bad / "meta.json").write_text("{not json")
    with pytest.warns(UserWarning, match="broken"):
        cat = load_catalogue()
    assert "broken" not in cat


# ----------------------------------------------------------------------------- bad geometry, collision volume


def _write_obj(path, vertices, faces):
    lines = [f"v {float(x)!r} {float(y)!r} {float(z)!r}" for x, y, z in np.asarray(vertices, dtype=np.float64)]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in np.asarray(faces)]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_all_nan_mesh_says_non_finite(user_library, tmp_path):
    box = _box([0.05, 0.04, 0.03])
    path = _write_obj(tmp_path / "nan.obj", np.full_like(box.vertices, np.nan), box.faces)
    with pytest.raises(MeshImportError, match="all 8 vertices are non-finite"):
        import_mesh(path, "nan_box")
    assert not (user_library / "nan_box").exists()


def test_a_few_non_finite_vertices_are_dropped_with_a_warning(user_library, tmp_path):
    box = _box([0.05, 0.04, 0.03])
    v = box.vertices.copy()
    v[0] = [np.inf, 0.0, np.nan]
    rep = import_mesh(_write_obj(tmp_path / "inf.obj", v, box.faces), "inf_box", units="m")
    assert any("dropped 1 non-finite" in r for r in rep.repairs), rep.repairs
    assert any("non-finite" in w and "triangles dropped" in w for w in rep.warnings), rep.warnings
    assert max(rep.bbox_m) == pytest.approx(0.05, rel=1e-3)


def test_stray_vertex_at_1e30_is_named_not_called_flat(user_library, tmp_path):
    box = _box([0.05, 0.04, 0.03])
    v = box.vertices.copy()
    v[3] = [1e30, 0.0, 0.0]
    path = _write_obj(tmp_path / "huge.obj", v, box.faces)
    for units in ("auto", "m"):
        with pytest.raises(MeshImportError, match="absurd size") as exc:
            import_mesh(path, "huge_box", units=units)
        msg = str(exc.value)
        assert "flat" not in msg and "1 vertex(es) lie absurdly far" in msg and "1e+30" in msg, msg


def test_absurd_sizes_in_metres(user_library, tmp_path):
    path = tmp_path / "big.stl"
    _box([150.0, 100.0, 80.0]).export(path)  # a 150 mm box, declared in metres: 150 m
    with pytest.raises(MeshImportError, match=r"absurd size, largest extent 150 m .*check --units"):
        import_mesh(path, "big", units="m")
    import_mesh(path, "big", mass_kg=0.2)  # the same file, units guessed (mm): fine
    tiny = tmp_path / "tiny.stl"
    _box([5e-6, 4e-6, 3e-6]).export(tiny)
    with pytest.raises(MeshImportError, match=r"absurd size, largest extent 5e-06 m"):
        import_mesh(tiny, "tiny", units="m")


def test_overflowing_coordinates(user_library, tmp_path):
    box = _box([0.05, 0.04, 0.03])
    v = box.vertices.copy()
    v[0], v[7] = [-1.5e308, 0, 0], [1.5e308, 0, 0]  # the extent overflows float64
    with pytest.raises(MeshImportError, match="absurd size.*beyond floating point range"):
        import_mesh(_write_obj(tmp_path / "overflow.obj", v, box.faces), "overflow")


def test_unreferenced_stray_vertex_does_not_skew_the_unit_guess(user_library, tmp_path):
    import trimesh

    box = _box([0.05, 0.04, 0.03])
    v = np.vstack([box.vertices, [[500.0, 0.0, 0.0]]])  # referenced by no triangle
    path = tmp_path / "unref.ply"  # (trimesh's OBJ reader drops unreferenced vertices; PLY keeps them)
    trimesh.Trimesh(v, box.faces, process=False).export(path)
    rep = import_mesh(path, "unref_box")
    assert rep.units == "m" and max(rep.bbox_m) == pytest.approx(0.05, rel=1e-3)
    assert any("no triangle uses" in r for r in rep.repairs), rep.repairs


def test_validate_mesh_index_errors():
    from types import SimpleNamespace

    from sbgrasp.assets.importer import validate_mesh

    box = _box([0.05, 0.04, 0.03])
    faces = box.faces.copy()
    faces[0, 0] = 99
    with pytest.raises(MeshImportError, match="outside 0..7"):
        validate_mesh(SimpleNamespace(vertices=box.vertices, faces=faces), "bad.obj")
    with pytest.raises(MeshImportError, match="no triangles"):
        validate_mesh(SimpleNamespace(vertices=box.vertices, faces=np.zeros((0, 3), int)), "none.obj")
    v = box.vertices.copy()
    v[:7] = np.nan  # one finite vertex: no triangle has three finite corners
    with pytest.raises(MeshImportError, match="every triangle uses one"):
        validate_mesh(SimpleNamespace(vertices=v, faces=box.faces), "half.obj")


def test_flat_message_names_the_thickness(user_library, tmp_path):
    path = tmp_path / "sheet.obj"
    _write_obj(path, [[0, 0, 0], [0.1, 0, 0], [0.1, 0.1, 0], [0, 0.1, 0], [0.05, 0.05, 1e-9]],
               [[0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4], [0, 2, 1], [0, 3, 2]])
    with pytest.raises(MeshImportError, match=r"flat: its thinnest principal extent is .* x its largest \(100 mm\)"):
        import_mesh(path, "sheet", units="m")


@pytest.mark.parametrize("ratio,expect", [
    (1.41, "1.41x the mesh volume"), (1.18, "1.18x the mesh volume"), (0.8, "only 0.80x"),
    (1.11, None), (0.97, None), (1.0, None),
])
def test_collision_ratio_warning(ratio, expect):
    from sbgrasp.assets.importer import collision_ratio_warning

    w = collision_ratio_warning(ratio)
    if expect is None:
        assert w is None
    else:
        assert expect in w and "--collision fine" in w
        assert "--coacd-threshold" in collision_ratio_warning(ratio, "fine")


def test_coacd_settings_presets_and_validation():
    from sbgrasp.assets.hulls import COACD_SETTINGS
    from sbgrasp.assets.importer import FINE_COACD_SETTINGS, coacd_settings_for

    assert coacd_settings_for() == COACD_SETTINGS
    fine = coacd_settings_for("fine")
    assert fine == {**COACD_SETTINGS, **FINE_COACD_SETTINGS}
    assert fine["threshold"] < COACD_SETTINGS["threshold"]
    assert fine["preprocess_resolution"] > COACD_SETTINGS["preprocess_resolution"]
    assert coacd_settings_for("fine", {"threshold": 0.01})["threshold"] == 0.01
    assert coacd_settings_for(overrides={"max_convex_hull": 32.0})["max_convex_hull"] == 32
    for bad, msg in [({"threshold": 0.0}, "0.01-1"), ({"threshold": "low"}, "expected a float"),
                     ({"nope": 1}, "unknown CoACD setting"), ({"preprocess_resolution": 1000}, "20-200"),
                     ({"max_convex_hull": 2.5}, "expected a int"), ({"threshold": float("nan")}, "expected")]:
        with pytest.raises(MeshImportError, match=msg):
            coacd_settings_for(overrides=bad)
    with pytest.raises(MeshImportError, match="unknown collision preset"):
        coacd_settings_for("coarse")


def _bracket():
    import trimesh

    a = _box([0.08, 0.02, 0.02])
    b = _box([0.02, 0.06, 0.02])
    b.apply_translation([-0.03, 0.03, 0.0])
    return trimesh.boolean.union([a, b], engine="manifold")


def test_fat_decomposition_warns_with_the_ratio(user_library, tmp_path, monkeypatch, capsys):
    """A decomposition much fatter than the mesh (here: its convex hull, no CoACD run) is reported."""
    import sbgrasp.assets.build as build
    from sbgrasp.assets.importer import FINE_COACD_SETTINGS

    seen = []

    def hull_only(tm, settings, pieces=None, **kw):
        seen.append(dict(settings))
        h = tm.convex_hull
        return [(np.asarray(h.vertices), np.asarray(h.faces))], {"pieces": 1, "coacd_calls": 1, "fallbacks": []}

    monkeypatch.setattr(build, "convex_decomposition", hull_only)
    path = tmp_path / "bracket.stl"
    L = _bracket()
    L.export(path)
    ratio = L.convex_hull.volume / L.volume
    assert ratio > 1.3
    rep = import_mesh(path, "fat_bracket", mass_kg=0.05, log=print)
    assert rep.collision_volume_ratio == pytest.approx(ratio, rel=1e-3)
    w = [w for w in rep.warnings if "collision hulls are" in w]
    assert len(w) == 1 and f"{ratio:.2f}x the mesh volume" in w[0] and "--collision fine" in w[0]
    out = capsys.readouterr().out
    assert "WARNING: collision hulls are" in out and "collision (default)" in out
    meta = json.loads((rep.folder / "meta.json").read_text())
    assert meta["source"]["warnings"] == rep.warnings and meta["source"]["collision"] == "default"
    assert seen[-1]["threshold"] == 0.05
    # the fine preset reaches CoACD (and is recorded), and an override on top of it
    rep = import_mesh(path, "fat_bracket", mass_kg=0.05, collision="fine", coacd_settings={"threshold": 0.03})
    assert seen[-1] == {**build.COACD_SETTINGS, **FINE_COACD_SETTINGS, "threshold": 0.03}
    meta = json.loads((rep.folder / "meta.json").read_text())
    assert meta["collision"]["settings"]["preprocess_resolution"] == FINE_COACD_SETTINGS["preprocess_resolution"]
    assert meta["source"]["collision"] == "fine"
    assert any("--coacd-threshold" in w for w in rep.warnings)


def test_import_command_collision_options(monkeypatch):
    import sbgrasp.assets.importer as importer
    from sbgrasp.assets.commands import register

    calls = []
    monkeypatch.setattr(importer, "import_mesh", lambda *a, **kw: calls.append(kw))
    parser = argparse.ArgumentParser()
    register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["assets", "import", "m.stl", "--name", "m"])
    assert args.func(args) == 0
    assert calls[-1]["collision"] == "default" and calls[-1]["coacd_settings"] is None
    args = parser.parse_args(["assets", "import", "m.stl", "--name", "m", "--collision", "fine",
                              "--coacd-threshold", "0.03"])
    assert args.func(args) == 0
    assert calls[-1]["collision"] == "fine" and calls[-1]["coacd_settings"] == {"threshold": 0.03}


@pytest.mark.slow
def test_fine_collision_on_a_scissor_like_part(user_library, tmp_path):
    """A ring handle with a 2 mm blade (real CoACD, about 25 s). Measured (coacd 1.0.14): the library's
    settings give 1.17x the mesh volume (the real YCB scissors: 1.18x), the fine preset 1.07x; when
    CoACD remeshes the input (what it does to meshes it finds non-manifold, e.g. scans) the blade
    inflates to 2.09x, and the fine preset's finer remeshing brings that to 1.43x."""
    import trimesh

    from sbgrasp.assets.importer import COLLISION_RATIO_RANGE

    ring = trimesh.creation.torus(0.015, 0.003, major_sections=40, minor_sections=12)
    blade = _box([0.12, 0.006, 0.002])
    blade.apply_translation([0.075, 0.0, 0.0])
    path = tmp_path / "scissor.stl"
    trimesh.boolean.union([ring, blade], engine="manifold").export(path)

    def warned(rep):
        return any("collision hulls are" in w and f"{rep.collision_volume_ratio:.2f}x" in w for w in rep.warnings)

    lo, hi = COLLISION_RATIO_RANGE
    coarse = import_mesh(path, "scissor", mass_kg=0.05)
    fine = import_mesh(path, "scissor", mass_kg=0.05, collision="fine")
    assert fine.collision_volume_ratio < coarse.collision_volume_ratio - 0.05
    assert lo <= fine.collision_volume_ratio <= hi and not warned(fine), fine.warnings
    assert warned(coarse) == (coarse.collision_volume_ratio > hi)
    force_remesh = {"preprocess_mode": "on"}
    coarse = import_mesh(path, "scissor", mass_kg=0.05, coacd_settings=force_remesh)
    assert coarse.collision_volume_ratio > 1.5 and warned(coarse), coarse.warnings
    fine = import_mesh(path, "scissor", mass_kg=0.05, collision="fine", coacd_settings=force_remesh)
    assert fine.collision_volume_ratio < coarse.collision_volume_ratio - 0.3


def test_trials_layer_does_not_import_gymnasium_and_the_envs_still_register():
    """``import sbgrasp.trials`` leaves gymnasium out; importing gymnasium afterwards (or before)
    still finds the sbgrasp environments registered."""
    import subprocess
    import sys

    code = ("import sys, sbgrasp.trials, sbgrasp.trials.stats, sbgrasp.trials.compare\n"
            "assert 'gymnasium' not in sys.modules, 'sbgrasp.trials imported gymnasium'\n"
            "import gymnasium\n"
            "assert 'sbgrasp/ClutterGrasp-v0' in gymnasium.registry\n"
            "assert 'sbgrasp/IsolatedGrasp-v0' in gymnasium.registry\n")
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, timeout=120)
    before = "import gymnasium, sbgrasp\nassert 'sbgrasp/IsolatedGrasp-v0' in gymnasium.registry\n"
    subprocess.run([sys.executable, "-c", before], check=True, capture_output=True, timeout=120)

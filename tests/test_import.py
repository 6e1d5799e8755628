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
    from sbgrasp.assets.catalogue import load_catalogue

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


@pytest.mark.skipif(not (REPO / "sbgrasp" / "cli.py").is_file(), reason="no sbgrasp.cli yet")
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
    from sbgrasp.assets.catalogue import load_catalogue

    bad = user_library / "broken"
    bad.mkdir(parents=True)
    (bad / "meta.json").write_text("{not json")
    with pytest.warns(UserWarning, match="broken"):
        cat = load_catalogue()
    assert "broken" not in cat

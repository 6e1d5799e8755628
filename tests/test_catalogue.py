"""The shipped object library: catalogue API, metadata consistency, manifest, shapes, collision."""

from __future__ import annotations

import json
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from sbgrasp.catalogue import (
    Catalogue, ObjectInfo, StablePose, UnknownObjectError, load_catalogue, read_manifest,
)

REPO = Path(__file__).resolve().parents[1]


def _read_obj(path):
    from sbgrasp.assets.meshes import read_obj_parts

    return read_obj_parts(path)


def _visual_mesh(info):
    import trimesh

    (v, f), = _read_obj(info.visual_mesh_path)
    return trimesh.Trimesh(v, f, process=False)


# --------------------------------------------------------------------------- API


def test_catalogue_import_is_cheap():
    code = ("import sys, sbgrasp.catalogue, sbgrasp.assets, sbgrasp.assets.commands; "
            "print([m for m in ('trimesh', 'open3d', 'coacd', 'pybullet', 'manifold3d', 'torch', 'scipy') if m in sys.modules])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, check=True)
    assert out.stdout.strip().splitlines()[-1] == "[]"


def test_counts_and_classes(shipped_catalogue):
    canon = shipped_catalogue.select(canonical_only=True)
    by_class = {c: [o for o in canon if o.scale_class == c] for c in ("GSS", "GDS", "large")}
    assert len(by_class["GSS"]) >= 10
    assert len(by_class["GDS"]) >= 20
    assert len(by_class["large"]) >= 5
    assert 90 <= len(shipped_catalogue) <= 160
    for o in shipped_catalogue:
        assert o.scale_class in ("GSS", "GDS", "large")
        assert o.split in ("seen", "similar", "novel")
        assert o.ycb_name[:3].isdigit(), o.ycb_name


def test_names_and_splits(shipped_catalogue):
    fams: dict[str, list[ObjectInfo]] = {}
    for o in shipped_catalogue:
        fams.setdefault(o.family, []).append(o)
    novel = []
    for fam, objs in fams.items():
        canon = [o for o in objs if o.canonical]
        assert len(canon) == 1 and canon[0].name == fam
        variants = sorted(o.name for o in objs if not o.canonical)
        assert variants and all(v.startswith(fam + "_v") for v in variants)
        splits = {o.split for o in objs}
        if "novel" in splits:
            assert splits == {"novel"}, fam
            novel.append(canon[0])
        else:
            assert canon[0].split == "seen"
            assert all(o.split == "similar" for o in objs if not o.canonical)
    frac = len(novel) / len(fams)
    assert 0.18 <= frac <= 0.27, frac
    assert {o.scale_class for o in novel} == {"GSS", "GDS", "large"}


def test_unknown_object_error(shipped_catalogue):
    with pytest.raises(UnknownObjectError) as exc:
        shipped_catalogue.get("mugg")
    assert isinstance(exc.value, KeyError)
    assert "mug" in str(exc.value) and "did you mean" in str(exc.value)
    assert "mug" in exc.value.suggestions
    with pytest.raises(KeyError):
        shipped_catalogue.get("no_such_thing_at_all")


def test_lookup_filters_and_dict(shipped_catalogue):
    names = shipped_catalogue.names()
    assert names == sorted(names) and len(names) == len(shipped_catalogue)
    gss = shipped_catalogue.names(scale_class="GSS")
    assert gss and all(shipped_catalogue.get(n).scale_class == "GSS" for n in gss)
    seen_gds = shipped_catalogue.names(scale_class="GDS", split="seen")
    assert all(shipped_catalogue.get(n).split == "seen" for n in seen_gds)
    sel = shipped_catalogue.select(scale_classes=["GSS", "GDS"], splits=["seen"], canonical_only=True)
    assert [o.name for o in sel] == sorted(o.name for o in sel)
    assert "mug" in shipped_catalogue and "mugg" not in shipped_catalogue
    assert sum(1 for _ in shipped_catalogue) == len(shipped_catalogue)
    with pytest.raises(ValueError):
        shipped_catalogue.names(scale_class="huge")
    d = shipped_catalogue.get("mug").to_dict()
    json.dumps(d)
    assert isinstance(d["urdf_path"], str) and d["canonical"] is True
    assert isinstance(shipped_catalogue.get("mug").stable_poses[0], StablePose)


def test_catalogue_constructors_keep_working():
    info = ObjectInfo("x", "x", "", "GSS", "seen", (0.01, 0.01, 0.01), 0.01, 1e-6, 0.8,
                      Path("a.urdf"), Path("v.obj"), Path("c.obj"), (StablePose((0, 0, 0, 1), 0.005, 1.0),))
    assert info.canonical is True
    cat = Catalogue([info])
    assert cat.names() == ["x"] and len(cat) == 1


def test_load_catalogue_is_cached(shipped_catalogue):
    assert load_catalogue(include_user=False) is load_catalogue(include_user=False)


# --------------------------------------------------------------------------- files and metadata


def test_meta_consistent_with_files(shipped_catalogue):
    for o in shipped_catalogue:
        for p in (o.urdf_path, o.visual_mesh_path, o.collision_mesh_path):
            assert p.is_file(), p
        mesh = _visual_mesh(o)
        assert mesh.is_watertight and mesh.is_winding_consistent, o.name
        assert np.allclose(mesh.extents, o.bbox_m, atol=2e-5), (o.name, mesh.extents, o.bbox_m)
        lo, hi = mesh.bounds
        assert np.allclose((lo + hi) / 2, 0, atol=2e-5), f"{o.name}: origin is not the bbox centre"
        assert mesh.volume == pytest.approx(o.volume_m3, rel=0.01), o.name
        assert len(mesh.faces) <= 5000
        root = ET.parse(o.urdf_path).getroot()
        link = root.find("link")
        assert float(link.find("inertial/mass").get("value")) == pytest.approx(o.mass_kg, rel=1e-6)
        assert float(link.find("contact/lateral_friction").get("value")) == pytest.approx(o.friction)
        meshes = [m.get("filename") for m in link.iter("mesh")]
        assert meshes == ["visual.obj", "collision.obj"], meshes  # relative paths
        meta = json.loads((o.folder / "meta.json").read_text())
        com = np.asarray(meta["com_m"])
        assert np.all(np.abs(com) <= np.asarray(o.bbox_m) / 2 + 1e-6), o.name
        xyz = [float(x) for x in link.find("inertial/origin").get("xyz").split()]
        assert np.allclose(xyz, com, atol=1e-8)


def test_mass_matches_spec(shipped_catalogue):
    from sbgrasp.assets.families import FAMILY_BY_NAME

    for o in shipped_catalogue:
        fam = FAMILY_BY_NAME[o.family]
        if o.canonical:
            assert o.mass_kg == pytest.approx(fam.mass_g / 1000.0, rel=1e-6), o.name
        else:
            assert 0.4 * fam.mass_g / 1000 < o.mass_kg < 2.0 * fam.mass_g / 1000, o.name
        if o.canonical:  # canonical sizes follow the real object's box (same sorted extents within 15 %)
            ratio = np.sort(o.bbox_m) * 1000 / np.sort(fam.bbox_mm)
            assert np.all((ratio > 0.8) & (ratio < 1.2)), (o.name, ratio)


def test_inertia_plausible(shipped_catalogue):
    for o in shipped_catalogue:
        meta = json.loads((o.folder / "meta.json").read_text())
        I = np.asarray(meta["inertia_kg_m2"])
        assert np.allclose(I, I.T)
        ev = np.sort(np.linalg.eigvalsh(I))
        assert ev[0] > 0, o.name
        assert ev[0] + ev[1] >= ev[2] * (1 - 1e-6), f"{o.name}: principal moments break the triangle inequality"
        # bounded by the inertia of the bounding box filled with the whole mass about its corner
        ext = np.asarray(o.bbox_m)
        assert ev[2] < o.mass_kg * float(np.sum(ext ** 2)), o.name


def test_stable_poses_touch_the_plane(shipped_catalogue):
    from scipy.spatial.transform import Rotation

    for o in shipped_catalogue:
        poses = o.stable_poses
        assert len(poses) >= 3, o.name
        probs = [p.probability for p in poses]
        assert probs == sorted(probs, reverse=True) and sum(probs) <= 1.0 + 1e-4 and min(probs) > 0
        parts = _read_obj(o.collision_mesh_path)
        pts = np.vstack([v for v, _ in parts])
        for p in poses:
            q = np.asarray(p.quat_xyzw)
            assert abs(np.linalg.norm(q) - 1) < 1e-5
            z = (Rotation.from_quat(q).as_matrix() @ pts.T)[2]
            assert p.z_m == pytest.approx(-z.min(), abs=5e-5), o.name


def test_manifest_checksums(shipped_catalogue):
    from sbgrasp.assets.manifest import verify_manifest

    manifest = read_manifest()
    assert manifest, "manifest.json missing"
    assert verify_manifest() == []
    assert {o["name"] for o in manifest["objects"]} == set(shipped_catalogue.names())
    for key in ("seed", "generator_version", "build_settings", "build", "novel_families"):
        assert key in manifest
    assert manifest["build_settings"]["coacd"]["threshold"] > 0
    assert manifest["build"]["total_time_s"] > 0
    for o in manifest["objects"]:
        assert set(o["files"]) == {"visual.obj", "collision.obj", "model.urdf", "meta.json"}


def test_library_is_small(shipped_catalogue):
    from sbgrasp.paths import objects_dir

    total = sum(p.stat().st_size for p in objects_dir().rglob("*") if p.is_file())
    assert total < 25e6, f"library is {total / 1e6:.1f} MB"


# --------------------------------------------------------------------------- shapes


def test_mug_has_a_handle(shipped_catalogue):
    for name in shipped_catalogue.names():
        o = shipped_catalogue.get(name)
        if o.family != "mug":
            continue
        mesh = _visual_mesh(o)
        genus = (2 - mesh.euler_number) // 2
        assert genus >= 1, f"{name} has no through-hole (genus {genus})"
        # rays along y beside the body (the handle sticks out along +x): in some column a ray passes
        # freely between two rays that hit the handle -- the finger hole
        lo, hi = mesh.bounds
        found = False
        for x in np.linspace(hi[0] - 0.02, hi[0] - 0.002, 10):
            zs = np.linspace(lo[2], hi[2], 41)
            hits = [len(mesh.ray.intersects_location([[x, lo[1] - 0.1, z]], [[0, 1, 0]])[0]) > 0 for z in zs]
            idx = [i for i, h in enumerate(hits) if h]
            if idx and any(not hits[i] for i in range(idx[0], idx[-1])):
                found = True
                break
        assert found, f"{name}: no opening between handle and body"


def _width_profile(mesh, axis, fracs):
    lo, hi = mesh.bounds
    out = []
    for f in fracs:
        origin = np.zeros(3)
        origin[axis] = lo[axis] + f * (hi[axis] - lo[axis])
        normal = np.zeros(3)
        normal[axis] = 1
        sec = mesh.section(plane_origin=origin, plane_normal=normal)
        if sec is None:
            out.append(0.0)
            continue
        others = [a for a in range(3) if a != axis]
        out.append(float(np.max(np.ptp(sec.vertices[:, others], axis=0))))
    return out


def test_bottles_have_a_cap(shipped_catalogue):
    for name in ("mustard_bottle", "bleach_cleanser", "mustard_bottle_v1"):
        mesh = _visual_mesh(shipped_catalogue.get(name))
        body, top = _width_profile(mesh, 2, [0.45, 0.95])
        assert top < 0.5 * body, f"{name}: top width {top:.3f} vs body {body:.3f}"


def test_fork_has_tines(shipped_catalogue):
    for name in shipped_catalogue.names():
        o = shipped_catalogue.get(name)
        if o.family != "fork":
            continue
        mesh = _visual_mesh(o)
        lo, hi = mesh.bounds
        best = 0
        for f in (0.06, 0.94):
            x = lo[0] + f * (hi[0] - lo[0])
            sec = mesh.section(plane_origin=[x, 0, 0], plane_normal=[1, 0, 0])
            if sec is not None:
                best = max(best, len(sec.discrete))
        assert best >= 3, f"{name}: {best} cross-section pieces at the tine end"


def test_thin_objects_stay_thin(shipped_catalogue):
    for name, max_mm in (("key", 3.3), ("knife", 17.0), ("sponge", 21.0), ("scissors", 16.0)):
        o = shipped_catalogue.get(name)
        assert min(o.bbox_m) * 1000 <= max_mm


# --------------------------------------------------------------------------- collision


def test_collision_volume_near_mesh_volume(shipped_catalogue):
    import manifold3d as mf

    bad = []
    for o in shipped_catalogue:
        parts = _read_obj(o.collision_mesh_path)
        meta = json.loads((o.folder / "meta.json").read_text())
        assert len(parts) == meta["collision"]["n_hulls"]
        hulls = [mf.Manifold.hull_points(v) for v, _ in parts]
        vol = mf.Manifold.batch_boolean(hulls, mf.OpType.Add).volume()
        ratio = vol / o.volume_m3
        if not (0.9 <= ratio <= 1.2):
            bad.append(f"{o.name}: collision / mesh volume {ratio:.3f}")
        # every hull is convex and inside the object's box (plus a small tolerance)
        pts = np.vstack([v for v, _ in parts])
        assert np.all(np.abs(pts) <= np.asarray(o.bbox_m) / 2 + 2e-3), o.name
    assert not bad, "\n".join(bad)


def test_thin_collision_keeps_thickness(shipped_catalogue):
    """Thin objects: the collision shape stays thin (no hull fills the space next to the blade / plate)."""
    for name in ("key", "knife", "sponge", "spatula", "scissors", "spoon"):
        o = shipped_catalogue.get(name)
        meta = json.loads((o.folder / "meta.json").read_text())
        assert meta["collision"]["volume_ratio"] <= 1.15, (name, meta["collision"]["volume_ratio"])


# --------------------------------------------------------------------------- determinism


def _rebuild_matches_manifest(tmp_path, names):
    from sbgrasp.assets.build import build_library
    from sbgrasp.assets.manifest import file_checksums

    build_library(only=names, out_root=tmp_path, log=lambda s: None)
    shipped = {o["name"]: o["files"] for o in read_manifest()["objects"]}
    for n in names:
        assert file_checksums(tmp_path / n) == shipped[n], f"{n}: rebuild differs from the shipped files"


def test_rebuild_is_deterministic_quick(tmp_path, shipped_catalogue):
    _rebuild_matches_manifest(tmp_path, ["sugar_box", "dice_v1"])


@pytest.mark.slow
def test_rebuild_is_deterministic(tmp_path, shipped_catalogue):
    _rebuild_matches_manifest(tmp_path, ["key", "mug_v2", "scissors", "bowl_v1"])

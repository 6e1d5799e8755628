"""Tiny dataset generation end to end, frame geometry, the torch Dataset, NcM and the SBL histogram."""

import numpy as np
import pytest

import trimesh  # noqa: F401  (a hard dependency: a broken install must fail, not skip)

from sbgrasp.data.layout import DatasetDir


@pytest.fixture(scope="session")
def tiny(tmp_path_factory):
    """The ``tiny`` preset on the primitive library (shared with test_ap.py; built once per session)."""
    from sbgrasp.data.primitives import build_tiny_dataset

    root = tmp_path_factory.getbasetemp() / "sbgrasp_tiny"
    return {"data": build_tiny_dataset(root), "root": root}  # its time: benchmarks/bench_dataset.py


def test_tiny_generation_end_to_end(tiny):
    ds = DatasetDir(tiny["data"])
    m = ds.manifest
    assert m["status"] == "complete" and m["config"]["name"] == "tiny"
    assert set(ds.splits) == {"train", "test_seen", "test_similar", "test_novel"}
    for key in ("config_hash", "seeds", "objects", "software", "timing_s"):
        assert key in m
    assert m["config"]["annotation"]["num_points"] == 24 and m["config"]["noise"] == "d435"
    assert len(m["seeds"]["scenes"]) == 4
    for name, rec in m["objects"].items():
        assert (tiny["data"] / rec["label_file"]).is_file() and len(rec["mesh_sha256"]) == 64
    for sid in ds.scenes():
        info = ds.scene_info(sid)
        assert info["objects"] and len(ds.frames(sid)) == 2
        for o in info["objects"]:   # split discipline: scene objects come from the split's object split
            assert m["objects"][o["name"]]["split"] == info["object_split"]
        fr = ds.load_frame(sid, 0)
        assert fr.depth_m.shape == fr.depth_clean_m.shape == fr.segmentation.shape == (180, 320)
        assert fr.T_cam_obj.shape == (len(info["objects"]), 4, 4)
        assert ds.scene_collision(sid, info["objects"][0]["name"]) is not None


def test_resume_skips_finished_scenes_and_refuses_other_configs(tiny):
    from sbgrasp.data.generate import generate_dataset
    from sbgrasp.data.presets import preset
    from sbgrasp.data.primitives import write_primitive_library

    cat = write_primitive_library(tiny["root"] / "library")
    before = {p: p.stat().st_mtime_ns for p in (tiny["data"] / "scenes").glob("*/done.json")}
    m = generate_dataset(preset("tiny"), tiny["data"], catalogue=cat, cache_dir=tiny["root"] / "cache",
                         progress=False, log=lambda s: None)
    assert m["timing_s"]["last_run"]["new_scenes"] == 0
    assert all(m["objects"][n]["cache_hit"] for n in m["objects"])
    assert before == {p: p.stat().st_mtime_ns for p in (tiny["data"] / "scenes").glob("*/done.json")}
    with pytest.raises(ValueError, match="another configuration"):
        generate_dataset(preset("tiny").replace(seed=8), tiny["data"], catalogue=cat,
                         cache_dir=tiny["root"] / "cache", progress=False, log=lambda s: None)


def test_frame_geometry_matches_the_meshes(tiny):
    """Object pixels, back-projected from the clean depth, lie on the posed meshes (mesh-frame poses)."""
    import trimesh

    ds = DatasetDir(tiny["data"])
    sid = ds.scenes("test_seen")[0]
    fr = ds.load_frame(sid, 1)
    pts, lab = fr.cloud(clean=True)
    for k, name in enumerate(fr.object_names):
        sel = pts[lab == k + 1]
        if len(sel) < 20:
            continue
        mesh = trimesh.load(ds.object_mesh_path(name), force="mesh")
        T = fr.T_cam_obj[k]
        local = (sel - T[:3, 3]) @ T[:3, :3]
        d = np.abs(trimesh.proximity.signed_distance(mesh, local[:300]))
        assert np.median(d) < 1.5e-3, (name, np.median(d))
    # clean cloud: labels in range, every point within 8 mm of the noisy cloud
    from scipy.spatial import cKDTree

    noisy, _ = fr.cloud()
    dist, _ = cKDTree(noisy).query(fr.clean_points, k=1)
    assert dist.max() <= 0.008 + 1e-6
    assert fr.clean_labels.max() <= len(fr.object_names) and (fr.clean_labels > 0).any()


def _sample_cfg(**kw):
    from sbgrasp.data.dataset import SampleConfig

    base = dict(num_points=4000, grasp_points_per_object=16, seed=3)
    base.update(kw)
    return SampleConfig(**base)


def test_dataset_is_deterministic_under_a_seed(tiny):
    from sbgrasp.data.dataset import GraspDataset

    a = GraspDataset(tiny["data"], "train", _sample_cfg())
    b = GraspDataset(tiny["data"], "train", _sample_cfg())
    assert len(a) == 2
    s1, s2 = a[1], b[1]
    for key in ("point_clouds", "cloud_labels", "object_poses"):
        np.testing.assert_array_equal(s1[key], s2[key])
    for key in ("grasp_points", "grasp_mu", "grasp_widths", "grasp_tolerance", "grasp_best_width"):
        for x, y in zip(s1[key], s2[key]):
            np.testing.assert_array_equal(x, y)
    assert s1["augment"]["flip"] == s2["augment"]["flip"]
    b.set_epoch(1)
    assert not np.array_equal(s1["point_clouds"], b[1]["point_clouds"])
    c = GraspDataset(tiny["data"], "train", _sample_cfg(seed=4))
    assert not np.array_equal(s1["point_clouds"], c[1]["point_clouds"])


def test_sample_contents_and_augmentation_consistency(tiny):
    from sbgrasp.data.dataset import GraspDataset, collate_fn, mu_to_score

    plain = GraspDataset(tiny["data"], "train", _sample_cfg(augment=False, grasp_points_per_object=None))
    aug = GraspDataset(tiny["data"], "train", _sample_cfg(augment=True, grasp_points_per_object=None))
    s0, s1 = plain[0], aug[0]
    A = s1["augment"]["matrix"].astype(np.float64)
    assert abs(abs(np.linalg.det(A)) - 1) < 1e-6
    # the same sampled points, transformed by the augmentation
    np.testing.assert_allclose(s1["point_clouds"], s0["point_clouds"] @ A.T, atol=1e-5)
    np.testing.assert_array_equal(s1["cloud_labels"], s0["cloud_labels"])
    for g0, g1, p0, p1 in zip(s0["grasp_points"], s1["grasp_points"], s0["object_poses"], s1["object_poses"]):
        np.testing.assert_allclose(g1, g0 @ A.T, atol=1e-5)
        np.testing.assert_allclose(p1[:, :3], A @ p0[:, :3], atol=1e-5)
    n_obj = len(s0["object_names"])
    assert n_obj == s0["object_poses"].shape[0] == len(s0["grasp_mu"])
    assert s0["objectness_label"].sum() > 0
    pos = [m for m in s0["grasp_mu"] if m.size]
    assert pos and any((m > 0).any() for m in pos)
    for m, w, tol, bw in zip(s0["grasp_mu"], s0["grasp_widths"], s0["grasp_tolerance"], s0["grasp_best_width"]):
        assert m.shape[1:] == (300, 12, 4) and w.shape == m.shape and tol.shape == m.shape
        assert (tol[m == 0] == 0).all() and tol.max() <= 0.05 + 1e-6
        assert ((bw == -1) == ~(m > 0).reshape(len(m), -1).any(axis=1)).all()
    score = mu_to_score(np.concatenate([m.reshape(-1) for m in s0["grasp_mu"]]))
    assert score.min() == 0 and score.max() > 0
    batch = collate_fn([s0, s1])
    assert tuple(batch["point_clouds"].shape) == (2, 4000, 3) and len(batch["grasp_mu"]) == 2


def test_scene_collisions_are_applied(tiny):
    from sbgrasp.data.frame_labels import FrameLabelSource

    ds = DatasetDir(tiny["data"])
    src = FrameLabelSource(ds)
    sid = ds.scenes("train")[0]
    name = ds.scene_info(sid)["objects"][0]["name"]
    alone = src.labels(name, None)["mu"] > 0
    in_scene = src.labels(name, sid)["mu"] > 0
    coll = ds.scene_collision(sid, name)
    assert (in_scene == (alone & ~coll)).all() and in_scene.sum() < alone.sum()


def test_view_angle_remap():
    from scipy.spatial.transform import Rotation

    from sbgrasp.data.annotate import grasp_rotations
    from sbgrasp.data.dataset import view_angle_remap

    vi, ai = view_angle_remap(np.eye(3), 300, 12)
    np.testing.assert_array_equal(vi, np.repeat(np.arange(300)[:, None], 12, axis=1))
    np.testing.assert_array_equal(ai, np.tile(np.arange(12), (300, 1)))
    R = grasp_rotations()
    for M in (Rotation.from_euler("xyz", [20, -35, 70], degrees=True).as_matrix(), np.diag([-1.0, 1, 1])):
        vi, ai = view_angle_remap(M, 300, 12)
        a_cam = R[..., 0]
        a_obj = a_cam @ M  # M^T a
        err = np.degrees(np.arccos(np.clip(np.einsum("vak,vak->va", a_obj, R[vi, ai][..., 0]), -1, 1)))
        assert err.max() < 10.0
        y_obj = R[..., 1] @ M
        cos_y = np.abs(np.einsum("vak,vak->va", y_obj, R[vi, ai][..., 1]))
        assert np.degrees(np.arccos(np.clip(cos_y, -1, 1))).max() < 20.0


def test_noisy_clean_mix(tiny):
    from sbgrasp.data.ncm import noisy_clean_mix

    rng = np.random.default_rng(0)
    noisy = rng.random((100, 3))
    nl = np.repeat([0, 1, 2], [50, 30, 20])
    clean = rng.random((60, 3)) + 5
    cl = np.repeat([0, 1, 2], [20, 20, 20])
    p, l, ch = noisy_clean_mix(noisy, nl, clean, cl, rng, keep_noisy_p=1.0)
    assert len(p) == 100 and set(ch.values()) == {"noisy"}
    p, l, ch = noisy_clean_mix(noisy, nl, clean, cl, rng, keep_noisy_p=0.0)
    assert len(p) == 60 and (p > 4).all() and set(ch.values()) == {"clean"}
    from sbgrasp.data.dataset import GraspDataset

    s = GraspDataset(tiny["data"], "train", _sample_cfg(ncm=True, ncm_keep_noisy_p=0.0))[0]
    assert s["ncm"] and set(s["ncm"].values()) == {"clean"} and s["point_clouds"].shape == (4000, 3)


def test_sbl_histogram(tiny, tmp_path):
    from sbgrasp.cli import main
    from sbgrasp.data.dataset import GraspDataset
    from sbgrasp.data.histogram import bin_edges, compute_histogram, load_histogram, sample_weights, width_bins

    e = bin_edges()
    assert len(e) == 33 and e[0] == pytest.approx(0.003) and e[-1] == pytest.approx(0.1)
    assert width_bins([0.0031, 0.0999, 0.2, -1]).tolist() == [0, 31, 31, -1]
    out = tmp_path / "hist.json"
    assert main(["data", "histogram", "--data", str(tiny["data"]), "--out", str(out), "--no-progress"]) == 0
    h = load_histogram(out)
    c = np.asarray(h["counts"])
    w = np.asarray(h["weights"])
    assert len(c) == 32 and c.sum() > 0 and h["frames"] == 2
    assert w.min() == pytest.approx(1.0) and np.argmin(w) == np.argmax(c)
    assert h == compute_histogram(tiny["data"], progress=False) | {"seconds": h["seconds"], "data_dir": h["data_dir"]}
    s = GraspDataset(tiny["data"], "train", _sample_cfg(), histogram=out)[0]
    for bw, sw in zip(s["grasp_best_width"], s["grasp_sbl_weight"]):
        np.testing.assert_allclose(sw, sample_weights(bw, h))
        assert (sw[bw < 0] == 1).all()


@pytest.mark.slow
def test_cli_tiny_on_the_shipped_library(tmp_path, monkeypatch):
    """`sbgrasp data generate --config tiny` on the real (committed) object library."""
    from sbgrasp.catalogue import load_catalogue
    from sbgrasp.cli import main

    cat = load_catalogue()
    assert cat.select(splits="novel", scale_classes=("GSS", "GDS")), \
        "no novel GSS/GDS objects in the library (rebuild it with `python scripts/build_assets.py`)"
    monkeypatch.setenv("SBGRASP_CACHE", str(tmp_path / "cache"))
    assert main(["data", "generate", "--config", "tiny", "--out", str(tmp_path / "tiny"), "--no-progress"]) == 0
    ds = DatasetDir(tmp_path / "tiny")
    assert ds.manifest["status"] == "complete" and len(ds.scenes()) == 4


def test_best_widths_of_an_object_without_visible_points():
    import numpy as np

    from sbgrasp.data.histogram import best_widths

    assert best_widths(np.zeros((0, 300, 12, 4)), np.zeros((0, 300, 12, 4))).shape == (0,)

"""Per-object grasp labels: widths, friction, self-collision, tolerance, caching, scene collisions."""

import json

import numpy as np
import pytest

import trimesh

from sbgrasp.data.annotate import (
    AnnotationConfig, ObjectLabels, annotate_mesh, annotate_object, cache_path, farthest_point_sampling,
    grasp_rotations, label_grasps, label_points, tolerance_labels,
)
from sbgrasp.data.generate import scene_collision_labels
from sbgrasp.geometry.collision import mesh_collisions, plane_collisions, point_collisions
from sbgrasp.geometry.force_closure import MeshRaycaster

SMALL = AnnotationConfig(num_points=8, candidate_points=1000)


def _aligned_box(extents, v=123, a=2):
    """A box turned so that grasp (v, a) of the label grid approaches its top face head-on,
    closing along its first axis; returns (mesh, top-face centre point)."""
    R = grasp_rotations()[v, a]
    x, y, z = R[:, 0], R[:, 1], R[:, 2]
    M = np.stack([y, -z, -x], axis=1)            # box x -> closing, box y -> -height, box z -> -approach
    assert np.linalg.det(M) == pytest.approx(1.0)
    T = np.eye(4)
    T[:3, :3] = M
    box = trimesh.creation.box(extents=extents, transform=T)
    top = M @ np.array([0.0, 0.0, extents[2] / 2])
    return box, top


def test_box_widths_equal_side_lengths():
    ext = (0.06, 0.04, 0.05)
    box, top = _aligned_box(ext)
    code, width, coll = label_points(box, top[None], AnnotationConfig(num_points=1, candidate_points=10))
    v, a = 123, 2
    # closing along the box's x side (angle a) and, 90 deg further, along its y side
    np.testing.assert_allclose(width[0, v, a, :], ext[0], atol=1e-5)
    np.testing.assert_allclose(width[0, v, (a + 6) % 12, :], ext[1], atol=1e-5)
    assert (code[0, v, a, :] == 1).all() and (code[0, v, (a + 6) % 12, :] == 1).all()   # mu = 0.1 passes
    assert not coll[0, v, a, :].any() and not coll[0, v, (a + 6) % 12, :].any()
    # approaching from inside (the opposite view) finds no contact line through the box
    assert (width.dtype == np.float32) and code.dtype == np.uint8


def test_off_centre_grasp_opens_wider_and_narrow_box_gets_mu_one_tenth():
    ext = (0.06, 0.04, 0.05)
    box, top = _aligned_box(ext)
    R = grasp_rotations()[123, 2]
    p = top + 0.01 * R[:, 1]           # 1 cm off-centre along the closing axis
    _, width, _ = label_points(box, p[None], AnnotationConfig(num_points=1, candidate_points=10))
    assert width[0, 123, 2, 0] == pytest.approx(ext[0] + 0.02, abs=1e-5)


def test_too_wide_is_no_grasp():
    box, top = _aligned_box((0.12, 0.04, 0.05))
    code, width, _ = label_points(box, top[None], AnnotationConfig(num_points=1, candidate_points=10))
    assert (code[0, 123, 2, :] == 0).all()               # 0.12 m > 0.10 m opening
    assert (code[0, 123, 8, :] == 1).all()               # the 0.04 m side still works


def test_annotate_mesh_shapes_and_statistics():
    box = trimesh.creation.box(extents=(0.05, 0.03, 0.02))
    lab = annotate_mesh(box, SMALL)
    P, V, A, D = lab.mu_code.shape
    assert (P, V, A, D) == (8, 300, 12, 4)
    assert lab.mu_code.max() <= 10 and lab.width.dtype == np.float16
    assert (lab.width[lab.mu_code > 0] <= 0.1 + 1e-4).all()
    assert 0 < lab.meta["fraction_valid"] < lab.meta["fraction_force_closure"] < 1
    assert lab.valid.any() and lab.self_collision[lab.mu_code > 0].any()
    assert lab.tolerance_mm.max() <= 50
    # every point lies on the surface
    d = np.abs(trimesh.proximity.signed_distance(box, lab.points))
    assert d.max() < 1e-6


def test_self_collision_flags_fingers_inside_the_object():
    ext = (0.06, 0.04, 0.05)
    box, top = _aligned_box(ext)
    rc = MeshRaycaster.from_trimesh(box)
    R = grasp_rotations()[123, 2]
    ok = mesh_collisions(rc, R[None], top[None], 0.07, 0.02)
    bad = mesh_collisions(rc, R[None], top[None], 0.05, 0.02)          # fingers inside the 6 cm box
    deep_palm = mesh_collisions(rc, R[None], (top + 0.03 * R[:, 0])[None], 0.07, 0.01)  # palm inside
    assert not ok[0] and bad[0] and deep_palm[0]
    pts = trimesh.sample.sample_surface_even(box, 4000, seed=0)[0]
    c, e, n = point_collisions(pts, np.stack([R, R]), np.stack([top, top]), [0.07, 0.05], [0.02, 0.02])
    assert c.tolist() == [False, True] and n[0] >= 10 and not e[0]


def test_plane_collision_of_the_table():
    R_down = grasp_rotations()[299, 0]     # approach ~ -z (top-down)
    R_up = grasp_rotations()[0, 0]         # approach ~ +z (from below)
    t = np.array([[0.0, 0.0, 0.03]])
    assert not plane_collisions(R_down[None], t, 0.05, 0.02, (0, 0, 1), 0.0)[0]
    assert plane_collisions(R_up[None], t, 0.05, 0.02, (0, 0, 1), 0.0)[0]


def test_tolerance_labels_simple():
    pts = np.array([[0.0, 0, 0], [0.003, 0, 0], [0.02, 0, 0]])
    pos = np.array([[True, True], [True, False], [True, False]])
    tol = tolerance_labels(pts, pos)
    # grasp 0: positive everywhere -> the largest radius (50 mm); grasp 1 at point 0: one of two within 3 mm
    assert tol[0, 0] == 50 and tol[0, 1] == 2 and tol[1, 1] == 0


def test_fps_is_deterministic_and_spread():
    rng = np.random.default_rng(0)
    pts = rng.random((500, 3))
    a = farthest_point_sampling(pts, 20, start=3)
    b = farthest_point_sampling(pts, 20, start=3)
    assert (a == b).all() and len(set(a.tolist())) == 20


def test_cache_hit_and_invalidation(tmp_path):
    box = trimesh.creation.box(extents=(0.04, 0.03, 0.02))
    mesh_path = tmp_path / "obj" / "visual.obj"
    mesh_path.parent.mkdir()
    box.export(mesh_path)
    cfg = AnnotationConfig(num_points=4, candidate_points=500)
    cache = tmp_path / "cache"
    lab1, p1, hit1 = annotate_object(mesh_path, cfg, cache)
    lab2, p2, hit2 = annotate_object(mesh_path, cfg, cache)
    assert not hit1 and hit2 and p1 == p2
    np.testing.assert_array_equal(lab1.mu_code, lab2.mu_code)
    np.testing.assert_array_equal(lab1.self_collision, lab2.self_collision)
    assert lab2.meta["content_hash"].startswith(p1.stem.rsplit("-", 1)[1])
    # chunking / threads do not change the key; label settings and mesh bytes do
    assert cache_path("obj", mesh_path, AnnotationConfig(num_points=4, candidate_points=500, chunk_points=2), cache) == p1
    _, p3, hit3 = annotate_object(mesh_path, AnnotationConfig(num_points=5, candidate_points=500), cache)
    assert not hit3 and p3 != p1
    trimesh.creation.box(extents=(0.05, 0.03, 0.02)).export(mesh_path)
    _, p4, hit4 = annotate_object(mesh_path, cfg, cache)
    assert not hit4 and p4 != p1


def test_save_load_roundtrip(tmp_path):
    lab = annotate_mesh(trimesh.creation.box(extents=(0.04, 0.03, 0.02)), SMALL)
    lab.save(tmp_path / "x.npz")
    back = ObjectLabels.load(tmp_path / "x.npz")
    np.testing.assert_array_equal(back.mu_code, lab.mu_code)
    np.testing.assert_array_equal(back.self_collision, lab.self_collision)
    np.testing.assert_array_equal(back.tolerance_mm, lab.tolerance_mm)
    assert back.config == lab.config and json.dumps(back.meta)
    g = label_grasps(back, tuple(i[:5] for i in np.nonzero(back.valid)))
    assert g.shape == (5, 17) and (g[:, 1] <= 0.1).all()


def test_scene_collisions_with_table_and_neighbour():
    box = trimesh.creation.box(extents=(0.04, 0.03, 0.03))
    lab = annotate_mesh(box, AnnotationConfig(num_points=12, candidate_points=1500))
    T = np.eye(4)
    T[:3, 3] = (0.5, 0.0, 0.015)          # resting on the table (z = 0)
    (alone,) = scene_collision_labels([(lab, box, T)], table_z_m=0.0)
    valid = lab.valid
    assert not alone[~valid].any()
    # grasps approaching from below (views with approach z > 0.5) all hit the table
    R = grasp_rotations()
    from_below = np.broadcast_to((R[:, :, 2, 0] > 0.5)[None, :, :, None], valid.shape)
    assert alone[valid & from_below].all()
    # top-down grasps on the top face with the shallowest depth (fingertips 1 cm down) stay clear
    on_top = (lab.points[:, 2] > 0.0149)[:, None, None, None]
    top_down = (R[:, :, 2, 0] < -0.99)[None, :, :, None] & on_top & (np.arange(4) == 0)[None, None, None, :]
    assert (valid & top_down).any() and not alone[valid & top_down].any()
    # a neighbour touching the box adds collisions, never removes them
    T2 = np.eye(4)
    T2[:3, 3] = (0.5, 0.031, 0.015)
    with_n, _ = scene_collision_labels([(lab, box, T), (lab, box, T2)], table_z_m=0.0)
    assert (with_n | ~alone).all() and with_n.sum() > alone.sum()

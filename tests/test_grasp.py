"""The GraspNet 17-float grasp format, views and rotations."""

import numpy as np
import pytest

from sbgrasp.grasp import (
    Grasp, GraspFormatError, generate_views, load_grasps, rotation_from_approach, save_grasps,
    sort_by_score, transform_grasp_array, validate_grasp_array, width_class,
)


def _grasp(**kw):
    R = rotation_from_approach(np.array([0.0, 0.0, -1.0]), 0.3)
    base = dict(rotation=R, translation=np.array([0.5, 0.1, 0.02]), width=0.03, depth=0.02, score=0.7, object_id=3)
    base.update(kw)
    return Grasp(**base)


def test_row_layout_and_roundtrip():
    g = _grasp()
    row = g.to_array()
    assert row.shape == (17,)
    assert row[0] == 0.7 and row[1] == 0.03 and row[2] == 0.02 and row[3] == 0.02
    np.testing.assert_allclose(row[4:13].reshape(3, 3), g.rotation)
    np.testing.assert_allclose(row[13:16], g.translation)
    assert row[16] == 3
    g2 = Grasp.from_array(row)
    np.testing.assert_allclose(g2.rotation, g.rotation)
    assert g2.object_id == 3 and g2.width == 0.03


def test_views_fibonacci():
    v = generate_views(300)
    assert v.shape == (300, 3)
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), 1.0)
    assert v[0, 2] == pytest.approx(1 / 300 - 1)
    # roughly uniform: the mean is near zero
    assert np.linalg.norm(v.mean(axis=0)) < 0.02


def test_rotation_from_approach_rule():
    a = np.array([0.3, -0.5, -0.8])
    R = rotation_from_approach(a, 0.0)
    np.testing.assert_allclose(R[:, 0], a / np.linalg.norm(a))
    assert abs(R[2, 1]) < 1e-12  # y lies in the horizontal plane at angle 0
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    # vertical approach falls back to y = (0, 1, 0)
    Rv = rotation_from_approach(np.array([0, 0, 1.0]))
    np.testing.assert_allclose(Rv[:, 1], [0, 1, 0])
    # batch form agrees with single form
    Rb = rotation_from_approach(np.stack([a, a]), np.array([0.0, np.pi / 2]))
    np.testing.assert_allclose(Rb[0], R)
    np.testing.assert_allclose(Rb[1][:, 1], R[:, 2], atol=1e-12)


@pytest.mark.parametrize("bad, msg", [
    (np.zeros((2, 16)), "shape"),
    (lambda a: a.__setitem__((0, 13), np.nan), "non-finite"),
    (lambda a: a.__setitem__((0, slice(4, 13)), np.eye(3).reshape(9) * 2), "rotation"),
    (lambda a: a.__setitem__((0, slice(4, 13)), np.diag([1.0, 1.0, -1.0]).reshape(9)), "rotation"),
    (lambda a: a.__setitem__((0, 1), 0.12), "width"),
    (lambda a: a.__setitem__((0, 3), -0.01), "depth"),
])
def test_validation_errors(bad, msg):
    arr = np.stack([_grasp().to_array()] * 2)
    if callable(bad):
        bad(arr)
    else:
        arr = bad
    with pytest.raises(GraspFormatError, match=msg):
        validate_grasp_array(arr)


def test_transform_and_sort(tmp_path):
    rng = np.random.default_rng(0)
    rows = np.stack([_grasp(score=s).to_array() for s in rng.uniform(size=5)])
    T = np.eye(4)
    T[:3, :3] = rotation_from_approach(np.array([1.0, 0.2, 0.1]), 0.4)
    T[:3, 3] = (0.1, -0.2, 0.3)
    moved = transform_grasp_array(rows, T)
    back = transform_grasp_array(moved, np.linalg.inv(T))
    np.testing.assert_allclose(back, rows, atol=1e-12)
    g = Grasp.from_array(rows[0]).transformed(T)
    np.testing.assert_allclose(g.to_array(), moved[0], atol=1e-12)
    s = sort_by_score(rows)
    assert np.all(np.diff(s[:, 0]) <= 0)
    save_grasps(tmp_path / "g.npy", s)
    np.testing.assert_allclose(load_grasps(tmp_path / "g.npy"), s, atol=1e-6)
    (tmp_path / "bad.npy").write_bytes(b"not numpy")
    with pytest.raises(GraspFormatError, match="cannot read"):
        load_grasps(tmp_path / "bad.npy")


def test_width_class():
    np.testing.assert_array_equal(width_class(np.array([0.01, 0.039, 0.04, 0.069, 0.07, 0.1])), [0, 0, 1, 1, 2, 2])


@pytest.mark.parametrize("bad, msg", [
    ("0.1 0.2", "type str"),
    (b"\x00" * 8, "type bytes"),
    ({"a": 1.0}, "type dict"),
    ({1.0, 2.0}, "type set"),
    ((x for x in range(3)), "type generator"),
    (object(), "type object"),
    ([1.0, "2"], "holds a str"),
    ([1.0, None], "holds a NoneType"),
    ([1.0, True], "holds a bool"),
    ([1.0, 2j], "holds a complex"),
    ([[1.0, 2.0], [3.0]], "cannot be read"),
    ([10**400], "cannot be read"),
    (np.array([1 + 2j]), "complex"),
    (np.array([True]), "bool"),
    (np.array(["1.0"]), "dtype"),
    (np.array([1.0, None]), "NoneType"),
    (np.ma.masked_array([1.0, 2.0], mask=[False, True]), "masked"),
])
def test_as_real_array_refuses_what_numpy_would_coerce_or_choke_on(bad, msg):
    from sbgrasp.grasp import as_real_array

    with pytest.raises(GraspFormatError, match=msg):
        as_real_array(bad, "thing")


def test_as_real_array_accepts_numbers():
    from sbgrasp.grasp import as_real_array

    for ok in ([1, 2.5, np.float32(3)], (1.0,), np.arange(3), np.array([1.0, 2], dtype=object), 4.0,
               np.zeros((0, 17), np.float32)):
        arr = as_real_array(ok)
        assert arr.dtype == np.float64


def test_grasp_fields_are_checked():
    R, t = np.eye(3), np.zeros(3)
    with pytest.raises(GraspFormatError, match="width must be a real number"):
        Grasp(rotation=R, translation=t, width="wide").to_array()
    with pytest.raises(GraspFormatError, match="rotation must be 3x3"):
        Grasp(rotation=np.eye(2), translation=t, width=0.05).to_array()
    with pytest.raises(GraspFormatError, match="translation must have 3 values"):
        Grasp(rotation=R, translation=np.zeros(2), width=0.05).to_array()
    with pytest.raises(GraspFormatError, match="object_id"):
        Grasp(rotation=R, translation=t, width=0.05, object_id=None).to_array()
    with pytest.raises(GraspFormatError, match="grasp row"):
        Grasp.from_array(np.zeros(16))
    with pytest.raises(GraspFormatError, match="complex"):
        Grasp.from_array(_grasp().to_array().astype(complex))


def test_validate_grasp_array_depth_limit_and_bad_types():
    arr = np.stack([_grasp(depth=0.05).to_array()])
    validate_grasp_array(arr)  # no upper depth limit unless asked
    with pytest.raises(GraspFormatError, match="depth 0.05 m is outside"):
        validate_grasp_array(arr, max_depth_m=0.04)
    with pytest.raises(GraspFormatError, match="masked"):
        validate_grasp_array(np.ma.masked_array(arr))
    with pytest.raises(GraspFormatError, match="complex"):
        validate_grasp_array(arr.astype(complex))
    huge = arr.copy()
    huge[0, 4:13] = 1e200  # overflows R^T R: refused, not accepted through a NaN comparison
    with pytest.raises(GraspFormatError, match="rotation"):
        validate_grasp_array(huge)

"""Scenes: seeded and replayable, pile and packed layouts, pruning of objects that leave the workspace."""

import numpy as np
import pytest

from sbgrasp.assets.primitives import primitive_catalogue
from sbgrasp.sim.cell import Cell
from sbgrasp.sim.scenes import SceneBuilder, SceneConfig, SceneManifest

POOL = ("cube17", "marker20", "bar", "can", "box", "block", "rod8")


@pytest.fixture(scope="module")
def builder(tmp_path_factory):
    cell = Cell()
    yield SceneBuilder(cell, primitive_catalogue(tmp_path_factory.mktemp("prims")))
    cell.close()


def _poses(builder):
    return [(o.name, *builder.cell.world.body_pose(o.body_id)) for o in builder.current.objects]


def test_clutter_depends_only_on_seed(builder):
    cfg = SceneConfig(object_pool=POOL, num_objects=(5, 6))
    builder.build_clutter(5, cfg)
    a = _poses(builder)
    builder.build_clutter(9, cfg)
    builder.build_clutter(5, SceneConfig(object_pool=tuple(reversed(POOL)), num_objects=(5, 6)))
    b = _poses(builder)
    assert [x[0] for x in a] == [x[0] for x in b]
    for (_, pa, qa), (_, pb, qb) in zip(a, b):
        np.testing.assert_array_equal(pa, pb)
        np.testing.assert_array_equal(qa, qb)
    assert 5 <= len(a) + len(builder.current.manifest.removed) <= 6


def test_manifest_replays_to_the_same_state(builder, tmp_path):
    scene = builder.build_clutter(21, SceneConfig(object_pool=POOL, num_objects=(5, 5)))
    path = tmp_path / "scene.json"
    scene.manifest.save(path)
    before = _poses(builder)
    builder.replay(SceneManifest.load(path))
    after = _poses(builder)
    assert [x[0] for x in before] == [x[0] for x in after]
    for (_, pa, qa), (_, pb, qb) in zip(before, after):
        np.testing.assert_allclose(pa, pb, atol=1e-6)
        assert abs(abs(np.dot(qa, qb)) - 1.0) < 1e-6
    # and it stays put: the recorded poses are settled
    builder.cell.world.step(builder.cell.world.steps_for(0.5))
    for (_, pa, _), (_, pb, _) in zip(before, _poses(builder)):
        assert np.linalg.norm(pa - pb) < 2e-3


def test_isolated_pose_index_is_exact(builder):
    quats = []
    for pose in range(3):
        scene = builder.build_isolated("bar", pose_index=pose, seed=4)
        quats.append(np.array(scene.manifest.objects[0]["quat_xyzw"]))
        again = builder.build_isolated("bar", pose_index=pose, seed=4)
        np.testing.assert_allclose(again.manifest.objects[0]["quat_xyzw"], quats[-1], atol=1e-12)
    # three different resting orientations: the bar's long axis ends up along different world axes
    ups = []
    for q in quats:
        x, y, z, w = q
        R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                      [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                      [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
        ups.append(int(np.argmax(np.abs(R[2]))))
    assert len(set(ups)) == 3


def test_packed_objects_do_not_touch(builder):
    builder.build_clutter(2, SceneConfig(object_pool=POOL, num_objects=(4, 4), layout="packed"))
    pb = builder.cell.world.pb
    ids = [o.body_id for o in builder.current.objects]
    assert len(ids) >= 3
    for i in ids:
        for j in ids:
            if i < j:
                assert not pb.getContactPoints(i, j)


def test_objects_leaving_the_workspace_are_removed_and_recorded(builder):
    cfg = SceneConfig(object_pool=POOL, num_objects=(6, 6), pile_box_m=1.2, drop_height_m=0.3)
    removed = 0
    for seed in range(6):
        scene = builder.build_clutter(seed, cfg)
        lo, hi = builder.cell.workspace_bounds()
        for o in scene.objects:
            p = builder.cell.world.body_pose(o.body_id)[0]
            assert lo[0] - 0.051 <= p[0] <= hi[0] + 0.051 and lo[1] - 0.051 <= p[1] <= hi[1] + 0.051
        removed += len(scene.manifest.removed)
        assert len(scene.objects) + len(scene.manifest.removed) == 6
    assert removed > 0  # a 1.2 m drop box spills objects past the 0.4 m workspace


def test_unknown_object_is_a_clear_error(builder):
    from sbgrasp.catalogue import UnknownObjectError

    with pytest.raises(UnknownObjectError, match="nosuchthing"):
        builder.build_clutter(0, SceneConfig(object_pool=("nosuchthing", "cube17"), num_objects=(1, 1)))


def test_body_pose_is_the_mesh_frame_even_with_an_offset_centre_of_mass(tmp_path):
    """PyBullet reports centre-of-mass poses; World.body_pose must give the URDF link frame back."""
    from sbgrasp.sim.world import World

    urdf = tmp_path / "offset.urdf"
    urdf.write_text('<?xml version="1.0"?><robot name="o"><link name="base"><inertial>'
                    '<origin xyz="0.03 0.01 0" rpy="0 0 0.4"/><mass value="0.2"/>'
                    '<inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-4"/></inertial>'
                    '<collision><geometry><box size="0.1 0.04 0.02"/></geometry></collision></link></robot>')
    with World() as w:
        q = w.pb.getQuaternionFromEuler([0.1, -0.2, 0.7])
        body = w.load_urdf(urdf, (0.4, -0.1, 0.3), q)
        pos, quat = w.body_pose(body)
        np.testing.assert_allclose(pos, (0.4, -0.1, 0.3), atol=1e-7)
        assert abs(abs(np.dot(quat, q)) - 1) < 1e-7  # pybullet stores float32-ish quaternions
        assert np.linalg.norm(w.body_com_position(body) - pos) > 0.02


def test_clutter_object_count_predicts_the_scene(builder):
    """The runner orders clutter scenes by their object count without building them."""
    from sbgrasp.sim.scenes import clutter_object_count

    cfg = SceneConfig(object_pool=POOL, num_objects=(2, 6))
    counts = []
    for seed in (3, 11, 12, 40):
        scene = builder.build_clutter(seed, cfg)
        placed = len(scene.objects) + len(scene.manifest.removed)
        assert clutter_object_count(seed, cfg.num_objects) == placed
        counts.append(placed)
    assert len(set(counts)) > 1  # the seeds give different sizes: the check is not vacuous

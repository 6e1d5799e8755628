"""The gymnasium environments: API conformance, determinism, actions, outcomes."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import sbgrasp  # noqa: F401  (registers the environments)
from sbgrasp.grasp import GraspFormatError
from sbgrasp.assets.primitives import primitive_catalogue


@pytest.fixture(scope="module")
def catalogue(tmp_path_factory):
    return primitive_catalogue(tmp_path_factory.mktemp("primitives"))


def _world_action(position, closing=(1.0, 0.0, 0.0), width=0.04, depth=0.012, approach=(0.0, 0.0, -1.0)):
    return np.array([*position, *approach, *closing, width, depth], dtype=np.float64)


def _top(env, name):
    """Top of the object in the world frame (from the simulator)."""
    genv = env.unwrapped
    obj = genv.scene.objects[0]
    lo, hi = genv.cell.world.pb.getAABB(obj.body_id)
    return np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, hi[2]])


@pytest.mark.parametrize("env_id", ["sbgrasp/IsolatedGrasp-v0", "sbgrasp/ClutterGrasp-v0"])
def test_check_env(env_id, catalogue):
    # (gymnasium's checker rejects an episode that always truncates after one step, the isolated default)
    kw = dict(catalogue=catalogue, with_rgb=True, with_segmentation=True, max_attempts=3)
    if "Clutter" in env_id:
        kw.update(num_objects=(2, 3), objects=["cube17", "can", "block", "bar"], max_attempts=2)
    env = gym.make(env_id, **kw)
    check_env(env.unwrapped, skip_render_check=True)
    env.close()


def test_reset_is_deterministic(catalogue):
    env = gym.make("sbgrasp/ClutterGrasp-v0", catalogue=catalogue, num_objects=3,
                   objects=["cube17", "can", "block", "bar", "box"])
    o1, i1 = env.reset(seed=11)
    env.reset(seed=3)  # something else in between must not matter
    o2, i2 = env.reset(seed=11)
    assert i1["objects_remaining"] == i2["objects_remaining"]
    np.testing.assert_array_equal(o1["depth"], o2["depth"])
    env.close()


def test_isolated_known_grasp_succeeds_and_misses_fail(catalogue):
    env = gym.make("sbgrasp/IsolatedGrasp-v0", catalogue=catalogue, objects=["cube17"], action_frame="world",
                   max_attempts=3)
    env.reset(seed=0, options={"object": "cube17", "pose_index": 0})
    top = _top(env, "cube17")
    yaw = env.unwrapped.cell.world.pb.getEulerFromQuaternion(
        env.unwrapped.cell.world.body_pose(env.unwrapped.scene.objects[0].body_id)[1])[2]
    closing = (np.cos(yaw), np.sin(yaw), 0.0)
    # a grasp in empty air, 10 cm beside the cube: the jaws close on nothing
    _, r, term, trunc, info = env.step(_world_action(top + [0.10, 0, 0], closing))
    assert info["outcome"] == "empty" and r == 0.0 and not term
    # far out of reach
    _, r, term, trunc, info = env.step(_world_action([1.6, 0.0, 0.05], closing))
    assert info["outcome"] == "unreachable" and not term
    # the right grasp: top-down across the cube, fingertips 14 mm below its top
    _, r, term, trunc, info = env.step(_world_action(top, closing, width=0.037, depth=0.014))
    assert info["outcome"] == "success" and r == 1.0 and term
    assert info["lifted_object"] == "cube17" and info["objects_removed"] == 1
    env.close()


def test_truncation_after_max_attempts(catalogue):
    env = gym.make("sbgrasp/IsolatedGrasp-v0", catalogue=catalogue, objects=["block"], action_frame="world")
    env.reset(seed=1)
    _, r, term, trunc, info = env.step(_world_action([0.5, 0.3, 0.3]))
    assert trunc and not term and info["attempts"] == 1
    env.close()


@pytest.mark.parametrize("bad, message", [
    (np.array([np.nan] * 11), "non-finite"),
    (_world_action([0.5, 0, 0.1], width=0.2), "width"),
    (_world_action([0.5, 0, 0.1], closing=(0.0, 0.0, -2.0)), "parallel"),
    (np.zeros(5), "values"),
])
def test_malformed_action_raises_and_env_stays_usable(catalogue, bad, message):
    env = gym.make("sbgrasp/IsolatedGrasp-v0", catalogue=catalogue, objects=["block"], action_frame="world")
    env.reset(seed=2)
    with pytest.raises(GraspFormatError, match=message):
        env.step(bad)
    row = np.zeros(17)
    row[1], row[4:13] = 0.05, (2 * np.eye(3)).reshape(9)
    with pytest.raises(GraspFormatError, match="rotation"):
        env.step(row)
    _, _, _, _, info = env.step(_world_action([0.5, 0.3, 0.3]))
    assert info["attempts"] == 1
    env.close()


def test_render_and_observation_frames(catalogue):
    env = gym.make("sbgrasp/IsolatedGrasp-v0", catalogue=catalogue, objects=["can"], render_mode="rgb_array",
                   with_segmentation=True)
    obs, info = env.reset(seed=4)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    # the can appears in the segmentation and its pixels back-project near its true position
    genv = env.unwrapped
    body = genv.scene.objects[0].body_id
    seg = obs["segmentation"]
    assert (seg == body).sum() > 100
    K, T = obs["intrinsics"].astype(float), obs["cam_pose"].astype(float)
    v, u = np.nonzero((seg == body) & (obs["depth"] > 0))
    z = obs["depth"][v, u]
    pc = np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], 1)
    pw = pc @ T[:3, :3].T + T[:3, 3]
    pos = genv.cell.world.body_pose(body)[0]
    assert np.linalg.norm(pw[:, :2].mean(0) - pos[:2]) < 0.03
    env.close()

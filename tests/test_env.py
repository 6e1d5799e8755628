"""The gymnasium environments: API conformance, determinism, actions, outcomes."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import sbgrasp  # noqa: F401  (registers the environments)
from sbgrasp.grasp import Grasp, GraspFormatError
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
                   max_attempts=4)
    env.reset(seed=0, options={"object": "cube17", "pose_index": 0})
    top = _top(env, "cube17")
    yaw = env.unwrapped.cell.world.pb.getEulerFromQuaternion(
        env.unwrapped.cell.world.body_pose(env.unwrapped.scene.objects[0].body_id)[1])[2]
    closing = (np.cos(yaw), np.sin(yaw), 0.0)
    # a grasp in empty air, 10 cm beside the cube: the jaws close on nothing
    _, r, term, trunc, info = env.step(_world_action(top + [0.10, 0, 0], closing))
    assert info["outcome"] == "empty" and r == 0.0 and not term and not trunc and info["is_success"] is False
    # far out of reach
    _, r, term, trunc, info = env.step(_world_action([1.6, 0.0, 0.05], closing))
    assert info["outcome"] == "unreachable" and not term and not trunc
    # the right grasp: top-down across the cube, fingertips 14 mm below its top
    _, r, term, trunc, info = env.step(_world_action(top, closing, width=0.037, depth=0.014))
    assert info["outcome"] == "success" and r == 1.0 and term and not trunc and info["is_success"] is True
    assert info["lifted_object"] == "cube17" and info["objects_removed"] == 1
    with pytest.raises(RuntimeError, match="reset"):  # the episode is over
        env.step(_world_action(top, closing))
    env.close()


def test_isolated_terminates_when_its_attempts_are_used(catalogue):
    # the default, one attempt, made by gym.make: the step ends the episode in a terminal state
    env = gym.make("sbgrasp/IsolatedGrasp-v0", catalogue=catalogue, objects=["block"], action_frame="world")
    assert gym.spec("sbgrasp/IsolatedGrasp-v0").max_episode_steps is None  # the budget terminates: no TimeLimit
    env.reset(seed=1)
    _, r, term, trunc, info = env.step(_world_action([0.5, 0.3, 0.3]))
    assert term and not trunc and info["attempts"] == 1 and info["is_success"] is False
    with pytest.raises(RuntimeError, match="episode has ended"):
        env.step(_world_action([0.5, 0.3, 0.3]))
    env.reset(seed=1)  # and a reset starts the next one
    _, _, term, trunc, _ = env.step(_world_action([0.5, 0.3, 0.3]))
    assert term and not trunc
    env.close()
    # three attempts: the first two go on, the third terminates
    env = gym.make("sbgrasp/IsolatedGrasp-v0", catalogue=catalogue, objects=["block"], action_frame="world",
                   max_attempts=3)
    env.reset(seed=1)
    flags = [env.step(_world_action([0.5, 0.3, 0.3]))[2:4] for _ in range(3)]
    assert flags == [(False, False), (False, False), (True, False)]
    env.close()


def test_clutter_truncates_after_max_attempts(catalogue):
    from sbgrasp.envs.grasp_env import ClutterGraspEnv
    from sbgrasp.envs.registration import DEFAULT_MAX_ATTEMPTS

    assert gym.spec("sbgrasp/ClutterGrasp-v0").max_episode_steps == DEFAULT_MAX_ATTEMPTS["clutter"] == 8
    env = ClutterGraspEnv(catalogue=catalogue, num_objects=2, objects=["cube17", "can", "block"],
                          action_frame="world", max_attempts=2)
    assert env.max_attempts == 2
    env.reset(seed=5)
    assert env.step(_world_action([0.5, 0.3, 0.3]))[2:4] == (False, False)
    _, _, term, trunc, info = env.step(_world_action([0.5, 0.3, 0.3]))
    assert not term and trunc and info["attempts"] == 2 and len(info["objects_remaining"]) == 2
    env.close()


def test_info_has_the_same_keys_from_reset_and_step(catalogue):
    from sbgrasp.envs.grasp_env import INFO_KEYS

    for env_id, kw in (("sbgrasp/IsolatedGrasp-v0", {}), ("sbgrasp/ClutterGrasp-v0", {"num_objects": 2})):
        env = gym.make(env_id, catalogue=catalogue, objects=["cube17", "can", "block"], action_frame="world", **kw)
        _, info0 = env.reset(seed=3)
        _, _, _, _, info1 = env.step(_world_action([0.5, 0.3, 0.3]))
        assert tuple(info0) == tuple(info1) == INFO_KEYS
        assert info0["outcome"] is None and info0["is_success"] is False and info0["disturbance_m"] == []
        assert isinstance(info1["is_success"], bool) and info1["outcome"] in ("unreachable", "empty")
        assert info1["renderer"] in ("egl", "tiny") and info1["renderer"] == env.unwrapped.renderer
        env.close()


def _row(width=0.05, depth=0.02, rotation=np.eye(3), translation=(0.5, 0.0, 0.1), object_id=-1):
    return Grasp(rotation=np.asarray(rotation, dtype=float), translation=np.asarray(translation, dtype=float),
                 width=width, depth=depth, object_id=object_id).to_array()


def _gen():
    yield from _world_action([0.5, 0, 0.1])


class _Opaque:
    pass


class _BrokenArray:
    def __array__(self, *args, **kwargs):
        raise ZeroDivisionError("broken")


_SELF_LIST: list = []
_SELF_LIST.append(_SELF_LIST)
_GOOD = _world_action([0.5, 0, 0.1])

MALFORMED = [
    # wrong shapes and values (the original contract)
    (np.array([np.nan] * 11), "non-finite"),
    (_world_action([0.5, 0, 0.1], width=0.2), "width"),
    (_world_action([0.5, 0, 0.1], closing=(0.0, 0.0, -2.0)), "parallel"),
    (np.zeros(5), "values"),
    (np.zeros((2, 11)), "values"),
    (np.zeros((11, 1)), "values"),
    (np.r_[0.5, 0, 0.1, 0, 0, 0, 1, 0, 0, 0.05, 0.02], "approach vector is zero"),
    (np.r_[0.5, 0, 0.1, 0, 0, -1, 1e-300, 0, 0, 0.05, 0.02], "closing vector is zero"),
    (np.r_[0.5, 0, 0.1, 0, 0, -1, np.inf, 0, 0, 0.05, 0.02], "non-finite"),
    # containers and element types numpy would choke on or coerce
    ({"t": [0.5, 0, 0.1]}, "dict"),
    (set(_GOOD), "set"),
    (_Opaque(), "_Opaque"),
    (_gen(), "generator"),
    ("0.5 0 0.1 0 0 -1 1 0 0 0.04 0.012", "str"),
    (b"0.5 0 0.1", "bytes"),
    (None, "NoneType"),
    (_BrokenArray(), "cannot be read"),
    (_SELF_LIST, "nested"),
    ([[0.5, 0, 0.1], [0, 0, -1, 1, 0, 0], [0.04]], "cannot be read"),
    (list(_GOOD[:10]) + ["0.012"], "str"),
    (list(_GOOD[:10]) + [None], "NoneType"),
    (list(_GOOD[:10]) + [10**400], "cannot be read"),
    (list(_GOOD[:10]) + [True], "bool"),
    (_GOOD.astype(complex), "complex"),
    (list(_GOOD[:10]) + [0.012 + 0j], "complex"),
    (np.ma.masked_array(_GOOD, mask=[False] * 10 + [True]), "masked"),
    (np.ma.masked_array(_row()), "masked"),
    (np.ones(11, dtype=bool), "bool"),
    (np.array([None] * 11), "NoneType"),
    (np.zeros(11, dtype=[("x", "f8")]), "dtype"),
    # Grasp objects with bad fields
    (Grasp(rotation=np.eye(3), translation=np.array([0.5, 0, 0.1]), width="wide"), "width must be a real number"),
    (Grasp(rotation=np.eye(2), translation=np.array([0.5, 0, 0.1]), width=0.05), "3x3"),
    (Grasp(rotation=np.eye(3), translation=np.array([0.5, 0.0]), width=0.05), "translation"),
    (Grasp(rotation=np.eye(3) * 2, translation=np.array([0.5, 0, 0.1]), width=0.05), "rotation"),
    (Grasp(rotation=np.eye(3), translation=np.array([0.5, 0, 0.1]), width=0.05, depth=1e6), "depth"),
    # degenerate rotations: an overflowing closing vector (once executed with det 0), reflections
    ([0, 0, .6, 0, 0, 1, 1e200, -1e200, 3e200, .05, .02], "closing vector's norm"),
    (_row(rotation=2 * np.eye(3)), "rotation"),
    (_row(rotation=np.diag([1.0, 1.0, -1.0])), "rotation"),
    (_row(rotation=np.zeros((3, 3))), "rotation"),
    # one set of limits for every form
    (_row(depth=0.5), "depth"),
    (_row(depth=1e6), "depth"),
    (_row(width=0.2), "width"),
    (_row(translation=(5.0, 0.0, 0.0)), "translation"),
    (_world_action([5.0, 0, 0.1]), "translation"),
    (_row(object_id=1.5), "object_id"),
]


@pytest.fixture(scope="module")
def iso_env(catalogue):
    env = gym.make("sbgrasp/IsolatedGrasp-v0", catalogue=catalogue, objects=["block"], action_frame="world",
                   max_attempts=2)
    env.reset(seed=2)
    yield env
    env.close()


@pytest.mark.parametrize("bad, message", MALFORMED, ids=lambda v: type(v).__name__ if not isinstance(v, str) else None)
def test_malformed_action_raises_grasp_format_error(iso_env, bad, message):
    genv = iso_env.unwrapped
    before = (genv.attempts, genv._last_grasp_world)
    with pytest.raises(GraspFormatError, match=message):
        iso_env.step(bad)
    with pytest.raises(GraspFormatError):
        genv.is_reachable(bad)  # every entry point parses the same way
    assert (genv.attempts, genv._last_grasp_world) == before


def test_env_stays_usable_after_malformed_actions(iso_env):
    for bad, _ in MALFORMED[:5]:
        with pytest.raises(GraspFormatError):
            iso_env.step(bad)
    # the 17-float row, the Grasp and the 11-vector forms of one grasp are read alike
    g = iso_env.unwrapped.to_world(_world_action([0.5, 0.3, 0.3]))
    np.testing.assert_allclose(iso_env.unwrapped.to_world(g.to_array()).rotation, g.rotation)
    np.testing.assert_allclose(iso_env.unwrapped.to_world(g).translation, g.translation)
    _, _, term, _, info = iso_env.step(_world_action([0.5, 0.3, 0.3]))
    assert info["attempts"] == 1 and not term


def test_limits_are_the_same_for_every_action_form():
    from sbgrasp.envs.grasp_env import grasp_from_action
    from sbgrasp.grasp import MAX_DEPTH_M, MAX_WIDTH_M

    for width, depth, ok in ((MAX_WIDTH_M, MAX_DEPTH_M, True), (0.0, 0.0, True),
                             (np.float32(MAX_WIDTH_M), np.float32(MAX_DEPTH_M), True),
                             (MAX_WIDTH_M + 1e-4, 0.02, False), (0.05, MAX_DEPTH_M + 1e-4, False)):
        forms = [_world_action([0.5, 0, 0.1], closing=(0, 1, 0), width=width, depth=depth),
                 _row(width=float(width), depth=float(depth), rotation=np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0]])),
                 Grasp(rotation=np.array([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]]), translation=np.array([0.5, 0, 0.1]),
                       width=float(width), depth=float(depth))]
        for form in forms:
            if ok:
                g = grasp_from_action(form)
                assert np.linalg.det(g.rotation) == pytest.approx(1.0)
            else:
                with pytest.raises(GraspFormatError):
                    grasp_from_action(form)


@pytest.mark.parametrize("options, message", [
    ([("object", "block")], "options must be a dict"),
    ("object=block", "options must be a dict"),
    ({"objet": "block"}, "unknown option"),
    ({"object": 3}, "object name"),
    ({"object": ["block"]}, "object name"),
    ({"object": "blokc"}, "unknown object 'blokc'"),
    ({"pose_index": "0"}, "pose_index"),
    ({"pose_index": 1.0}, "pose_index"),
    ({"pose_index": True}, "pose_index"),
    ({"pose_index": -1}, "pose_index"),
])
def test_bad_reset_options_raise_value_error(iso_env, options, message):
    genv = iso_env.unwrapped
    scene = genv.scene
    with pytest.raises(ValueError, match=message):
        iso_env.reset(seed=0, options=options)
    assert genv.scene is scene  # the episode goes on


def test_reset_options_and_seed_checks(catalogue):
    env = gym.make("sbgrasp/ClutterGrasp-v0", catalogue=catalogue, num_objects=2, objects=["cube17", "can", "block"])
    with pytest.raises(ValueError, match="unknown option.*it takes: none"):
        env.reset(options={"object": "can"})
    for seed in (-1, "7", 1.5, True):
        with pytest.raises(ValueError, match="seed"):
            env.reset(seed=seed)
    env.reset(seed=0, options={})
    env.close()
    iso = gym.make("sbgrasp/IsolatedGrasp-v0", catalogue=catalogue, objects=["block"])
    _, info = iso.reset(seed=0, options={"object": "can", "pose_index": 7})  # any catalogue object; modulo poses
    assert info["objects_remaining"] == ["can"] and iso.unwrapped.scene.manifest.pose_index == 7
    iso.close()


@pytest.mark.parametrize("env_id, kwargs, message", [
    ("sbgrasp/IsolatedGrasp-v0", {"num_objects": 3}, "num_objects"),
    ("sbgrasp/IsolatedGrasp-v0", {"layout": "packed"}, "layout"),
    ("sbgrasp/ClutterGrasp-v0", {"pose_index": 1}, "pose_index"),
    ("sbgrasp/IsolatedGrasp-v0", {"max_attempts": 0}, "max_attempts"),
    ("sbgrasp/IsolatedGrasp-v0", {"objects": "block"}, "list of object names"),
    ("sbgrasp/IsolatedGrasp-v0", {"pose_index": -2}, "pose_index"),
    ("sbgrasp/IsolatedGrasp-v0", {"with_rgb": "yes"}, "with_rgb"),
    ("sbgrasp/IsolatedGrasp-v0", {"action_frame": "gripper"}, "action_frame"),
    ("sbgrasp/IsolatedGrasp-v0", {"noise": "fog"}, "noise"),
    ("sbgrasp/ClutterGrasp-v0", {"num_objects": (2, 9)}, "pool"),
    ("sbgrasp/ClutterGrasp-v0", {"num_objects": "many"}, "num_objects"),
])
def test_constructor_refuses_arguments_it_would_ignore_or_misread(catalogue, env_id, kwargs, message):
    kw = {"catalogue": catalogue, "objects": ["cube17", "can", "block"], **kwargs}
    with pytest.raises(ValueError, match=message):
        gym.make(env_id, **kw)


def test_each_env_overrides_the_scene_hooks_and_the_base_does_not_branch_on_the_kind():
    """The isolated / clutter differences are the subclasses' hooks: GraspEnv's own code never
    compares ``scene_kind``, and the base alone is refused before anything is built."""
    import ast
    import inspect

    from sbgrasp.envs import grasp_env as ge

    hooks = ("_check_scene_arguments", "_default_pool", "_accept_pool", "_reset_scene")
    for cls in (ge.IsolatedGraspEnv, ge.ClutterGraspEnv):
        assert all(h in vars(cls) for h in hooks), cls
    tree = ast.parse(inspect.getsource(ge.GraspEnv))
    kind_tests = [ast.unparse(n) for n in ast.walk(tree) if isinstance(n, ast.Compare)
                  and any(isinstance(x, ast.Attribute) and x.attr == "scene_kind" for x in ast.walk(n))]
    assert not kind_tests, kind_tests
    with pytest.raises(NotImplementedError, match="IsolatedGraspEnv or a ClutterGraspEnv"):
        ge.GraspEnv()


def test_close_is_idempotent_and_later_calls_fail_clearly(catalogue):
    env = gym.make("sbgrasp/IsolatedGrasp-v0", catalogue=catalogue, objects=["block"], render_mode="rgb_array",
                   action_frame="world")
    env.reset(seed=0)
    genv = env.unwrapped
    env.close()
    env.close()
    genv.close()
    assert genv.closed
    for call in (lambda: genv.reset(seed=0), lambda: genv.step(_world_action([0.5, 0, 0.1])), genv.render,
                 genv.probe, genv.observe, genv._observe, lambda: genv.is_reachable(_world_action([0.5, 0, 0.1])),
                 genv.workspace_box, genv.privileged_objects):
        with pytest.raises(RuntimeError, match="after close"):
            call()
    with pytest.raises(RuntimeError, match="after close"):
        env.reset(seed=0)  # through the wrappers too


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

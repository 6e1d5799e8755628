"""Gymnasium conformance: ``check_env`` with default and documented arguments, vector envs."""

import itertools
import os

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import sbgrasp  # noqa: F401  (registers the environments)
from sbgrasp.assets.primitives import primitive_catalogue
from sbgrasp.envs.registration import ENV_IDS
from sbgrasp.envs.vector import EnvFactory, make_vector_env
from sbgrasp.sim.noise import NOISE_MODELS

# Every documented option: render_mode x noise x action_frame x with_rgb x with_segmentation.
# By default a pairwise covering set (each value pair of any two options appears in some
# combination: 8 instead of 64); SBGRASP_ENV_CHECK_ALL=1 runs the full product.
NOISES = sorted(NOISE_MODELS)
_BINARY = ((None, "rgb_array"), ("camera", "world"), (False, True), (False, True))
_PAIRWISE_BITS = ((0, 0, 0, 0), (0, 0, 1, 1), (0, 1, 0, 1), (0, 1, 1, 0))  # and their complements


def _combinations():
    if os.environ.get("SBGRASP_ENV_CHECK_ALL", "") not in ("", "0"):
        return [(n, *rest) for n in NOISES for rest in itertools.product(*_BINARY)]
    out = []
    for noise, bits in zip(NOISES, _PAIRWISE_BITS):
        for b in (bits, tuple(1 - x for x in bits)):
            out.append((noise, *(values[i] for values, i in zip(_BINARY, b))))
    return out


COMBINATIONS = _combinations()

# the action space is in metres (not normalised to [-1, 1]) by design; gymnasium recommends otherwise
pytestmark = pytest.mark.filterwarnings("ignore:.*symmetric and normalized space")


@pytest.fixture(scope="module")
def catalogue(tmp_path_factory):
    return primitive_catalogue(tmp_path_factory.mktemp("primitives"))


def _small(env_id, catalogue):
    kw = {"catalogue": catalogue, "objects": ["cube17", "can", "block", "bar"]}
    if "Clutter" in env_id:
        kw["num_objects"] = (2, 3)
    return kw


def test_pairwise_set_covers_every_pair():
    assert len({c[0] for c in COMBINATIONS}) == len(NOISES) == 4
    for i, j in itertools.combinations(range(5), 2):
        seen = {(c[i], c[j]) for c in COMBINATIONS}
        values_i = NOISES if i == 0 else _BINARY[i - 1]
        values_j = _BINARY[j - 1]
        assert seen == set(itertools.product(values_i, values_j)), (i, j)


@pytest.mark.parametrize("env_id", [ENV_IDS[0], pytest.param(ENV_IDS[1], marks=pytest.mark.slow)])
def test_check_env_default_arguments(env_id):
    """As the issue asks: ``gym.make(id)`` with no arguments (the shipped library, 8 clutter attempts)."""
    env = gym.make(env_id)
    check_env(env.unwrapped)  # render modes and close() included
    env.close()


@pytest.mark.parametrize("noise, render_mode, action_frame, with_rgb, with_segmentation", COMBINATIONS)
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_check_env_documented_options(env_id, catalogue, noise, render_mode, action_frame, with_rgb,
                                      with_segmentation):
    env = gym.make(env_id, noise=noise, render_mode=render_mode, action_frame=action_frame, with_rgb=with_rgb,
                   with_segmentation=with_segmentation, **_small(env_id, catalogue))
    check_env(env.unwrapped, skip_render_check=render_mode is None)
    genv = env.unwrapped
    assert genv.cell_config.camera.noise == noise
    assert set(genv.observation_space.spaces) == ({"depth", "intrinsics", "cam_pose"}
                                                  | ({"rgb"} if with_rgb else set())
                                                  | ({"segmentation"} if with_segmentation else set()))
    env.close()


def _unreachable(n):
    """World-frame grasps the arm cannot reach: quick steps that still run the attempt code."""
    return np.tile(np.array([0.5, 0.3, 0.3, 0, 0, -1, 1, 0, 0, 0.04, 0.012], dtype=np.float32), (n, 1))


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_sync_vector_env(env_id, catalogue):
    kw = {**_small(env_id, catalogue), "action_frame": "world"}
    venv = gym.vector.SyncVectorEnv([EnvFactory(env_id, kw)] * 2)
    obs, info = venv.reset(seed=0)
    assert obs["depth"].shape == (2, 360, 640) and list(info["attempts"]) == [0, 0]
    for _ in range(2):  # the isolated episodes end at the first step: the second autoresets them
        obs, reward, terminated, truncated, info = venv.step(_unreachable(2))
        assert obs["depth"].shape == (2, 360, 640) and reward.shape == terminated.shape == (2,)
    # one EGL World per process: the first sub-env may render with EGL, the others TinyRenderer; info says so
    renderers = [e.unwrapped.renderer for e in venv.envs]
    assert list(info["renderer"]) == renderers and set(renderers[1:]) == {"tiny"}
    venv.close()
    # camera={"renderer": "tiny"}: every sub-env renders alike
    venv = make_vector_env(env_id, 2, camera={"renderer": "tiny"}, **kw)
    _, info = venv.reset(seed=0)
    assert list(info["renderer"]) == ["tiny", "tiny"]
    venv.close()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_async_vector_env(env_id, catalogue):
    kw = {**_small(env_id, catalogue), "action_frame": "world"}
    venv = make_vector_env(env_id, 2, asynchronous=True, **kw)  # spawned workers: picklable EnvFactory
    obs, info = venv.reset(seed=0)
    assert obs["depth"].shape == (2, 360, 640)
    obs, reward, terminated, truncated, info = venv.step(_unreachable(2))
    assert reward.shape == (2,) and list(info["attempts"]) == [1, 1]
    assert list(terminated) == ([True, True] if "Isolated" in env_id else [False, False])
    assert info["renderer"][0] == info["renderer"][1]  # one process each: the same renderer
    venv.close()

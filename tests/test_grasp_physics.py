"""The physics holds small objects: known-good grasps lift them, grasps that miss by 1 cm fail.

Known-good grasp: top-down through the object's centre, closing across its narrowest
horizontal extent, fingertips as deep as the table allows (3 mm clearance) or 4 cm.
"""

import gymnasium as gym
import numpy as np
import pytest

import sbgrasp  # noqa: F401
from sbgrasp.assets.primitives import primitive_catalogue

SMALL = [("cube17", 0), ("rod8", 2), ("marker20", 2), ("thin_handle", 0)]


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    cat = primitive_catalogue(tmp_path_factory.mktemp("prims"))
    e = gym.make("sbgrasp/IsolatedGrasp-v0", catalogue=cat, action_frame="world",
                 objects=[n for n, _ in SMALL], max_attempts=1)
    yield e
    e.close()


def known_good_action(env, miss_m: float | None = None) -> np.ndarray:
    """The known-good grasp; with ``miss_m`` shifted along the closing axis so the nearer jaw's
    inner face ends ``miss_m`` beyond the object's side (the object is not between the jaws)."""
    genv = env.unwrapped
    body = genv.scene.objects[0].body_id
    pb = genv.cell.world.pb
    pos, quat = pb.getBasePositionAndOrientation(body)
    R = np.asarray(pb.getMatrixFromQuaternion(quat)).reshape(3, 3)
    info = genv.builder.catalogue.get(genv.scene.objects[0].name)
    ext = np.asarray(info.bbox_m)
    # the object axes that lie horizontal; close across the narrower one
    horiz = [i for i in range(3) if abs(R[2, i]) < 0.5]
    i = min(horiz, key=lambda k: ext[k])
    closing = R[:, i].copy()
    closing[2] = 0.0
    closing /= np.linalg.norm(closing)
    lo, hi = pb.getAABB(body)
    top, height = hi[2], hi[2] - lo[2]
    width = min(0.1, float(ext[i]) + 0.02)
    fingertip_z = max(lo[2] + 0.003, top - 0.04)
    offset_m = 0.0 if miss_m is None else float(ext[i]) / 2 + width / 2 + miss_m
    point = np.array([pos[0], pos[1], top]) + offset_m * closing
    depth = top - fingertip_z
    return np.array([*point, 0, 0, -1, *closing, width, depth])


def _success_count(env, name, pose, seeds, miss=None):
    ok = 0
    for s in seeds:
        env.reset(seed=s, options={"object": name, "pose_index": pose})
        *_, info = env.step(known_good_action(env, miss))
        ok += info["outcome"] == "success"
    return ok


@pytest.mark.parametrize("name,pose", SMALL)
def test_small_objects_lift_quick(env, name, pose):
    assert _success_count(env, name, pose, range(4)) == 4


@pytest.mark.parametrize("name,pose", SMALL)
def test_missing_by_a_centimetre_fails(env, name, pose):
    assert _success_count(env, name, pose, range(2), miss=0.01) == 0


@pytest.mark.slow
@pytest.mark.parametrize("name,pose", SMALL)
def test_small_objects_lift_19_of_20(env, name, pose):
    assert _success_count(env, name, pose, range(100, 120)) >= 19

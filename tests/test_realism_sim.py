"""Realism factors in a PyBullet cell: ideal changes nothing, each factor under ``harsh`` changes
what it should (the rendered camera pose, the executed TCP pose, object and pad dynamics, the
mirror of the physics oracle), and one tiny trial run records the profile. Every test here needs
the simulator (a GraspCell); the draws and the stereo model alone: tests/test_realism.py."""

import dataclasses
import json
import os

import numpy as np
import pytest

from sbgrasp.sim.grasp_cell import GraspCell
from sbgrasp.grasp import Grasp
from sbgrasp.robot import diana7
from sbgrasp.sim import realism as R
from sbgrasp.sim.camera import CameraConfig
from sbgrasp.sim.cell import CellConfig

SEED = 7


def _cell(realism) -> GraspCell:
    # TinyRenderer everywhere: EGL is one per process, and the cells must render alike
    return GraspCell(CellConfig(camera=CameraConfig(renderer="tiny"), realism=realism))


@pytest.fixture(scope="module")
def ideal():
    c = _cell(R.RealismConfig())
    yield c
    c.close()


@pytest.fixture(scope="module")
def harsh():
    c = _cell(R.HARSH)
    yield c
    c.close()


def _top_down(cell: GraspCell, width=0.05) -> Grasp:
    body = cell.scene.objects[0].body_id
    lo, hi = cell.cell.world.pb.getAABB(body)
    R_ = np.stack([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]], axis=1)  # approach down, closing +y
    t = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, hi[2] - 0.004])
    return Grasp(rotation=R_, translation=t, width=width, depth=0.008)  # fingertips 12 mm below the top


def test_ideal_and_level_zero_change_nothing(ideal):
    zero = _cell(R.HARSH.with_level(0.0))
    try:
        frames, plans = [], []
        for c in (ideal, zero):
            c.reset_isolated("dice", 0, SEED)
            assert c.cell.realism_state is None and c.cell.camera.stereo is None
            f = c.observe()
            assert f.T_world_cam_rendered is None and np.array_equal(f.T_world_cam_true, f.T_world_cam)
            frames.append(f)
            plans.append(c.plan(_top_down(c)))
        assert np.array_equal(frames[0].depth_m, frames[1].depth_m)
        assert np.array_equal(frames[0].T_world_cam, frames[1].T_world_cam)
        assert np.array_equal(frames[0].T_world_cam, CellConfig().camera.T_world_cam)
        assert all(p.executed_grasp is None for p in plans)
        assert all(np.array_equal(a, b) for a, b in zip(plans[0].path, plans[1].path))
        pb = ideal.cell.world.pb
        body = ideal.scene.objects[0].body_id
        assert pb.getDynamicsInfo(body, -1)[1] == pytest.approx(ideal.catalogue.get("dice").friction)
        assert pb.getDynamicsInfo(ideal.cell.robot_id, ideal.cell.gripper.pad_links[0])[1] == diana7.PAD_FRICTION
    finally:
        zero.close()


def test_harsh_renders_from_a_perturbed_pose_and_gives_the_nominal_one(harsh, ideal):
    harsh.reset_isolated("dice", 0, SEED)
    ideal.reset_isolated("dice", 0, SEED)
    f, g = harsh.observe(), ideal.observe()
    offset = R.camera_offset(R.HARSH, SEED)
    assert np.array_equal(f.T_world_cam, CellConfig().camera.T_world_cam)  # what the detector gets
    assert np.allclose(f.T_world_cam_true, f.T_world_cam @ offset)
    moved = np.linalg.norm(f.T_world_cam_true[:3, 3] - f.T_world_cam[:3, 3])
    assert moved == pytest.approx(np.linalg.norm(offset[:3, 3])) and moved > 1e-4
    assert not np.array_equal(f.depth_clean_m, g.depth_clean_m)  # the world was seen from elsewhere
    # the ground-truth cloud is placed with the true pose: the object is where it is
    pts, labels = f.point_cloud("world", clean=True)
    body = harsh.scene.objects[0].body_id
    lo, hi = (np.asarray(v) for v in harsh.cell.world.pb.getAABB(body))
    on = pts[labels == body]
    assert len(on) and np.all((on >= lo - 2e-3) & (on <= hi + 2e-3))
    assert harsh.nearest_object(on.mean(axis=0)) == "dice"


def test_harsh_execution_misses_the_commanded_pose_by_the_drawn_offset(harsh):
    harsh.reset_isolated("dice", 0, SEED)
    commanded = _top_down(harsh)
    plan = harsh.plan(commanded)
    assert plan.reachable and plan.grasp_world is commanded and plan.executed_grasp is not None
    offset = R.execution_offset(R.HARSH, SEED, 0)
    assert np.allclose(plan.executed_grasp.pose(), commanded.pose() @ offset)
    # the arm goes to the executed pose, not the commanded one
    reached = harsh.cell.arm.fk_tcp_world(plan.path[-1])[:3, 3]
    target = diana7.tcp_target_from_grasp(plan.executed_grasp.rotation, plan.executed_grasp.translation,
                                          plan.executed_grasp.depth)[:3, 3]
    wanted = diana7.tcp_target_from_grasp(commanded.rotation, commanded.translation, commanded.depth)[:3, 3]
    assert np.linalg.norm(reached - target) < 1e-3
    miss = np.linalg.norm(reached - wanted)
    assert 0.3e-3 < miss < 6 * 2.0e-3  # a few times the 2 mm per-axis std at most
    # the next executed attempt has its own offset
    harsh.execute(plan)
    if harsh.scene.objects:
        nxt = harsh.plan(_top_down(harsh))
        assert not np.allclose(nxt.executed_grasp.pose(), nxt.grasp_world.pose() @ offset)


def test_harsh_object_and_pad_dynamics(harsh):
    pb = harsh.cell.world.pb
    got = {}
    for name in ("fork", "foam_brick"):
        harsh.reset_isolated(name, 0, SEED)
        body = harsh.scene.objects[0].body_id
        info = harsh.catalogue.get(name)
        draw = R.object_draw(R.HARSH, SEED, name, info.family, info.ycb_name, info.friction, info.bbox_m)
        dyn = pb.getDynamicsInfo(body, -1)
        assert dyn[1] == pytest.approx(draw.friction)
        assert dyn[0] == pytest.approx(max(info.mass_kg * draw.mass_scale, 0.005), rel=1e-6)
        assert harsh.cell.realism_state.objects[body] == draw
        got[name] = dyn[1]
    assert got["fork"] < got["foam_brick"]  # metal slips, foam grips
    pads = R.pad_draw(R.HARSH, SEED)
    for link in harsh.cell.gripper.pad_links:
        dyn = pb.getDynamicsInfo(harsh.cell.robot_id, link)
        assert dyn[1] == pytest.approx(pads.friction)
        assert dyn[9] == pytest.approx(pads.stiffness_n_per_m) and dyn[8] == pytest.approx(pads.damping_n_s_per_m)


def test_the_oracles_mirror_has_the_same_dynamics(harsh):
    harsh.reset_isolated("fork", 0, SEED)
    body = harsh.scene.objects[0].body_id
    mirror = harsh.probe()
    mpb = harsh._rehearsal.cell.world.pb
    real = harsh.cell.world.pb.getDynamicsInfo(body, -1)
    copy = mpb.getDynamicsInfo(mirror.id_map[body], -1)
    assert copy[0] == pytest.approx(real[0]) and copy[1] == pytest.approx(real[1])
    assert np.allclose(copy[3], real[3])  # the centre of mass moved alike
    mcell = harsh._rehearsal.cell
    assert mpb.getDynamicsInfo(mcell.robot_id, mcell.gripper.pad_links[0])[1] == pytest.approx(
        R.pad_draw(R.HARSH, SEED).friction)


def test_soft_pads_still_hold_a_known_good_grasp():
    """Pads at the harsh compliance and friction, nothing else: a centred top-down grasp of the
    17 mm dice still lifts it (the pads stay within what real pads do)."""
    c = _cell(R.HARSH.only("gripper"))
    try:
        lifted = 0
        for seed in (1, 2):
            c.reset_isolated("dice", 0, seed)
            lifted += c.execute(c.plan(_top_down(c, width=0.04))).outcome == "success"
        assert lifted == 2
    finally:
        c.close()


def test_one_tiny_run_records_the_profile(tmp_path, monkeypatch):
    from sbgrasp.trials.protocol import builtin_protocol
    from sbgrasp.trials.runner import RunOptions, run_trials

    monkeypatch.setenv("SBGRASP_INLINE", "1")
    proto = dataclasses.replace(builtin_protocol("isolated"), realism="realistic")
    run_trials(proto, "oracle", RunOptions(out_dir=str(tmp_path / "run"), limit=1, progress=False))
    config = json.loads((tmp_path / "run" / "config.json").read_text())
    assert config["protocol"]["realism"] == "realistic"
    assert config["env"]["cell"]["realism"] == R.REALISTIC.to_dict()
    md = (tmp_path / "run" / "report.md").read_text()
    assert "**Realism:** realistic (level 1)" in md and "| camera | rotation_std_deg | 0.2 deg (std per axis) |" in md
    rows = [json.loads(line) for line in (tmp_path / "run" / "attempts.jsonl").read_text().splitlines()]
    assert all(len(r["executed_grasp"]) == 17 for r in rows if r.get("grasp"))
    assert os.environ.get("SBGRASP_INLINE") == "1"

"""The cell core under the envs and the runner: plan once, execute as planned; no private access
from the trial runner; the settings that change results are in the configs; typed records."""

import ast
import dataclasses
from pathlib import Path

import numpy as np
import pytest

import sbgrasp
from sbgrasp.assets.primitives import primitive_catalogue
from sbgrasp.core.outcome import Outcome
from sbgrasp.envs.grasp_env import IsolatedGraspEnv
from sbgrasp.sim import grasp_cell as grasp_cell_module
from sbgrasp.sim.attempt import NO_IK_REASON, AttemptConfig, PathPlan
from sbgrasp.sim.cell import CellConfig
from sbgrasp.sim.grasp_cell import GraspCell
from sbgrasp.trials.records import AttemptRecord, TrialRecord
from sbgrasp.trials.results import ResultsWriter, load_run

PACKAGE = Path(sbgrasp.__file__).resolve().parent


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    cat = primitive_catalogue(tmp_path_factory.mktemp("primitives"))
    e = IsolatedGraspEnv(catalogue=cat, objects=["cube17"], action_frame="world", noise="none")
    yield e
    e.close()


def _top_down(genv, dz=0.0, width=0.06):
    obj = genv.scene.objects[0]
    lo, hi = genv.cell.world.pb.getAABB(obj.body_id)
    p = [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, hi[2] - 0.01 + dz]
    return np.array([*p, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0, width, 0.012])


# ----------------------------------------------------------------------------- no private access


def _private_names(path: Path) -> set[str]:
    """``_x`` members a module's classes define (methods, and attributes assigned on self)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.name.startswith("_") \
                and not node.name.startswith("__"):
            names.add(node.name)
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id == "self" \
                and node.attr.startswith("_") and not node.attr.startswith("__"):
            names.add(node.attr)
    return names


def test_trials_use_no_private_member_of_env_or_cell():
    """sbgrasp/trials/ reads no ``_x`` member of an env, a GraspCell or a Cell: neither one those
    classes define (whatever the variable is called), nor any ``_x`` of a variable named like an
    env or a cell."""
    private = set()
    for mod in ("envs/grasp_env.py", "sim/grasp_cell.py", "sim/cell.py"):
        private |= _private_names(PACKAGE / mod)
    assert {"_last_frame", "_observe", "_last_frame_T", "_state"} <= private
    env_like = {"env", "genv", "cell", "gcell", "grasp_cell", "unwrapped"}
    offences = []
    for path in sorted((PACKAGE / "trials").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if not isinstance(node, ast.Attribute) or not node.attr.startswith("_") or node.attr.startswith("__"):
                continue
            owner = node.value
            if isinstance(owner, ast.Name) and owner.id in ("self", "cls"):
                continue
            owner_name = owner.id if isinstance(owner, ast.Name) else getattr(owner, "attr", "")
            if node.attr in private or owner_name in env_like:
                offences.append(f"{path.name}:{node.lineno}: {ast.unparse(node)}")
    assert not offences, "private members of the env / cell used by the runner:\n" + "\n".join(offences)


# ----------------------------------------------------------------------------- plan once, execute as planned


def test_step_solves_ik_once(env, monkeypatch):
    env.reset(seed=3)
    calls = []
    real = grasp_cell_module.plan_grasp
    monkeypatch.setattr(grasp_cell_module, "plan_grasp", lambda *a, **k: calls.append(real(*a, **k)) or calls[-1])
    _, _, _, _, info = env.step(_top_down(env))
    assert len(calls) == 1 and info["outcome"] != "unreachable"
    found = calls[0]  # the typed plan of sbgrasp.sim.attempt
    assert isinstance(found, PathPlan) and found.reachable and found.reason == ""
    assert isinstance(found.flipped, bool) and len(found.path) == AttemptConfig().approach_waypoints + 1
    assert env.last_attempt.outcome is Outcome(info["outcome"])


def test_plan_then_execute_is_step(env):
    """A plan made and executed through the cell gives what step gives (same scene, same seed)."""
    env.reset(seed=5)
    _, _, _, _, info = env.step(_top_down(env))
    env.reset(seed=5)
    cell = env.grasp_cell
    plan = cell.plan(env.to_world(_top_down(env)))
    assert plan.reachable and plan.reason == "" and plan.ik_seed == (5, 2, 0)
    report = cell.execute(plan)
    assert report.outcome == info["outcome"] and report.lifted_name == info["lifted_object"]
    assert report.result.sim_time_s == info["sim_time_s"] and cell.attempts == 1
    with pytest.raises(ValueError, match="earlier state"):
        cell.execute(plan)  # executed once: the cell moved on


def test_approach_collision_names_the_body_the_link_and_the_force(env):
    """Jaws opened 4 mm over a 17 mm cube land a finger on it; the detail says what hit what."""
    import re

    env.reset(seed=3)
    _, _, _, _, info = env.step(_top_down(env, width=0.004))
    assert info["outcome"] == "collision"
    assert re.fullmatch(r"hit the scene during the approach: object \d+ \(finger_(left|right), \d+ N\)", info["detail"])
    env.reset(seed=3)
    cell = env.grasp_cell
    body = env.scene.objects[0].body_id
    report = cell.execute(cell.plan(env.to_world(_top_down(env, width=0.004)), target=body))
    assert report.outcome == "collision" and f"the target, object {body} (finger_" in report.result.detail


def test_stale_plan_refused_after_reset(env):
    env.reset(seed=1)
    plan = env.grasp_cell.plan(env.to_world(_top_down(env)))
    env.reset(seed=1)
    with pytest.raises(ValueError, match="plan again"):
        env.grasp_cell.execute(plan)


def test_unreachable_plan_says_why_and_executes_as_unreachable(env):
    env.reset(seed=2)
    far = np.array([1.6, 0.0, 0.05, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0, 0.05, 0.01])
    plan = env.grasp_cell.plan(env.to_world(far))
    assert not plan.reachable and "IK" in plan.reason
    assert not env.is_reachable(far)
    report = env.grasp_cell.execute(plan)
    assert report.outcome == "unreachable" and report.result.sim_time_s == 0.0
    assert report.outcome is Outcome.UNREACHABLE and report.result.detail == plan.reason == NO_IK_REASON


def test_a_plan_without_restarts_does_not_depend_on_the_stream(env):
    env.reset(seed=4)
    g = env.to_world(_top_down(env))
    a = env.grasp_cell.plan(g, ik_seed=0)
    b = env.grasp_cell.plan(g)
    assert not a.restarts_drawn and not b.restarts_drawn
    assert a.flipped == b.flipped and all(np.array_equal(p, q) for p, q in zip(a.path, b.path))


def test_no_grasp_bookkeeping_keeps_the_ik_stream(env):
    env.reset(seed=6)
    cell = env.grasp_cell
    stream = cell.attempt_ik_seed()
    cell.record_no_grasp()
    assert cell.no_grasps == 1 and cell.attempts == 0 and cell.attempt_ik_seed() == stream
    env.reset(seed=6)
    assert cell.no_grasps == 0


def test_cell_core_alone(tmp_path):
    """The core works without a gymnasium env (what a harness may hold directly)."""
    cat = primitive_catalogue(tmp_path / "prims")
    cell = GraspCell(CellConfig(), cat)
    try:
        cell.reset_isolated("cube17", 0, seed=9)
        frame = cell.observe()
        assert frame.depth_m.shape == (cell.config.camera.intrinsics.height, cell.config.camera.intrinsics.width)
        assert [o.name for o in cell.privileged_objects()] == ["cube17"]
        lo, hi = cell.workspace_box()
        assert hi[2] - lo[2] == pytest.approx(cell.config.workspace_height_m)
        top = cell.privileged_objects()[0].T_world_obj[:3, 3]
        assert cell.nearest_object(top + [0, 0, 0.02]) == "cube17"
    finally:
        cell.close()
    with pytest.raises(RuntimeError):
        cell.observe()


# ----------------------------------------------------------------------------- settings in the configs


def test_result_settings_are_in_the_configs_with_their_literal_values():
    att = AttemptConfig()
    assert (att.posture_jump_rad, att.open_max_time_s, att.release_settle_s, att.retreat_time_s,
            att.shake_move_time_s) == (0.8, 0.3, 0.2, 0.3, 0.2)
    cfg = CellConfig()
    assert (cfg.workspace_height_m, cfg.fallen_below_table_m, cfg.fallen_outside_margin_m,
            cfg.target_match_distance_m) == (0.35, 0.05, 0.10, 0.05)
    d = cfg.to_dict()
    for k in ("workspace_height_m", "fallen_below_table_m", "fallen_outside_margin_m", "target_match_distance_m"):
        assert k in d
    assert "posture_jump_rad" in d["attempt"]
    # a config.json written before these settings existed reads with today's values
    old = dict(d)
    for k in ("workspace_height_m", "fallen_below_table_m", "fallen_outside_margin_m", "target_match_distance_m"):
        del old[k]
    old["attempt"] = {k: v for k, v in d["attempt"].items()
                      if k not in ("posture_jump_rad", "open_max_time_s", "release_settle_s", "retreat_time_s",
                                   "shake_move_time_s")}
    assert CellConfig.from_dict(old) == CellConfig.from_dict(d)


# ----------------------------------------------------------------------------- records


class _Spec:
    index, seed, kind, pose_index, object_name = 3, 103, "isolated", 1, "fork"


def test_error_row_has_the_keys_of_before():
    row = TrialRecord.error_row(_Spec(), "x" * 5000, 1, "detector").to_dict()
    assert list(row) == ["trial", "seed", "kind", "status", "error", "error_kind", "retries", "objects",
                         "objects_placed", "removed", "objects_removed", "attempts", "successes", "wall_s",
                         "pose_index", "object"]
    assert len(row["error"]) == 4000


def test_writer_checks_rows_against_the_records(tmp_path):
    w = ResultsWriter(tmp_path / "run", fsync=False)
    w.write_config({"protocol": {"name": "p", "kind": "isolated"}, "detector": {"name": "d"}})
    rec = AttemptRecord(trial=0, seed=1, kind="isolated", attempt=0, outcome="no_grasp", success=False,
                        grasp=None, target_object="fork")
    w.append_attempt(rec)
    with pytest.raises(ValueError, match="unknown key"):
        w.append_attempt({**rec.to_dict(), "attempt": 1, "gripper_colour": "red"})
    with pytest.raises(ValueError, match="missing outcome"):
        w.append_attempt({k: v for k, v in rec.to_dict().items() if k != "outcome"})
    with pytest.raises(ValueError, match="unknown key"):
        w.append_trial({"trial": 0, "seed": 1, "kind": "isolated", "status": "done", "score": 1})
    w.append_trial(TrialRecord(trial=0, seed=1, kind="isolated", status="done", attempts=1, successes=0))
    run = load_run(tmp_path / "run")
    assert run.attempts[0] == {"trial": 0, "seed": 1, "kind": "isolated", "attempt": 0, "target_object": "fork",
                               "outcome": "no_grasp", "success": False, "grasp": None}
    assert AttemptRecord.from_dict(run.attempts[0]).to_dict() == run.attempts[0]


def test_every_shipped_result_row_fits_the_records():
    """The runs in docs/results (and runs/, when there) have no key the records do not know."""
    root = PACKAGE.parent

    def run_dirs(top):  # committed runs are packed (trials.jsonl.gz); a run of your own is not
        return sorted({p.parent for p in top.rglob("trials.jsonl*") if p.name in ("trials.jsonl", "trials.jsonl.gz")})

    committed = run_dirs(root / "docs" / "results")
    assert committed, "docs/results/ holds the committed runs behind the README: none found"
    for d in committed + run_dirs(root / "runs")[:20]:
        run = load_run(d, warn=False)
        if d in committed:
            assert run.attempts and run.trials, f"{d}: a committed run read back without rows"
        for a in run.attempts:
            AttemptRecord.check_keys(a, f"{d} attempt")
        for t in run.trials:
            TrialRecord.check_keys(t, f"{d} trial")
    assert dataclasses.is_dataclass(AttemptRecord)

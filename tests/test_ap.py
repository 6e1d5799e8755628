"""The AP evaluator: ground truth scores high, random ~0, shifted ground truth falls monotonically."""

import json

import numpy as np
import pytest

import trimesh  # noqa: F401  (a hard dependency: a broken install must fail, not skip)

from sbgrasp.evaluation.ap import (
    clip_widths, evaluate, grasp_nms, precision_at_k, read_grasp_file,
)
from sbgrasp.grasp import rotation_from_approach, save_grasps


@pytest.fixture(scope="session")
def tiny(tmp_path_factory):
    from sbgrasp.data.primitives import build_tiny_dataset

    root = tmp_path_factory.getbasetemp() / "sbgrasp_tiny"
    return {"data": build_tiny_dataset(root), "root": root}


@pytest.fixture(scope="module")
def gt_dir(tiny, tmp_path_factory):
    from sbgrasp.data.groundtruth import write_ground_truth

    out = tmp_path_factory.mktemp("gt")
    write_ground_truth(tiny["data"], out, split="seen", per_object=60, seed=0)
    return out


def _write_variant(src, dst, fn):
    for f in src.glob("*/*.npy"):
        g = np.load(f).astype(np.float64)
        (dst / f.parent.name).mkdir(parents=True, exist_ok=True)
        save_grasps(dst / f.parent.name / f.name, fn(g, f))


def test_ground_truth_scores_high_and_random_about_zero(tiny, gt_dir, tmp_path):
    rep = evaluate(gt_dir, tiny["data"], split="seen")
    std = rep["splits"]["seen"]["standard"]
    assert std["AP"] > 80 and std["AP_0.8"] > 80 and std["AP_0.4"] > 80
    assert rep["splits"]["seen"]["scale"]["AP_M"] > 50
    from scipy.spatial.transform import Rotation

    def rand(g, f):
        rng = np.random.default_rng([int(f.stem), len(f.parent.name)])
        n = 300
        r = np.zeros((n, 17))
        r[:, 0] = rng.random(n)
        r[:, 1] = rng.uniform(0.01, 0.1, n)
        r[:, 2] = 0.02
        r[:, 3] = rng.choice([0.01, 0.02, 0.03, 0.04], n)
        r[:, 4:13] = Rotation.random(n, random_state=int(rng.integers(1 << 30))).as_matrix().reshape(n, 9)
        lo, hi = g[:, 13:16].min(0) - 0.05, g[:, 13:16].max(0) + 0.05
        r[:, 13:16] = rng.uniform(lo, hi, (n, 3))
        r[:, 16] = -1
        return r

    _write_variant(gt_dir, tmp_path, rand)
    rr = evaluate(tmp_path, tiny["data"], split="seen")
    assert rr["splits"]["seen"]["standard"]["AP"] < 3.0
    assert rr["splits"]["seen"]["scale"]["mean"] < 3.0


def test_ap_falls_monotonically_with_shift(tiny, gt_dir, tmp_path):
    aps, scale = [], []
    for shift in (0.0, 0.005, 0.01, 0.02):
        def fn(g, f, s=shift):
            rng = np.random.default_rng(1)
            d = rng.normal(size=(len(g), 3))
            g = g.copy()
            g[:, 13:16] += s * d / np.linalg.norm(d, axis=1, keepdims=True)
            return g

        out = tmp_path / f"s{shift}"
        _write_variant(gt_dir, out, fn)
        r = evaluate(out, tiny["data"], split="seen")
        aps.append(r["splits"]["seen"]["standard"]["AP"])
        scale.append(r["splits"]["seen"]["scale"]["mean"])
    assert all(a > b for a, b in zip(aps, aps[1:])), aps
    assert aps[-1] < 0.5 * aps[0]
    assert scale[0] > scale[-1]


def test_nms_suppresses_near_duplicates_only():
    R = rotation_from_approach(np.array([0.0, 0.0, -1.0]), 0.0)
    R90 = rotation_from_approach(np.array([0.0, 0.0, -1.0]), np.pi / 2)

    def row(score, t, Rm):
        r = np.zeros(17)
        r[0], r[1], r[2], r[3] = score, 0.05, 0.02, 0.02
        r[4:13] = Rm.reshape(9)
        r[13:16] = t
        return r

    g = np.stack([row(0.9, (0, 0, 0), R), row(0.8, (0.01, 0, 0), R), row(0.7, (0.01, 0, 0), R90),
                  row(0.6, (0.05, 0, 0), R)])
    kept = grasp_nms(g)
    np.testing.assert_allclose(kept[:, 0], [0.9, 0.7, 0.6])


def test_precision_at_k_hand_case():
    s = np.array([0.2, -1, 0.8, 1.2])
    p = precision_at_k(s, np.array([0.4, 1.2]), 5)
    np.testing.assert_allclose(p[:, 0], [1, 1 / 2, 1 / 3, 1 / 4, 1 / 5])
    np.testing.assert_allclose(p[:, 1], [1, 1 / 2, 2 / 3, 3 / 4, 3 / 5])


def test_widths_are_clipped_not_rejected(tmp_path):
    g = np.zeros((2, 17))
    g[:, 4:13] = np.eye(3).reshape(9)
    g[0, 1], g[1, 1] = 0.12, -0.01
    np.save(tmp_path / "0000.npy", g.astype(np.float32))
    back = read_grasp_file(tmp_path / "0000.npy")
    assert back[0, 1] == pytest.approx(0.10) and back[1, 1] == 0.0
    assert clip_widths(g)[0, 1] == pytest.approx(0.10)


def test_eval_ap_command(tiny, gt_dir, tmp_path, capsys):
    from sbgrasp.cli import main

    out = tmp_path / "report.json"
    assert main(["eval-ap", "--grasps", str(gt_dir), "--data", str(tiny["data"]), "--split", "seen",
                 "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "AP_0.8" in text and "AP_S" in text and "not comparable" in text
    rep = json.loads(out.read_text())
    assert rep["splits"]["seen"]["standard"]["AP"] > 80 and rep["config"]["top_k"] == 50
    assert rep["scale_config"]["top_k"] == 20 and rep["scale_config"]["per_object"] == 5
    assert "similar" not in rep["splits"]


def test_eval_ap_runs_a_detector_on_the_test_frames_and_resumes(tiny, tmp_path, capsys):
    from sbgrasp.cli import main
    from sbgrasp.data.layout import DatasetDir
    from sbgrasp.evaluation.predict import predict_dataset

    gdir = tmp_path / "grasps"
    assert main(["eval-ap", "--detector", "antipodal", "--grasps", str(gdir), "--data", str(tiny["data"]),
                 "--split", "seen", "--out", str(tmp_path / "r.json")]) == 0
    ds = DatasetDir(tiny["data"])
    want = {(sid, f) for sid in ds.scenes("seen") for f in ds.frames(sid)}
    files = {(p.parent.name, int(p.stem)) for p in gdir.glob("*/*.npy")}
    assert files == want
    rep = json.loads((tmp_path / "r.json").read_text())
    assert rep["missing_grasp_files"] == 0 and rep["num_grasps"] > 0
    again = predict_dataset("antipodal", tiny["data"], gdir, splits=("seen",))
    assert again["frames_predicted_now"] == 0 and again["frames"] == len(want)
    with pytest.raises(ValueError, match="privileged"):
        predict_dataset("oracle", tiny["data"], tmp_path / "o", splits=("seen",))


def test_ap_tables_pair_rows_give_paired_differences_and_the_ap_s_ratio():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "scripts" / "ap_tables.py"
    spec = importlib.util.spec_from_file_location("ap_tables", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)

    def report(ap_s):
        return {"data_dir": "d", "per_frame": [{"scene_id": i, "frame": 0, "AP": 10.0, "AP_S": s, "AP_M": 5.0,
                                                "AP_L": 7.0} for i, s in enumerate(ap_s)]}

    a = report([2.0, 4.0, 6.0, 8.0] * 5)
    b = report([3.0, 6.0, 9.0, 12.0] * 5)  # 1.5x on every frame
    lines = mod.pair_rows({"a": a, "b": b}, ["a,b"])
    row = lines[-1].split("|")
    assert row[1].strip() == "b vs a" and row[2].strip() == "20"   # 20 piles of one view each
    assert row[3].strip().startswith("+0.0")
    assert row[4].strip().startswith("+2.5") and float(row[4].split("p ")[1].rstrip(") ")) < 0.05
    assert row[7].strip() == "1.50 [1.50, 1.50]"  # the ratio of mean AP_S: exactly 1.5 on every pile
    with pytest.raises(SystemExit, match="different datasets"):
        mod.pair_rows({"a": a, "b": dict(b, data_dir="other")}, ["a,b"])

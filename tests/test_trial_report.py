"""Run comparison (pairing, warnings, paired tests) and reports (Markdown, self-contained HTML, plots)."""

from __future__ import annotations

import argparse
import base64
import json
import re
import subprocess
import sys

import numpy as np
import pytest
from scipy import stats as st

from sbgrasp.trials.compare import compare_runs, dict_differences, format_comparison, run_compare
from sbgrasp.trials.report import config_highlights, write_comparison_report, write_report
from sbgrasp.trials.results import ResultsWriter
from synthetic_runs import write_synthetic_run

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def env(dt=1 / 240, iters=100, noise="d435"):
    return {"cell": {"physics": {"dt_s": dt, "solver_iterations": iters}, "gripper": {"grip_force_n": 40.0},
                     "camera": {"noise": noise, "renderer": "tiny"}}}


def isolated_run(run_dir, first_success, detector, seeds=None, env_=None, protocol_extra=None, numerics=None):
    """One isolated trial per entry of ``first_success`` (bool); a failed first attempt is followed
    by a successful second one, so pooled SR and first-attempt SR differ."""
    w = ResultsWriter(run_dir, fsync=False)  # throw-away records: skip the fsync to keep the test fast
    w.write_config({"protocol": {"name": "isolated_gss", "kind": "isolated", "seed": 0, **(protocol_extra or {})},
                    "detector": {"name": detector}, "env": env_ if env_ is not None else env(),
                    "sbgrasp_version": "test", "started": "2024-05-01T12:00:00",
                    **({"numerics": numerics} if numerics else {})})
    for i, ok in enumerate(first_success):
        seed = seeds[i] if seeds is not None else 1000 + i
        outs = ["success"] if ok else ["slipped", "success"]
        for j, o in enumerate(outs):
            w.append_attempt({"trial": i, "seed": seed, "kind": "isolated", "attempt": j, "target_object": "key",
                              "scale_class": "GSS", "outcome": o, "success": o == "success",
                              "lifted_object": "key" if o == "success" else None, "grasp": [0.0] * 17,
                              "grasp_width_m": 0.02, "timings_s": {"detect": 0.1, "motion": 0.5},
                              "sim_time_s": 3.0})
        w.append_trial({"trial": i, "seed": seed, "kind": "isolated", "status": "done", "error": None, "retries": 0,
                        "objects": ["key"], "objects_placed": 1, "removed": ["key"], "objects_removed": 1,
                        "attempts": len(outs), "successes": 1, "wall_s": 5.0, "pose_index": i % 3})
    return run_dir


# ----------------------------------------------------------------------------- compare


def test_dict_differences_lists_keys():
    diffs = dict_differences({"a": 1, "b": {"c": 2, "d": [1, 2]}}, {"a": 1, "b": {"c": 3, "d": [1, 2]}, "e": 0})
    assert [d[0] for d in diffs] == ["b.c", "e"]
    assert dict_differences({"x": 1.0}, {"x": 1}) == []


def test_compare_isolated_mcnemar_on_first_attempts(tmp_path):
    rng = np.random.default_rng(0)
    fa = rng.random(30) < 0.5
    fb = rng.random(30) < 0.85
    a = isolated_run(tmp_path / "a", fa, "baseline")
    b = isolated_run(tmp_path / "b", fb, "full")
    r = compare_runs(a, b, quiet=True)
    assert r["kind"] == "isolated" and r["n_pairs"] == 30 and r["warnings"] == []
    t = r["tests"]["first_attempt_sr"]
    b_disc, c_disc = int(np.sum(fa & ~fb)), int(np.sum(~fa & fb))
    assert (t["a_only_success"], t["b_only_success"]) == (b_disc, c_disc)
    exact = st.binomtest(b_disc, b_disc + c_disc, 0.5).pvalue
    assert t["p_exact"] == pytest.approx(exact)
    at = st.binom.pmf(c_disc, b_disc + c_disc, 0.5)
    assert t["p"] == pytest.approx(min(1.0, exact - at))   # mid-p: the observed split at half weight
    assert "mid-p McNemar" in t["test"]
    assert t["diff"] == pytest.approx(fb.mean() - fa.mean())
    assert t["ci95"][0] <= t["diff"] <= t["ci95"][1]
    sr = r["tests"]["sr"]
    n_a, n_b = 30 + int((~fa).sum()), 30 + int((~fb).sum())
    assert sr["a"] == pytest.approx(30 / n_a) and sr["b"] == pytest.approx(30 / n_b)
    assert sr["diff"] == pytest.approx(30 / n_b - 30 / n_a)
    assert r["a"]["sr"] == pytest.approx(30 / n_a) and r["b"]["detector"] == "full"
    assert compare_runs(a, b, quiet=True) == r  # deterministic
    # what 30 pairs can resolve from A's rate: the brief's "about 25 points"
    from sbgrasp.trials.stats import mcnemar_power

    res = t["resolvable_80"]
    assert 0.2 < res["up"] < 0.45 and 0.2 < res["down"] < 0.45
    assert mcnemar_power(t["a"], t["a"] + res["up"], 30) >= 0.8 > mcnemar_power(t["a"], t["a"] + res["up"] - 0.01, 30)
    assert "resolvable" in format_comparison(r)


def test_compare_warns_on_protocol_and_env_mismatch(tmp_path, capsys):
    a = isolated_run(tmp_path / "a", [True, False, True], "baseline")
    b = isolated_run(tmp_path / "b", [True, True, True], "full", env_=env(dt=1 / 1000, noise="none"),
                     protocol_extra={"poses": 3})
    r = compare_runs(a, b)
    text = " ".join(r["warnings"])
    assert "protocol" in text and "protocol.poses" in text
    assert "env.cell.physics.dt_s" in text and "env.cell.camera.noise" in text
    assert "solver_iterations" not in text  # only the keys that differ are listed
    assert "WARNING" in capsys.readouterr().err
    assert "WARNING" in format_comparison(r)
    assert r["n_pairs"] == 3  # still compared, but flagged


def test_compare_warns_when_the_runs_rounded_differently(tmp_path):
    """Runs from machines whose NumPy used other SIMD kernels: the same seed may have settled into
    another scene, so the pairing is flagged (runs recorded before the report existed are not)."""
    num = {"machine": "x86_64", "numpy": "2.4.6", "numpy_simd": "X86_V3"}
    a = isolated_run(tmp_path / "a", [True, False, True], "baseline", numerics=num)
    b = isolated_run(tmp_path / "b", [True, True, True], "full", numerics={**num, "numpy_simd": "AVX512_ICL"})
    c = isolated_run(tmp_path / "c", [True, True, True], "full", numerics=dict(num))
    old = isolated_run(tmp_path / "old", [True, True, True], "full")
    assert any("floating point differs" in w and "numpy_simd" in w for w in compare_runs(a, b, quiet=True)["warnings"])
    for other in (c, old):
        assert not any("floating point" in w for w in compare_runs(a, other, quiet=True)["warnings"])


def test_compare_pairs_by_index_and_seed(tmp_path):
    a = isolated_run(tmp_path / "a", [True] * 6, "baseline", seeds=[10, 11, 12, 13, 14, 15])
    b = isolated_run(tmp_path / "b", [False] * 5, "full", seeds=[10, 11, 99, 13, 14])
    r = compare_runs(a, b, quiet=True)
    assert r["n_pairs"] == 4 and r["paired_trials"] == [0, 1, 3, 4]
    assert r["unpaired"]["seed_mismatch"] == [2] and r["unpaired"]["only_a"] == [5]
    assert any("different seeds" in w and "2" in w for w in r["warnings"])
    assert any("no counterpart in B" in w for w in r["warnings"])
    assert r["tests"]["first_attempt_sr"]["a_only_success"] == 4


def test_compare_clutter_scene_permutation(tmp_path):
    a = write_synthetic_run(tmp_path / "a", kind="clutter", n_trials=15, detector="baseline", p_success=0.55)
    b = write_synthetic_run(tmp_path / "b", kind="clutter", n_trials=15, detector="full", p_success=0.9, n_errors=1)
    r = compare_runs(a, b, quiet=True)
    assert r["kind"] == "clutter" and r["n_pairs"] == 14 and r["unpaired"]["errored"] == [14]
    assert any("errored" in w for w in r["warnings"])
    assert set(r["tests"]) == {"sr", "scr"}
    for key in ("sr", "scr"):
        t = r["tests"][key]
        assert t["diff"] == pytest.approx(t["b"] - t["a"])
        assert t["ci95"][0] <= t["diff"] <= t["ci95"][1] and 0.0 <= t["p"] <= 1.0
    assert r["tests"]["scr"]["diff"] > 0 and r["a"]["scr"] is not None
    table = format_comparison(r)
    assert "SCR" in table and "permutation" in table and "over scenes" in table
    for key in ("sr", "scr"):   # 14 scenes: every one of the 2^14 swap patterns, no Monte Carlo error
        assert r["tests"][key]["method"] == "exact" and r["tests"][key]["n_patterns"] == 2 ** 14
        assert r["tests"][key]["resolvable_80"] > 0

    out = write_comparison_report(r, tmp_path / "cmp.md")
    md = out.read_text()
    assert "| SCR |" in md and "WARNING" in md and "B - A" in md


def test_compare_kind_mismatch_gives_no_test(tmp_path):
    a = write_synthetic_run(tmp_path / "a", kind="clutter", n_trials=3)
    b = write_synthetic_run(tmp_path / "b", kind="isolated", n_trials=3)
    r = compare_runs(a, b, quiet=True)
    assert r["n_pairs"] == 0 and r["tests"] == {} and any("kinds differ" in w for w in r["warnings"])
    assert "no paired test" in format_comparison(r)


def test_run_compare_cli_entry(tmp_path, capsys):
    a = isolated_run(tmp_path / "a", [True, False, True, True], "baseline")
    b = isolated_run(tmp_path / "b", [True, True, True, True], "full")
    assert run_compare(argparse.Namespace(a=str(a), b=str(b), json=True)) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["n_pairs"] == 4 and data["tests"]["first_attempt_sr"]["b_only_success"] == 1
    assert run_compare(argparse.Namespace(a=str(a), b=str(b), json=False, report=str(tmp_path / "c.md"))) == 0
    assert "SR first attempt" in capsys.readouterr().out and (tmp_path / "c.md").exists()
    assert run_compare(argparse.Namespace(a=str(a), b=str(tmp_path / "missing"), json=False)) == 1
    assert "error" in capsys.readouterr().err


# ----------------------------------------------------------------------------- report


def _png_ok(data: bytes) -> bool:
    import matplotlib.image as mpimg
    import io

    img = mpimg.imread(io.BytesIO(data), format="png")
    return data.startswith(PNG_MAGIC) and img.ndim == 3 and img.shape[0] > 50 and img.shape[1] > 50


def test_write_report_clutter(tmp_path):
    import matplotlib.pyplot as plt

    figs_before = plt.get_fignums()
    run_dir = write_synthetic_run(tmp_path / "run", kind="clutter", n_trials=10, detector="full", n_errors=1)
    (run_dir / "videos").mkdir()
    (run_dir / "videos" / "trial_0003.mp4").write_bytes(b"\x00")
    md_path, html_path = write_report(run_dir)
    assert md_path == run_dir / "report.md" and html_path == run_dir / "report.html"
    summary = json.loads((run_dir / "summary.json").read_text())
    sr_text = f"{100 * summary['sr']:.1f} %"
    scr_text = f"{100 * summary['scr']:.1f} %"

    md = md_path.read_text()
    assert sr_text in md and scr_text in md
    assert "physics dt 1/240 s" in md and "solver iterations 100" in md and "grip force 40.0 N" in md
    assert "camera noise d435" in md and "renderer tiny" in md
    assert "](plots/outcomes.png)" in md and "](plots/scale_classes.png)" in md
    assert "[trial_0003.mp4](videos/trial_0003.mp4)" in md
    assert "Errored trials" in md and "synthetic failure" in md

    html = html_path.read_text()
    assert html.startswith("<!DOCTYPE html>") and sr_text in html and scr_text in html
    images = re.findall(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', html)
    assert len(images) == 4
    assert all(_png_ok(base64.b64decode(s)) for s in images)
    assert 'href="videos/trial_0003.mp4"' in html
    assert "plots/" not in html  # nothing outside the file is needed for the plots

    pngs = sorted(p.name for p in (run_dir / "plots").glob("*.png"))
    assert pngs == ["objects.png", "outcomes.png", "scale_classes.png", "timing.png"]
    assert all(_png_ok(p.read_bytes()) for p in (run_dir / "plots").glob("*.png"))
    assert plt.get_fignums() == figs_before  # no figure left open


def test_write_report_isolated_minimal_config_and_empty_run(tmp_path):
    run_dir = isolated_run(tmp_path / "iso", [True, False, True], "baseline", env_={})
    md_path, html_path = write_report(run_dir)
    md = md_path.read_text()
    assert "SR, first attempt per trial" in md and "66.7 %" in md and "Settings:" not in md
    assert "No videos recorded." in md and "SCR" not in md
    assert "<img" in html_path.read_text()

    empty = tmp_path / "empty"
    ResultsWriter(empty).write_config({"protocol": {"name": "p", "kind": "clutter"}, "detector": {"name": "d"}})
    md_path, html_path = write_report(empty)
    assert "| SR (successes / attempts) | - |" in md_path.read_text()
    assert "<img" not in html_path.read_text() and not list((empty / "plots").glob("*.png"))


def test_config_highlights_tolerate_layouts():
    flat = {"env": {"physics": {"dt": 0.001, "solver_iterations": 50}, "camera": {"noise": {"name": "kinect"}}}}
    assert dict(config_highlights(flat)) == {"physics dt": "1/1000 s (1 ms)", "solver iterations": "50",
                                             "camera noise": "kinect"}
    assert config_highlights({}) == []
    floors = [dict(config_highlights({"env": {"cell": {"physics": {"min_object_mass_kg": v}}}}))
              for v in (0.005, 0.0)]
    assert floors == [{"object mass floor": "5 g"}, {"object mass floor": "none"}]


def test_trials_layer_never_imports_the_simulator():
    code = ("import sys; import sbgrasp.trials.results, sbgrasp.trials.stats, sbgrasp.trials.summary, "
            "sbgrasp.trials.compare, sbgrasp.trials.report; "
            "bad = [m for m in sys.modules if m.split('.')[0] in ('pybullet', 'torch') or m.startswith('sbgrasp.sim')]; "
            "assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_reports_show_only_their_kinds_settings():
    from sbgrasp.trials.protocol import Protocol, fields_of_kind

    iso = fields_of_kind(Protocol(name="i", kind="isolated").to_dict(), "isolated")
    clu = fields_of_kind(Protocol(name="c", kind="clutter").to_dict(), "clutter")
    assert "poses_per_object" in iso and not {"layout", "num_objects", "scenes", "max_attempts"} & set(iso)
    assert {"layout", "num_objects", "scenes"} <= set(clu) and "poses_per_object" not in clu
    assert "objects" in iso and "objects" in clu and "noise" in iso and "noise" in clu

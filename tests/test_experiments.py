"""Experiment specs and the tables rendered from their runs (synthetic runs: no simulator)."""

from __future__ import annotations

import json

import pytest
from synthetic_runs import write_synthetic_run

from sbgrasp.experiments.render import render, splice_headline, stale_files, write
from sbgrasp.experiments.spec import SpecError, load_spec
from sbgrasp.trials.protocol import builtin_protocol


def _run(root, run_id, protocol, detector, p, overrides=None, n_trials=30):
    proto = builtin_protocol(protocol)
    if overrides:
        proto = proto.with_overrides(**{s: {**getattr(proto, s), **v} for s, v in overrides.items()})
    n = proto.scenes if proto.kind == "clutter" else n_trials
    d = write_synthetic_run(root / "results" / run_id, kind=proto.kind, n_trials=n, detector=detector, p_success=p)
    cfg = json.loads((d / "config.json").read_text())
    cfg["protocol"] = proto.to_dict()
    (d / "config.json").write_text(json.dumps(cfg))
    return d


def _spec(root, **extra):
    spec = {"name": "t", "title": "A test table", "results_dir": "results",
            "runs": [{"id": "c_base", "protocol": "clutter", "detector": "baseline"},
                     {"id": "c_full", "protocol": "clutter", "detector": "full"},
                     {"id": "i_base", "protocol": "isolated", "detector": "baseline"},
                     {"id": "i_full", "protocol": "isolated", "detector": "full"}],
            "planned": [["c_base", "c_full"], ["i_base", "i_full"]], **extra}
    (root / "experiments").mkdir(exist_ok=True)
    path = root / "experiments" / "t.json"
    path.write_text(json.dumps(spec))
    return load_spec(path)


@pytest.fixture
def root(tmp_path):
    _run(tmp_path, "c_base", "clutter", "baseline", 0.4)
    _run(tmp_path, "c_full", "clutter", "full", 0.8)
    _run(tmp_path, "i_base", "isolated", "baseline", 0.5)
    _run(tmp_path, "i_full", "isolated", "full", 0.9)
    return tmp_path


def test_render_tables_from_runs_and_check_them(root):
    spec = _spec(root)
    r = render(spec)
    assert r.problems == []
    md = r.files["table.md"]
    assert "A test table" in md and "| baseline | clutter |" in md and "| full vs baseline |" in md
    data = json.loads(r.files["table.json"])
    comps = data["comparisons"]
    assert [c["figure"] for c in comps] == ["clutter SR", "SCR", "isolated SR"]
    holm = sorted(c["p_holm"] for c in comps)
    assert all(c["p_holm"] >= c["p"] for c in comps) and holm[-1] <= 1.0
    assert "permutation" in comps[0]["test"] and "mid-p McNemar" in comps[2]["test"]
    assert (root / "results" / "plots" / "sr.png").is_file()
    assert stale_files(spec, r) == ["results/table.md", "results/table.json"]
    write(spec, r)
    assert stale_files(spec, render(spec, plots=False)) == []
    # a run changes behind the table: the committed table is stale
    with (root / "results" / "c_full" / "trials.jsonl").open("r+") as f:
        rows = [json.loads(line) for line in f]
        rows[0]["objects_removed"] = 0
        rows[0]["removed"] = []
        f.seek(0)
        f.truncate()
        f.write("".join(json.dumps(x) + "\n" for x in rows))
    assert "results/table.md" in stale_files(spec, render(spec, plots=False))


def test_missing_unfinished_or_mismatched_runs_are_problems(root):
    spec = _spec(root, weights={"baseline": "0123456789abcdef"})
    r = render(spec, plots=False)
    assert any("weights" in p and "0123456789abcdef" in p for p in r.problems)
    (root / "results" / "i_full" / "config.json").unlink()
    r = render(spec, plots=False)
    assert any(p.startswith("i_full: no run") for p in r.problems)
    assert "Incomplete" in r.files["table.md"] and "missing run" in r.files["table.md"]
    spec2 = _spec(root)
    cfg = json.loads((root / "results" / "c_full" / "config.json").read_text())
    cfg["detector"]["name"] = "full+obs"
    (root / "results" / "c_full" / "config.json").write_text(json.dumps(cfg))
    assert any("ran detector 'full+obs'" in p for p in render(spec2, plots=False).problems)


def test_overrides_must_match_the_recorded_protocol(root):
    spec = _spec(root)
    raw = json.loads(spec.path.read_text())
    raw["runs"][0]["physics"] = {"min_object_mass_kg": 0.0}
    spec.path.write_text(json.dumps(raw))
    spec = load_spec(spec.path)
    assert spec.runs[0].variant == "physics.min_object_mass_kg=0.0"
    assert any("another protocol" in p for p in render(spec, plots=False).problems)
    _run(root, "c_base", "clutter", "baseline", 0.4, overrides={"physics": {"min_object_mass_kg": 0.0}})
    assert render(spec, plots=False).problems == []


def test_a_run_of_another_table_is_read_from_its_folder(root):
    spec = _spec(root)
    raw = json.loads(spec.path.read_text())
    (root / "elsewhere").mkdir()
    (root / "results" / "i_full").rename(root / "elsewhere" / "i_full")
    assert any(p.startswith("i_full: no run") for p in render(load_spec(spec.path), plots=False).problems)
    raw["runs"][3]["folder"] = "elsewhere/i_full"
    spec.path.write_text(json.dumps(raw))
    spec = load_spec(spec.path)
    assert spec.run_dir(spec.run("i_full")) == root / "elsewhere" / "i_full"
    assert render(spec, plots=False).problems == []
    for bad in ("/abs/path", "../outside"):
        raw["runs"][3]["folder"] = bad
        spec.path.write_text(json.dumps(raw))
        with pytest.raises(SpecError, match="folder must be a path inside the repository"):
            load_spec(spec.path)


def test_bad_specs_name_the_field(tmp_path):
    (tmp_path / "experiments").mkdir()
    path = tmp_path / "experiments" / "bad.json"
    for spec, msg in [({"name": "x", "title": "t", "results_dir": "r", "runs": [], "bogus": 1}, "unknown field"),
                      ({"name": "x", "title": "t", "results_dir": "r"}, "'runs' is missing"),
                      ({"name": "x", "title": "t", "results_dir": "r",
                        "runs": [{"id": "a/b", "protocol": "clutter", "detector": "x"}]}, "may hold only"),
                      ({"name": "x", "title": "t", "results_dir": "r",
                        "runs": [{"id": "a", "protocol": "clutter", "detector": "x"}],
                        "planned": [["a", "zz"]]}, "planned")]:
        path.write_text(json.dumps(spec))
        with pytest.raises(SpecError, match=msg):
            load_spec(path)
    with pytest.raises(SpecError, match="not found"):
        load_spec(tmp_path / "nope.json")


def test_splice_headline():
    text = "intro\n<!-- results:t (rendered by `sbgrasp experiments render`; do not edit) -->\nold\n<!-- /results:t -->\nend\n"
    out = splice_headline(text, "t", "| new |\n")
    assert "old" not in out and "| new |" in out and out.endswith("<!-- /results:t -->\nend\n")
    assert splice_headline("no markers", "t", "x") == "no markers"


def test_shipped_specs_load():
    from sbgrasp.experiments.spec import specs_dir

    specs = sorted(specs_dir().glob("*.json"))
    assert specs
    for path in specs:
        spec = load_spec(path)
        for run in spec.runs:
            run.protocol_object()  # every protocol and override exists


def test_committed_tables_match_their_runs():
    """What CI checks: every committed table (and the README's blocks) is what its runs give."""
    import argparse

    from sbgrasp.experiments.commands import render_cmd

    assert render_cmd(argparse.Namespace(specs=[], check=True, readme=None)) == 0


def test_committed_clutter_gain_analysis_matches_its_runs(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    out = tmp_path / "clutter_gain.md"
    subprocess.run([sys.executable, str(root / "scripts" / "clutter_gain.py"), "--out", str(out)], check=True,
                   capture_output=True, cwd=root)
    committed = root / "docs" / "results" / "analysis" / "clutter_gain.md"
    assert out.read_text() == committed.read_text(), "re-run scripts/clutter_gain.py --out " + str(committed)


def test_a_comparison_across_cells_names_both_protocols(root):
    spec = _spec(root)
    raw = json.loads(spec.path.read_text())
    raw["runs"].append({"id": "i_base_real", "protocol": "isolated_test_realistic", "detector": "baseline"})
    raw["planned"].append(["i_base", "i_base_real"])
    spec.path.write_text(json.dumps(raw))
    _run(root, "i_base_real", "isolated_test_realistic", "baseline", 0.5, n_trials=240)
    r = render(load_spec(spec.path), plots=False)
    assert "| baseline vs baseline | isolated -> isolated_test_realistic |" in r.files["table.md"]
    # the README line against the baseline leaves the same-detector comparison out
    assert "baseline isolated SR" not in r.headline and "full isolated SR" in r.headline


def test_the_throughput_block_states_every_figure_beside_its_goal():
    from sbgrasp.experiments.render import THROUGHPUT, render_throughput
    from sbgrasp.paths import repository_root

    md = render_throughput(repository_root() / THROUGHPUT)
    rows = [line for line in md.splitlines() if line.startswith("| ") and "---" not in line][1:]
    goals = {r.split(" | ")[0]: r.split(" | ")[2] for r in rows}
    assert any(k.startswith("| isolated trial") and v == "<= 0.35 s" for k, v in goals.items())
    assert any(k.startswith("| clutter scene") and v == "<= 6 s" for k, v in goals.items())
    assert any(k.startswith("| start-up") and v == "<= 1.5 s" for k, v in goals.items())
    assert any(k.startswith("| 1 -> 2 workers") and v == ">= x1.8" for k, v in goals.items())
    assert "python benchmarks/bench_trials.py" in md


def test_the_throughput_block_has_the_long_run_memory_row(tmp_path):
    from sbgrasp.experiments.render import THROUGHPUT, render_throughput
    from sbgrasp.paths import repository_root

    d = json.loads((repository_root() / THROUGHPUT).read_text())
    d["memory"] = {"samples": [{"trials": 20, "rss_mib": 400.0, "elapsed_s": 9.0},
                               {"trials": 1000, "rss_mib": 412.0, "elapsed_s": 500.0}],
                   "growth": 0.03, "trials_per_hour": 7185.3, "successes": 950, "trials": 1000, "wall_s": 500.0,
                   "detector": "antipodal"}
    (tmp_path / "t.json").write_text(json.dumps(d))
    row = [r for r in render_throughput(tmp_path / "t.json").splitlines() if r.startswith("| 1,000-trial")]
    assert row == ["| 1,000-trial isolated run in one worker process, detector `antipodal` included | resident "
                   "memory +3.0 % (400 MiB after trial 20 -> 412 MiB after trial 1000); 7,185 trials per hour | "
                   "growth < 10 % | - |"]

"""Bad input on the command line: exit status 2 (1 for a failed run), one line on stderr, no traceback.

Most invocations run in-process through :func:`sbgrasp.cli.main` and fail before any
simulation; a few run end to end as subprocesses (``sbgrasp`` and ``python -m sbgrasp.cli``).
The run in which every trial errors is one trial of a one-object protocol.
"""

from __future__ import annotations

import json
import os
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sbgrasp.cli import main

REPO = Path(__file__).resolve().parents[1]
# native libraries print banners of their own on stderr (not sbgrasp's messages)
NOISE_PREFIXES = ("pybullet build time:",)

TINY = {"name": "tiny", "kind": "isolated", "objects": ["dice"], "poses_per_object": 1}


@pytest.fixture(scope="module")
def bad(tmp_path_factory):
    """A folder of bad inputs: a plain file, broken protocols, a garbage checkpoint, wrong-shaped grasps."""
    d = tmp_path_factory.mktemp("bad_input")
    (d / "afile").write_text("not a folder")
    (d / "bad.json").write_text("{not json")
    (d / "list.json").write_text("[1, 2]")

    def proto(name, **kw):
        (d / f"{name}.json").write_text(json.dumps({**TINY, **kw}))

    proto("tiny")
    proto("physics_key", physics={"nope": 1})
    proto("physics_value", physics={"dt_s": "fast"})
    proto("max_candidates", max_candidates=2.7)
    proto("objects_string", objects="fork")
    proto("seed_string", seed="abc")
    proto("unknown_object", objects=["no_such_object"])
    proto("kind", kind="pile")
    proto("num_objects", num_objects=[4, 2])
    proto("noise", noise="foggy")
    proto("camera", camera={"near_m": 5.0})
    (d / "unknown_field.json").write_text(json.dumps({**TINY, "bogus": 1}))
    (d / "garbage.pt").write_bytes(b"garbage" * 100)
    (d / "npybad").mkdir()
    np.save(d / "npybad" / "trial0000_attempt00.npy", np.zeros((3, 5)))
    used = d / "used_run"
    used.mkdir()
    (used / "attempts.jsonl").write_text("")
    (used / "trials.jsonl").write_text("")
    return d


# (argv with $B for the bad-input folder, expected status, a fragment the message must hold)
CASES = [
    # trials: counts
    ("trials isolated --detector oracle --trials -3 --out $B/o", 2, "--trials: must be a positive integer"),
    ("trials isolated --detector oracle --trials 0 --out $B/o", 2, "positive integer"),
    ("trials isolated --detector oracle --trials abc --out $B/o", 2, "expected an integer"),
    ("trials clutter --detector oracle --scenes 0 --out $B/o", 2, "--scenes: must be a positive integer"),
    ("trials isolated --detector oracle --workers 0 --out $B/o", 2, "--workers: must be a positive integer"),
    ("trials isolated --detector oracle --seed -1 --out $B/o", 2, "--seed"),
    ("trials isolated --detector oracle --scenes 3 --out $B/o", 2, "--scenes applies to clutter"),
    ("trials isolated --detector oracle --address 1.2.3.4 --out $B/o", 2, "--backend ray"),
    ("trials isolated --detector oracle --backend slurm --out $B/o", 2, "invalid choice"),
    ("trials isolated --detector oracle --bogus --out $B/o", 2, "trials: unrecognized arguments: --bogus"),
    ("trials isolated --out $B/o", 2, "required: --detector"),
    ("trials", 2, "required"),
    # trials: the results directory
    ("trials isolated --detector oracle --trials 1 --out $B/used_run", 2, "--resume"),
    ("trials isolated --detector oracle --trials 1 --out $B/afile", 2, "is a file"),
    ("trials isolated --detector oracle --trials 1 --out $B/afile/sub", 2, "is a file"),
    # trials: detectors
    ("trials isolated --detector nosuch --trials 1 --out $B/o", 2, "unknown detector 'nosuch'"),
    ("trials isolated --detector full@/no/such.pt --trials 1 --out $B/o", 2, "no weights file"),
    ("trials isolated --detector full@$B/garbage.pt --trials 1 --out $B/o", 2, "not a readable checkpoint"),
    ("trials isolated --detector full@$B --trials 1 --out $B/o", 2, "is a directory"),
    ("trials isolated --detector antipodal@$B/garbage.pt --trials 1 --out $B/o", 2, "takes no weights"),
    ("trials isolated --detector fancy@$B/garbage.pt --trials 1 --out $B/o", 2, "unknown detector 'fancy'"),
    ("trials isolated --detector no_such_module_xyz:Thing --trials 1 --out $B/o", 2, "cannot import"),
    ("trials isolated --detector os:no_such_thing --trials 1 --out $B/o", 2, "has no attribute"),
    ("trials isolated --detector npy:/no/such/dir --trials 1 --out $B/o", 2, "grasp folder not found"),
    ("trials isolated --detector antipodal --detector-arg foo=1 --trials 1 --out $B/o", 2,
     "takes no keyword argument 'foo'; it takes: name, voxel_m"),
    ("trials isolated --detector full --detector-arg foo=1 --trials 1 --out $B/o", 2, "it takes: collision_detection"),
    ("trials isolated --detector antipodal --detector-arg foo --trials 1 --out $B/o", 2, "KEY=VALUE"),
    ("trials isolated --detector antipodal --detector-arg seed=1 --detector-arg seed=2 --out $B/o", 2, "twice"),
    ("trials isolated --detector os:getcwd --detector-arg seed=1 --out $B/o", 2, "not a class"),
    # trials: protocols
    ("trials isolated --detector oracle --protocol /no/such.json --out $B/o", 2, "protocol file not found"),
    ("trials isolated --detector oracle --protocol $B --out $B/o", 2, "is a directory"),
    ("trials isolated --detector oracle --protocol $B/bad.json --out $B/o", 2, "not valid JSON"),
    ("trials isolated --detector oracle --protocol $B/list.json --out $B/o", 2, "must be a JSON object"),
    ("trials isolated --detector oracle --protocol $B/physics_key.json --out $B/o", 2,
     "'physics': unknown setting(s) nope"),
    ("trials isolated --detector oracle --protocol $B/physics_value.json --out $B/o", 2, "'physics.dt_s'"),
    ("trials isolated --detector oracle --protocol $B/max_candidates.json --out $B/o", 2, "'max_candidates'"),
    ("trials isolated --detector oracle --protocol $B/objects_string.json --out $B/o", 2, "'objects' must be a list"),
    ("trials isolated --detector oracle --protocol $B/seed_string.json --out $B/o", 2, "field 'seed'"),
    ("trials isolated --detector oracle --protocol $B/unknown_field.json --out $B/o", 2,
     "unknown protocol field(s): bogus"),
    ("trials isolated --detector oracle --protocol $B/unknown_object.json --out $B/o", 2,
     "unknown object 'no_such_object'"),
    ("trials isolated --detector oracle --protocol $B/kind.json --out $B/o", 2, "field 'kind'"),
    ("trials isolated --detector oracle --protocol $B/num_objects.json --out $B/o", 2, "'num_objects'"),
    ("trials isolated --detector oracle --protocol $B/noise.json --out $B/o", 2, "field 'noise'"),
    ("trials isolated --detector oracle --protocol $B/camera.json --out $B/o", 2, "field 'camera'"),
    ("trials clutter --detector oracle --protocol $B/tiny.json --out $B/o", 2, "of kind 'isolated'"),
    ("trials isolated --detector oracle --objects no_such_object --out $B/o", 2, "unknown object"),
    # compare / report
    ("compare /no/a /no/b", 2, "no such run directory"),
    ("compare $B/afile $B/afile", 2, "is a file"),
    ("compare $B $B", 2, "no config.json"),
    ("report /no/run", 2, "no such run directory"),
    ("report $B", 2, "no config.json"),
    # bench
    ("bench run --suite nosuch --out $B/b", 2, "unknown suite"),
    ("bench run --suite $B/list.json --out $B/b", 2, "malformed suite"),
    ("bench run --suite ci --out $B/afile", 2, "is a file"),
    ("bench check /no/dir", 2, "no such folder"),
    ("bench check $B", 2, "no figures.json"),
    ("bench check $B --frobnicate", 2, "bench check: unrecognized arguments"),
    ("bench update $B --why x", 2, "no figures.json"),
    # eval-ap, train, detect
    ("eval-ap --grasps /no/g --data /no/d", 2, "--data /no/d: no such dataset folder"),
    ("eval-ap --grasps $B --data $B --detector nosuch", 2, "unknown detector"),
    ("eval-ap --grasps $B --data $B --threads 0", 2, "--threads"),
    ("eval-ap --grasps $B --data $B", 2, "not an sbgrasp dataset"),
    ("train --model full --data /no/d --out $B/t", 2, "no such dataset folder"),
    ("train --model full --data $B --out $B/t --epochs 0", 2, "--epochs"),
    ("train --model full --data $B --out $B/t --batch-size -2", 2, "--batch-size"),
    ("train --model full --data $B --out $B/t --lr nan", 2, "--lr"),
    ("train --model full --data $B --out $B/afile", 2, "is a file"),
    ("train --model full --data $B --out $B/t --device banana", 2, "--device"),
    ("train --model huge --data $B --out $B/t", 2, "invalid choice"),
    ("train --model full --data $B --out $B/t", 2, "not an sbgrasp dataset"),
    ("detect --detector nosuch --scene-seed 1 --out $B/d", 2, "unknown detector"),
    ("detect --detector antipodal --observation /no/obs.npz --out $B/d", 2, "no such file"),
    ("detect --detector antipodal --observation $B/afile --out $B/d", 2, "not a readable .npz"),
    ("detect --detector antipodal --observation $B/npybad/trial0000_attempt00.npy --out $B/d", 2, "holds one array"),
    ("detect --detector antipodal --scene-seed 1 --out $B/d --top 0", 2, "--top"),
    # data
    ("data generate --config tiny --out $B/afile/x", 2, "is a file"),
    ("data generate --config tiny --out $B/g --workers 0", 2, "--workers"),
    ("data generate --config huge --out $B/g", 2, "invalid choice"),
    ("data histogram --data /no/d", 2, "no such dataset folder"),
    ("data histogram --data $B", 2, "not an sbgrasp dataset"),
    # assets
    ("assets list --split bogus", 2, "invalid choice"),
    ("assets gallery $B/g.png --cols 0", 2, "--cols"),
    ("assets gallery $B/g.png --tile -5", 2, "--tile"),
    ("assets gallery $B", 2, "is a folder"),
    ("assets import /no/mesh.obj --name x", 2, "not found"),
    ("assets import $B/afile --name x", 2, "unsupported mesh format"),
    ("assets import $B/afile --name x --scale 0", 2, "--scale"),
    ("assets import $B/afile --name x --mass -1", 2, "--mass"),
    ("assets build --jobs 0", 2, "--jobs"),
    ("assets build --only no_such_object --out $B/ab", 2, "unknown object"),
    ("assets build --out $B/afile", 2, "is a file"),
    # the top level and the command groups
    ("nosuchcommand", 2, "invalid choice"),
    ("--frobnicate", 2, "unrecognized arguments"),
    ("", 2, "give a command"),
    ("assets", 2, "assets: give a sub-command"),
    ("bench", 2, "bench: give a sub-command"),
    ("data", 2, "data: give a sub-command"),
]


def _argv(cmd: str, folder: Path) -> list[str]:
    return shlex.split(cmd.replace("$B", str(folder)))


def _status(argv: list[str]) -> int:
    try:
        return main(argv)
    except SystemExit as exc:  # argparse exits only for --help / --version now
        return int(exc.code or 0)


def _check_one_line(err: str, fragment: str | None) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip() and not ln.startswith(NOISE_PREFIXES)]
    assert len(lines) == 1, f"expected one line on stderr, got {len(lines)}:\n{err}"
    assert lines[0].startswith("sbgrasp: error: "), lines[0]
    if fragment:
        assert fragment in lines[0], f"{fragment!r} not in {lines[0]!r}"
    return lines[0]


@pytest.mark.parametrize("cmd,status,fragment", CASES, ids=[c[0][:70] or "(no command)" for c in CASES])
def test_bad_invocation(cmd, status, fragment, bad, capsys, monkeypatch):
    monkeypatch.delenv("SBGRASP_TRACEBACK", raising=False)
    rc = _status(_argv(cmd, bad))
    out, err = capsys.readouterr()
    assert rc == status, f"exit status {rc}, expected {status}; stderr: {err}"
    assert "Traceback" not in out + err
    _check_one_line(err, fragment)


def test_at_least_thirty_bad_invocations():
    assert len(CASES) >= 30
    assert len({c[0] for c in CASES}) == len(CASES)


def test_every_trial_errored_exits_1(bad, capsys, monkeypatch):
    monkeypatch.setenv("SBGRASP_INLINE", "1")  # the one trial in this process: faster than a worker
    out_dir = bad / "all_errored"
    rc = _status(["trials", "isolated", "--detector", "os:getcwd", "--protocol", str(bad / "tiny.json"),
                  "--out", str(out_dir), "--no-report"])
    out, err = capsys.readouterr()
    assert rc == 1, err
    assert "Traceback" not in err
    _check_one_line(err, "every trial errored (1 of 1)")
    summary = json.loads((out_dir / "summary.json").read_text())
    assert summary["trials"] == 0 and summary["trials_errored"] == 1 and summary["sr"] is None


def test_help_lists_the_detectors_and_the_suite(capsys):
    assert _status(["trials", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    for name in ("antipodal", "oracle", "physics-oracle", "baseline", "full+fs", "full+obs", "NAME@WEIGHTS",
                 "module:callable", "npy:DIR"):
        assert name in text, name
    assert _status(["bench", "run", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "--suite NAME|FILE" in text and "benchmarks/suites" in text


def test_genuine_bugs_keep_their_traceback(monkeypatch):
    """An exception that is not a user error is not turned into a one-liner."""
    import sbgrasp.trials.commands as tc

    def boom(args):
        raise TypeError("a bug")

    monkeypatch.setattr(tc, "run_report_cmd", boom)
    with pytest.raises(TypeError, match="a bug"):
        main(["report", "/no/run"])

    def lookup(args):
        return {}["missing_key"]

    monkeypatch.setattr(tc, "run_report_cmd", lookup)
    with pytest.raises(KeyError):
        main(["report", "/no/run"])


def test_sbgrasp_traceback_shows_the_traceback_of_a_user_error(monkeypatch, bad):
    monkeypatch.setenv("SBGRASP_TRACEBACK", "1")
    with pytest.raises(ValueError, match="unknown detector"):
        main(["trials", "isolated", "--detector", "nosuch", "--out", str(bad / "o")])


# ----------------------------------------------------------------------------- end to end (subprocesses)


def _run(args: list[str], module: bool = False, timeout: int = 300) -> subprocess.CompletedProcess:
    exe = [sys.executable, "-m", "sbgrasp.cli"] if module else [str(Path(sys.executable).parent / "sbgrasp")]
    if not module and not Path(exe[0]).exists():
        exe = [sys.executable, "-c", "from sbgrasp.cli import run; run()"]
    env = {k: v for k, v in os.environ.items() if k != "SBGRASP_TRACEBACK"}
    return subprocess.run(exe + args, capture_output=True, text=True, timeout=timeout, cwd=REPO,
                          env=dict(env, PYTHONPATH=str(REPO), OMP_NUM_THREADS="1"))


def test_the_program_exits_with_mains_status_after_flushing_and_the_atexit_handlers(tmp_path):
    """``sbgrasp.cli.run`` skips the interpreter's teardown: block-buffered output still arrives
    whole, atexit handlers still run, and the status is main's."""
    code = ("import atexit, sys; from sbgrasp import cli; "
            "flag = sys.argv[1]; atexit.register(lambda: open(flag, 'w').write('ran')); "
            "sys.argv = ['sbgrasp', *sys.argv[2:]]; cli.run()")
    flag = tmp_path / "atexit_ran"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    ok = subprocess.run([sys.executable, "-c", code, str(flag), "assets", "list", "--json", "--scale-class", "GSS"],
                        capture_output=True, text=True, timeout=300, cwd=REPO, env=env)
    assert ok.returncode == 0, ok.stderr
    assert json.loads(ok.stdout) and flag.read_text() == "ran"
    flag.unlink()
    bad = subprocess.run([sys.executable, "-c", code, str(flag), "trials", "isolated", "--detector", "nosuch",
                          "--out", str(tmp_path / "o")], capture_output=True, text=True, timeout=300, cwd=REPO, env=env)
    assert bad.returncode == 2 and "unknown detector" in bad.stderr and flag.read_text() == "ran"


@pytest.mark.parametrize("module", [False, True], ids=["sbgrasp", "python-m"])
def test_end_to_end_user_errors(bad, module):
    cases = [
        (["trials", "isolated", "--detector", "oracle", "--trials", "1", "--out", str(bad / "used_run")], "--resume"),
        (["trials", "isolated", "--detector", "oracle", "--trials", "-3", "--out", str(bad / "o")], "--trials"),
        # raised in a command module (sbgrasp.trials.commands raises sbgrasp.cli_support's UserError)
        (["trials", "isolated", "--detector", "oracle", "--scenes", "3", "--out", str(bad / "o")], "--scenes"),
        (["trials", "isolated", "--detector", "oracle", "--protocol", str(bad / "seed_string.json"),
          "--out", str(bad / "o")], "field 'seed'"),
    ]
    for args, fragment in cases:
        p = _run(args, module=module)
        assert p.returncode == 2, (args, p.stderr)
        assert "Traceback" not in p.stdout + p.stderr, p.stderr
        _check_one_line(p.stderr, fragment)


def test_end_to_end_every_trial_errored(bad):
    """npy:DIR with wrong-shaped arrays: the one trial errors, the run fails with status 1."""
    p = _run(["trials", "isolated", "--detector", f"npy:{bad / 'npybad'}", "--protocol", str(bad / "tiny.json"),
              "--out", str(bad / "npy_run"), "--no-report"])
    assert p.returncode == 1, p.stderr
    assert "Traceback" not in p.stderr
    _check_one_line(p.stderr, "every trial errored")
    assert "(N, 17)" in p.stderr


@pytest.mark.slow
def test_a_run_prints_no_native_banners(tmp_path):
    """PyBullet's import and connect banners and the EGL plugin's vendor lines stay off the terminal."""
    p = _run(["trials", "isolated", "--detector", "antipodal", "--trials", "1", "--workers", "1",
              "--out", str(tmp_path / "run"), "--no-report"], module=True)
    assert p.returncode == 0, p.stderr
    out = p.stdout + p.stderr
    for banner in ("pybullet build time", "argv[0]=", "ven = ", "Destroy EGL"):
        assert banner not in out, f"{banner!r} reached the terminal:\n{out}"
    assert "SR 100.0%" in out or "SR 0.0%" in out

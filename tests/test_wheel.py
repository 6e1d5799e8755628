"""A non-editable install runs a trial: build the wheel, install it in a fresh venv, run from elsewhere.

The venv sees the system's packages (``--system-site-packages``: torch, pybullet, ... are not
reinstalled; when the tests themselves run in a virtual environment, its site-packages are listed
for the new venv too, since ``--system-site-packages`` sees only the base interpreter's) and gets the wheel with ``--no-deps``; the test checks that it imports the wheel's
sbgrasp, not the editable one of the repository, and that the assets and protocols it uses are
the ones the wheel carries (``sbgrasp/_data``).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _run(cmd, cwd, env, timeout=600):
    proc = subprocess.run([str(c) for c in cmd], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, f"{' '.join(map(str, cmd))} exited {proc.returncode}\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    return proc.stdout


@pytest.mark.slow
def test_wheel_install_runs_a_trial(tmp_path):
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "SBGRASP_ASSETS", "VIRTUAL_ENV", "PYTHONHOME")}
    env.update(OMP_NUM_THREADS="1", SBGRASP_PROGRESS="0", SBGRASP_USER_LIBRARY=str(tmp_path / "user_library"),
               PIP_DISABLE_PIP_VERSION_CHECK="1")

    wheels = tmp_path / "wheels"
    build_dir_existed = (REPO / "build").exists()
    try:
        _run([sys.executable, "-m", "pip", "wheel", ".", "--no-deps", "--no-build-isolation", "-q", "-w", wheels],
             REPO, env)
    finally:
        if not build_dir_existed:  # setuptools builds in the source tree: leave it as it was
            shutil.rmtree(REPO / "build", ignore_errors=True)
    (wheel,) = wheels.glob("sbgrasp-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for needed in ("sbgrasp/_data/protocols/isolated.json", "sbgrasp/_data/protocols/clutter.json",
                   "sbgrasp/_data/sim_assets/robots/diana7_gripper.urdf",
                   "sbgrasp/_data/sim_assets/objects/manifest.json", "sbgrasp/weights/full_cpu.pt"):
        assert needed in names, f"the wheel lacks {needed}"
    shipped = {p.relative_to(REPO / "sim_assets/objects").as_posix() for p in (REPO / "sim_assets/objects").glob("*/meta.json")}
    packaged = {n.split("sim_assets/objects/", 1)[1] for n in names if n.endswith("/meta.json") and "sim_assets/objects/" in n}
    assert packaged == shipped, "the wheel's object library differs from sim_assets/objects"

    venv = tmp_path / "venv"
    _run([sys.executable, "-m", "venv", "--system-site-packages", "--without-pip", venv], tmp_path, env)
    python = venv / "bin" / "python"
    if sys.prefix != sys.base_prefix:
        # pytest runs in a virtual environment: --system-site-packages sees the base interpreter's
        # packages, not this venv's (torch, pybullet, gymnasium, ...); list them for the new venv too
        import site
        import sysconfig

        inner = Path(_run([python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                          tmp_path, env).strip().splitlines()[-1])
        ours = [p for p in dict.fromkeys([*site.getsitepackages(), sysconfig.get_paths()["purelib"]])
                if Path(p).is_dir()]
        (inner / "_outer_venv.pth").write_text("".join(f"{p}\n" for p in ours))
    # the system's pip installs into the venv it runs in (no ensurepip needed)
    _run([python, "-m", "pip", "install", "-q", "--no-deps", "--ignore-installed", wheel], tmp_path, env)

    work = tmp_path / "elsewhere"
    work.mkdir()
    where = json.loads(_run([python, "-c", "import json, sbgrasp, sbgrasp.paths as p; print(json.dumps("
                                           "[sbgrasp.__file__, str(p.assets_root()), str(p.protocols_dir())]))"],
                            work, env).strip().splitlines()[-1])
    site = venv.resolve()
    for path in where:
        assert Path(path).resolve().is_relative_to(site), f"{path} is not the wheel's (venv {site}); editable sbgrasp leaked in?"

    _run([venv / "bin" / "sbgrasp", "trials", "isolated", "--detector", "antipodal", "--trials", "1", "--out", "run"],
         work, env)
    rows = [json.loads(line) for line in (work / "run" / "trials.jsonl").read_text().splitlines() if line.strip()]
    assert len(rows) == 1 and rows[0]["status"] == "done", rows
    config = json.loads((work / "run" / "config.json").read_text())
    shipped_protocol = json.loads((REPO / "benchmarks/protocols/isolated.json").read_text())
    assert config["protocol"]["name"] == "isolated"
    assert config["protocol"]["objects"] == shipped_protocol["objects"], "not the shipped isolated protocol"

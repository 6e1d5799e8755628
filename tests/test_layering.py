"""The package's layering: no import cycle, between sub-packages or between modules, and no
import that the table below does not allow.

Every ``import`` / ``from ... import`` of every module is read with :mod:`ast`, at any depth
(module level, inside functions, under ``if TYPE_CHECKING:``), relative imports resolved, and
so are dynamic imports (a string constant naming a module: ``importlib.import_module`` targets,
the CLI's command modules, gymnasium entry points): ``scripts/import_graph.py`` builds the graph
(run it to see the cycles and where each edge is imported). A sub-package is the second
component of a module's name (``sbgrasp.sim.camera`` -> ``sim``; top-level modules such as
``sbgrasp.paths`` are their own; ``sbgrasp`` is the root ``__init__``).

Layers, bottom to top; a sub-package may import only what ``ALLOWED`` lists for it:

======================  ====================================================================
``_version``, ``paths``  nothing of sbgrasp
``core``                nothing of sbgrasp (the shared value types, numpy only: camera
                        intrinsics with project / deproject, 4x4 transforms, the workspace
                        box, ``Outcome`` / ``OUTCOMES``, ``PrivilegedObject``,
                        ``SCALE_CLASSES``); every layer above may import it
``cli_support``         nothing of sbgrasp (the command line's exit codes, error classes,
                        argument types and checks, shared by ``cli`` and ``*/commands.py``)
``grasp``               nothing (the GraspNet 17-value grasp array)
``robot``               paths (the Diana-7 model, numpy)
``catalogue``           core, paths (object metadata: what ``sim_assets/objects`` and the user
                        library hold; below the simulator, which loads objects through it)
``geometry``            grasp (force closure, box-gripper collision; numpy / open3d)
``sim``                 robot, catalogue, grasp, paths: everything that talks to PyBullet,
                        the cell core ``GraspCell`` (``sim/grasp_cell.py``) included; it
                        never imports gymnasium, the asset tools, the envs, the detectors or
                        trials
``nn``                  grasp, _version (torch networks)
``detectors``           robot, geometry, grasp, nn, paths, _version (behind ``DetectorInput``:
                        no simulator, no catalogue)
``assets``              catalogue, sim, robot, geometry, grasp, paths: the asset tools
                        (build, import, gallery) sit above the simulator, which checks stable
                        poses and renders the gallery
``data``                assets, catalogue, geometry, grasp, sim, paths, _version
``evaluation``          data, detectors, assets, geometry, grasp, sim
``envs``                sim, catalogue, grasp (the gymnasium envs, thin clients of the cell
                        core; ``envs/grasp_cell.py`` re-exports it from ``sim``)
``trials``              envs, detectors, sim, catalogue, assets, robot, grasp, paths, _version
``training``            data, detectors, nn, envs, sbgrasp (registers the envs), grasp, _version
``bench``               trials, evaluation, data, detectors, envs, sim, assets, catalogue,
                        sbgrasp, grasp, paths, _version
``experiments``         trials, evaluation, data, catalogue, paths (the results tables: specs,
                        runs, rendering)
``cli``                 the sub-packages' ``commands`` modules (``*/commands.py``),
                        cli_support, _version
``sbgrasp`` (root)      envs (registers the gymnasium ids), _version
======================  ====================================================================

(``core`` is left out of the rows above it, and so is ``cli_support`` from the rows whose
``commands`` modules use it: the command front ends of assets, trials, data, evaluation,
training and bench.)

The command front ends import their error classes and argument types from ``cli_support``,
below them, not from ``cli`` (which re-exports them). Cycles whose fix belongs to files owned
elsewhere are listed in ``PENDING`` with the change that removes them (none today). The test
fails on any cycle or disallowed edge outside ``PENDING``, and on a ``PENDING`` edge that no
longer exists (delete it from the list).
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

_spec = importlib.util.spec_from_file_location("import_graph", REPO / "scripts" / "import_graph.py")
ig = importlib.util.module_from_spec(_spec)
sys.modules.setdefault("import_graph", ig)  # dataclasses look their module up there
_spec.loader.exec_module(ig)

_CORE = {"core"}  # the shared value types: every layer above them may use them
_CLI_SUPPORT = {"cli_support"}  # for the */commands.py front ends

ALLOWED: dict[str, set[str]] = {
    "_version": set(),
    "paths": set(),
    "core": set(),
    "cli_support": set(),
    "grasp": set(),
    "robot": {"paths"} | _CORE,
    "catalogue": {"paths"} | _CORE,
    "geometry": {"grasp"} | _CORE,
    "sim": {"robot", "catalogue", "grasp", "paths"} | _CORE,
    "nn": {"grasp", "_version"} | _CORE,
    "detectors": {"robot", "geometry", "grasp", "nn", "paths", "_version"} | _CORE,
    "assets": {"catalogue", "sim", "robot", "geometry", "grasp", "paths"} | _CORE | _CLI_SUPPORT,
    "data": {"assets", "catalogue", "geometry", "grasp", "sim", "paths", "_version"} | _CORE | _CLI_SUPPORT,
    "evaluation": {"data", "detectors", "assets", "geometry", "grasp", "sim"} | _CORE | _CLI_SUPPORT,
    "envs": {"sim", "catalogue", "grasp"} | _CORE,
    "trials": {"envs", "detectors", "sim", "catalogue", "assets", "robot", "grasp", "paths", "_version"}
              | _CORE | _CLI_SUPPORT,
    "training": {"data", "detectors", "nn", "envs", "sbgrasp", "grasp", "_version"} | _CORE | _CLI_SUPPORT,
    "bench": {"trials", "evaluation", "data", "detectors", "envs", "sim", "assets", "catalogue", "sbgrasp",
              "grasp", "paths", "_version"} | _CORE | _CLI_SUPPORT,
    "experiments": {"trials", "evaluation", "data", "catalogue", "paths"} | _CORE | _CLI_SUPPORT,
    "cli": {"assets", "trials", "data", "evaluation", "training", "bench", "experiments", "_version"} | _CLI_SUPPORT,
    "sbgrasp": {"envs", "_version"},
}

#: module edges that close a cycle today, each with the change that removes it (in files this
#: layering work does not own); (importer, imported) -> the fix
PENDING: dict[tuple[str, str], str] = {}


@pytest.fixture(scope="module")
def sites():
    return ig.import_sites(REPO / "sbgrasp")


def _without_pending(sites):
    return [s for s in sites if (s.source, s.target) not in PENDING]


def test_the_allowed_table_is_acyclic():
    g = {a: {b: [None] for b in deps} for a, deps in ALLOWED.items()}
    cycles = ig.strongly_connected(g)
    assert not cycles, f"ALLOWED itself has cycles: {cycles}"


def test_no_module_cycle(sites):
    report = ig.cycle_report(_without_pending(sites), "module")
    assert not report, "import cycles between modules:\n" + "\n".join(report)


def test_no_subpackage_cycle(sites):
    report = ig.cycle_report(_without_pending(sites), "package")
    assert not report, "import cycles between sub-packages:\n" + "\n".join(report)


def test_every_import_is_allowed(sites):
    bad = []
    for s in _without_pending(sites):
        a, b = ig.subpackage(s.source), ig.subpackage(s.target)
        if a == b:
            continue
        if a not in ALLOWED:
            bad.append(f"{a}: a sub-package the table does not know ({s.path}); add it to ALLOWED")
        elif b not in ALLOWED[a]:
            bad.append(f"{a} may not import {b}: {s.path}:{s.line} {s.source} imports {s.target}")
    assert not bad, "imports the layering does not allow:\n" + "\n".join(sorted(set(bad)))


def test_pending_edges_still_exist(sites):
    present = {(s.source, s.target) for s in sites}
    gone = [edge for edge in PENDING if edge not in present]
    assert not gone, f"fixed, delete from PENDING in tests/test_layering.py: {gone}"


def test_the_graph_reads_function_level_and_dynamic_imports(sites):
    """The reader sees what the layering depends on: imports inside functions, relative imports,
    and modules named by strings."""
    edges = {(s.source, s.target): s for s in sites}
    cli_edge = edges.get(("sbgrasp.cli", "sbgrasp.trials.commands"))
    assert cli_edge is not None, "the CLI's COMMAND_MODULES strings are edges"
    assert any(s.in_function for s in sites) and sum(s.in_function for s in sites) > 100
    assert ("sbgrasp.cli", "sbgrasp._version") in edges, "from sbgrasp import __version__ resolves to _version"


#: modules that must load without gymnasium: the trials layer and the trial worker's path up to
#: running a trial (gymnasium comes in only where ``sbgrasp.trials.episode.make_env`` builds an env),
#: the cell core and the old homes that re-export it
NO_GYMNASIUM = ("sbgrasp.trials", "sbgrasp.trials.episode", "sbgrasp.trials.backends", "sbgrasp.trials.runner",
                "sbgrasp.sim.grasp_cell", "sbgrasp.envs.grasp_cell", "sbgrasp.detectors.base")


def test_the_trial_path_and_the_cell_core_do_not_import_gymnasium():
    """:data:`NO_GYMNASIUM`, imported one after the other in a fresh interpreter, leave gymnasium
    out (checked after each); the old import paths still give the moved types (``GraspCell``,
    ``PrivilegedObject``, ``REACHABILITY_IK_SEED``)."""
    import subprocess

    code = ("import importlib, sys\n"
            "for name in sys.argv[1:]:\n"
            "    importlib.import_module(name)\n"
            "    assert 'gymnasium' not in sys.modules, f'import {name} imports gymnasium'\n"
            "import sbgrasp.core as c, sbgrasp.detectors.base as b, sbgrasp.envs.grasp_cell as e\n"
            "import sbgrasp.sim.grasp_cell as s\n"
            "assert b.PrivilegedObject is c.PrivilegedObject\n"
            "assert (e.GraspCell, e.GraspPlan, e.AttemptReport) == (s.GraspCell, s.GraspPlan, s.AttemptReport)\n"
            "import sbgrasp.envs.grasp_env as g\n"
            "assert g.GraspCell is s.GraspCell and g.REACHABILITY_IK_SEED == s.REACHABILITY_IK_SEED == 0\n")
    out = subprocess.run([sys.executable, "-c", code, *NO_GYMNASIUM], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr

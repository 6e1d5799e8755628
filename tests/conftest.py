"""Shared pytest fixtures (generic: a PyBullet world, the shipped catalogue, a private user library)
and the rule that splits the suite into the fast unit loop and the simulator tests.

``python3 -m pytest -m "not sim"`` is the fast unit loop; ``-m sim`` the rest. The ``sim``
marker is set here, never by hand: a test is ``sim`` when

* its module is named ``test_*_sim.py`` or listed in :data:`SIM_MODULES`, or its name is in
  :data:`SIM_TESTS`;
* it uses a fixture listed in :data:`SIM_FIXTURES` (directly or through another fixture);
* it is marked ``slow``.

What needs the simulator: a PyBullet world (an env, a cell, a scene), rendering, a trial run (in
process or through the command line), dataset generation, training on generated data. Tests
that need none of it but take over 2 s on a 2-core machine are listed too, with their time.

Two checks keep the tables honest: a test outside ``sim`` that builds a PyBullet world fails
(whatever the code under test does with the error), and a run in which a test outside ``sim``
took over 2 s lists it at the end. ``tests/test_suite_rules.py`` checks that every name listed here exists
and that ``-m sim`` and ``-m "not sim"`` split the collection.
"""

from __future__ import annotations

import contextlib
from pathlib import Path

import pytest

FAST_LOOP_LIMIT_S = 2.0

SIM_MODULE_SUFFIX = "_sim.py"  # test_*_sim.py: simulator tests throughout, listed or not

# module -> why every test of it is a simulator test
SIM_MODULES: dict[str, str] = {
    "test_grasp_physics.py": "grasps in the isolated env",
    "test_objects_physics.py": "objects dropped and settled in a PyBullet world",
    "test_renderer_warmup.py": "renders a cell in a subprocess",
    "test_wheel.py": "builds a wheel and runs a trial from it",
}

# module -> {fixture name: why}; "conftest.py" holds the fixtures of this file, which any module
# may use. A fixture listed for a module counts only in that module (names repeat across modules).
SIM_FIXTURES: dict[str, dict[str, str]] = {
    "conftest.py": {"world": "a PyBullet world"},
    "test_ap.py": {"tiny": "generates the tiny dataset"},
    "test_camera.py": {"worlds": "PyBullet worlds, rendered"},
    "test_dataset.py": {"tiny": "generates the tiny dataset"},
    "test_env.py": {"iso_env": "the isolated env"},
    "test_grasp_cell.py": {"env": "the isolated env"},
    "test_learned_detectors.py": {"observation": "renders a clutter scene"},
    "test_robot.py": {"robot": "the arm in a PyBullet world"},
    "test_scenes.py": {"builder": "scenes built in a cell"},
    "test_thin_parts.py": {"flat_key": "renders the key in the isolated env"},
    "test_training.py": {"tiny_data": "generates the tiny dataset and trains on it"},
}

# module -> {test name: why}; a name without parameters covers every parametrisation of the test
SIM_TESTS: dict[str, dict[str, str]] = {
    "test_bench.py": {
        "test_identical_runs_pass_and_degraded_detector_fails": "trial runs",
    },
    "test_open3d_import.py": {
        "test_open3d_is_loaded_without_dash_and_its_plotly_viewer_loads_on_first_use":
            "3 s, no simulator: a subprocess imports Open3D, then its Plotly viewer",
    },
    "test_catalogue.py": {
        "test_collision_volume_near_mesh_volume": "2.5 s, no simulator",
        "test_rebuild_is_deterministic_quick": "builds objects (their stable poses are settled in PyBullet)",
    },
    "test_ceiling.py": {
        "test_probe_leaves_the_real_scene_bit_identical": "the isolated env",
        "test_probe_is_stale_after_the_next_probe": "the isolated env",
        "test_repeated_failures_are_skipped_and_consecutive_failures_end_a_scene": "trial runs",
        "test_oracle_grasps_a_flat_key_and_retries_where_its_first_pass_finds_nothing": "the isolated env",
    },
    "test_cli_bad_input.py": {
        "test_every_trial_errored_exits_1": "a trial run",
        "test_end_to_end_every_trial_errored": "a trial run",
    },
    "test_env.py": {
        "test_reset_is_deterministic": "the envs",
        "test_isolated_known_grasp_succeeds_and_misses_fail": "the isolated env",
        "test_isolated_terminates_when_its_attempts_are_used": "the isolated env",
        "test_clutter_truncates_after_max_attempts": "the clutter env",
        "test_info_has_the_same_keys_from_reset_and_step": "the envs",
        "test_reset_options_and_seed_checks": "the isolated env",
        "test_constructor_refuses_arguments_it_would_ignore_or_misread[sbgrasp/ClutterGrasp-v0-kwargs9-pool]":
            "the clutter env (the pool is checked once the env is built)",
        "test_close_is_idempotent_and_later_calls_fail_clearly": "the isolated env",
        "test_render_and_observation_frames": "the envs, rendered",
    },
    "test_env_checker.py": {
        "test_check_env_default_arguments": "the envs on the shipped library",
        "test_check_env_documented_options": "the envs",
        "test_sync_vector_env": "vectorised envs",
        "test_async_vector_env": "vectorised envs in subprocesses",
    },
    "test_env_fuzz.py": {
        "test_generated_malformed_inputs_are_all_refused": "both envs",
    },
    "test_experiments.py": {
        "test_committed_tables_match_their_runs": "32 s, no simulator: renders every committed table",
        "test_committed_clutter_gain_analysis_matches_its_runs": "9 s, no simulator",
    },
    "test_grasp_cell.py": {
        "test_cell_core_alone": "a cell",
    },
    "test_ik.py": {
        "test_reachable_poses_from_random_joints": "4 s, no simulator",
    },
    "test_import.py": {  # an import settles the mesh's stable poses in PyBullet
        "test_box_in_millimetres_as_stl": "imports a mesh, loads it in a PyBullet world",
        "test_open_mesh_obj_is_repaired": "imports a mesh",
        "test_ply_in_centimetres_with_scale": "imports a mesh",
        "test_glb_concave_mesh_gets_coacd_hulls": "imports a mesh",
        "test_import_command": "imports a mesh",
        "test_a_few_non_finite_vertices_are_dropped_with_a_warning": "imports a mesh",
        "test_absurd_sizes_in_metres": "imports a mesh",
        "test_unreferenced_stray_vertex_does_not_skew_the_unit_guess": "imports a mesh",
        "test_fat_decomposition_warns_with_the_ratio": "imports a mesh",
    },
    "test_models.py": {
        "test_training_step_reduces_loss": "6 s, no simulator",
    },
    "test_permutation.py": {
        "test_interval_and_p_agree_at_ties": "9 s, no simulator",
    },
    "test_remote_hardening.py": {
        "test_200_idle_sockets_under_a_128_descriptor_limit_leave_the_server_serving": "2.5 s, no simulator",
        "test_connections_over_the_cap_close_the_longest_idle_or_are_refused_as_busy": "3.4 s, no simulator",
        "test_a_full_queue_refuses_as_busy_and_workers_run_one_detector_each": "2.1 s, no simulator",
        "test_client_text_reaches_the_log_escaped_truncated_and_rate_limited": "2.0 s, no simulator",
    },
    "test_remote_trials.py": {
        "test_served_baseline_gives_the_in_process_outcomes_trial_by_trial": "trial runs",
        "test_a_killed_server_is_recorded_then_resume_completes_the_run": "trial runs",
        "test_resume_checks_the_served_detector_and_follows_a_new_address": "trial runs",
        "test_stop_mode_in_process_raises_run_stopped_and_leaves_the_rest_unstarted": "a trial run",
        "test_saved_observations_read_back_and_replay_the_run": "trial runs",
        "test_no_server_is_exit_2_with_one_line_and_no_traceback": "a trial run on the command line",
        "test_a_privileged_server_needs_send_privileged": "a trial run",
    },
    "test_runner.py": {
        "test_results_files_and_summary": "trial runs",
        "test_oracle_beats_antipodal_on_same_seeds": "trial runs",
        "test_same_summary_for_one_and_two_workers": "trial runs",
        "test_crashing_detector_is_isolated_and_retried": "trial runs",
        "test_raising_detector_recorded_as_error": "trial runs",
        "test_resume_after_kill_loses_and_duplicates_nothing": "trial runs",
        "test_video_mp4_decodes": "trial runs",
        "test_resume_with_more_trials_records_the_new_count_and_counts_finished_trials": "trial runs",
        "test_resume_on_a_machine_that_rounds_differently_warns_and_records_it": "trial runs",
    },
    "test_scenes.py": {
        "test_body_pose_is_the_mesh_frame_even_with_an_offset_centre_of_mass": "a PyBullet world",
    },
    "test_shapes.py": {
        "test_rebuild_reproduces_a_committed_object": "builds an object (stable poses settled in PyBullet)",
        "test_widened_training_scenes_keep_the_two_pools_apart": "builds objects, generates scenes",
    },
    "test_suite_rules.py": {
        "test_sim_and_not_sim_split_the_collection": "about 40 s, no simulator: collects the suite three times",
    },
    "test_trial_stats.py": {
        "test_mcnemar_power_matches_simulation": "7 s, no simulator",
        "test_mcnemar_midp_and_its_interval_agree": "5 s, no simulator",
    },
}


def sim_reason(item) -> str | None:
    """Why ``item`` is a simulator test under the tables above (None: it belongs to the fast loop)."""
    module = Path(str(item.fspath)).name
    if module.endswith(SIM_MODULE_SUFFIX):
        return f"a {SIM_MODULE_SUFFIX} module"
    if module in SIM_MODULES:
        return SIM_MODULES[module]
    name = getattr(item, "originalname", None) or item.name.split("[")[0]
    listed = SIM_TESTS.get(module, {})
    for key in (item.name, name):
        if key in listed:
            return listed[key]
    fixtures = set(getattr(item, "fixturenames", ()))
    for where in ("conftest.py", module):
        for fixture, why in SIM_FIXTURES.get(where, {}).items():
            if fixture in fixtures:
                return f"fixture {fixture}: {why}"
    if item.get_closest_marker("slow") is not None:
        return "marked slow"
    return None


@pytest.hookimpl(tryfirst=True)  # before -m deselects
def pytest_collection_modifyitems(config, items):
    for item in items:
        if sim_reason(item) is not None:
            item.add_marker(pytest.mark.sim)


# ----------------------------------------------------------------------------- the fast loop's checks

_WORLD_BUILT = pytest.StashKey[str]()
_slow_fast_tests: dict[str, float] = {}


@contextlib.contextmanager
def _no_world(item):
    """Outside ``sim``, building a PyBullet world fails the test (recorded, so that code which
    swallows the error still fails it)."""
    if item.get_closest_marker("sim") is not None:
        yield
        return
    try:
        from sbgrasp.sim.world import World
    except ImportError:  # the simulator layer itself is broken: the tests say so
        yield
        return
    real_init = World.__init__
    message = (f"{item.nodeid} builds a PyBullet world but is not a simulator test: list it in "
               "tests/conftest.py (SIM_TESTS, SIM_FIXTURES or SIM_MODULES)")

    def refuse(self, *args, **kwargs):
        item.stash[_WORLD_BUILT] = message
        raise RuntimeError(message)

    World.__init__ = refuse
    try:
        yield
    finally:
        World.__init__ = real_init


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_setup(item):
    with _no_world(item):
        yield


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_call(item):
    with _no_world(item):
        yield


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    report = outcome.get_result()
    message = item.stash.get(_WORLD_BUILT, None)
    if message is not None and report.when in ("setup", "call"):
        report.longrepr = message if not report.failed else f"{message}\n\n{report.longrepr}"
        report.outcome = "failed"


def pytest_runtest_logreport(report):
    if report.when in ("setup", "call") and "sim" not in report.keywords:
        _slow_fast_tests[report.nodeid] = _slow_fast_tests.get(report.nodeid, 0.0) + report.duration


def pytest_terminal_summary(terminalreporter):
    slow = sorted(((s, n) for n, s in _slow_fast_tests.items() if s > FAST_LOOP_LIMIT_S), reverse=True)
    if slow:
        terminalreporter.section(f"tests outside 'sim' that took over {FAST_LOOP_LIMIT_S:g} s")
        for seconds, nodeid in slow:
            terminalreporter.write_line(f"{seconds:6.2f} s  {nodeid}")
        terminalreporter.write_line("(list them in tests/conftest.py if a quiet machine agrees)")


# ----------------------------------------------------------------------------- fixtures


@pytest.fixture
def world():
    """A fresh :class:`sbgrasp.sim.world.World` with the default physics, closed afterwards."""
    from sbgrasp.sim.world import World

    w = World()
    try:
        yield w
    finally:
        w.close()


@pytest.fixture(scope="session")
def shipped_catalogue():
    """The shipped procedural object library only (no novel shapes: ``tests/test_shapes.py`` has
    them; no user imports); it is committed, so an empty one fails."""
    from sbgrasp.catalogue import load_catalogue

    cat = load_catalogue(include_user=False, include_shapes=False)
    if len(cat) == 0:
        pytest.fail("the shipped object library is empty (rebuild it with `python scripts/build_assets.py`)")
    return cat


@pytest.fixture
def user_library(tmp_path, monkeypatch):
    """A private, empty user object library (``SBGRASP_USER_LIBRARY`` points at it)."""
    from sbgrasp.catalogue import clear_cache

    lib = tmp_path / "user_library"
    monkeypatch.setenv("SBGRASP_USER_LIBRARY", str(lib))
    clear_cache()
    yield lib
    clear_cache()

"""Learned detectors (baseline, full, full+fs, full+obs) on a rendered observation."""

from __future__ import annotations

import numpy as np
import pytest

import torch

NAMES = ("baseline", "full", "full+fs", "full+obs")


@pytest.fixture(scope="session")
def observation():
    from sbgrasp.training.detect import fresh_observation

    obs, lo, hi = fresh_observation(3, clutter=True)
    return obs, lo, hi


def _inp(observation):
    from sbgrasp.detectors.base import DetectorInput

    obs, lo, hi = observation
    return DetectorInput.from_observation(obs, workspace_min_m=lo, workspace_max_m=hi)


@pytest.fixture(scope="session")
def tiny_weights(tmp_path_factory):
    """Untrained tiny-preset weights, biased so that seeds are graspable (and points foreground),
    with a constant 90 mm predicted width: the random widths of an untrained head clip to 0, and
    zero-width grasps all collide, so collision detection would leave nothing to check."""
    from sbgrasp.nn.checkpoint import save_checkpoint
    from sbgrasp.nn.models import build_model, make_config

    torch.manual_seed(0)
    d = tmp_path_factory.mktemp("learned_weights")
    paths = {}
    for v in ("baseline", "full", "seg"):
        m = build_model(make_config(v, "tiny"))
        with torch.no_grad():
            if v == "seg":
                m.fg_head[-1].bias[:] = torch.tensor([-5.0, 5.0])
            else:
                m.approach.net[-1].bias[:2] = torch.tensor([-5.0, 5.0])
                A = m.operation.num_angles  # operation head outputs: scores, angle logits, widths (A each)
                m.operation.net[-1].weight[2 * A:] = 0.0
                m.operation.net[-1].bias[2 * A:] = 0.09
        paths[v] = save_checkpoint(d / f"{v}_tiny.pt", m, dataset_manifest_hash="test")
    return paths


def _detector(name, w, **kw):
    from sbgrasp.detectors.registry import load_detector

    variant = "baseline" if name == "baseline" else "full"
    return load_detector(name, weights=w[variant], seg_weights=w["seg"], **kw)


#: the shipped weights give 84-329 grasps on the 3-object observation (CD on / off); far fewer means broken weights
SHIPPED_MIN_GRASPS = 20


def _check(g, min_grasps: int = 1):
    """A valid, score-sorted (N, 17) grasp array with at least ``min_grasps`` rows (an empty one fails)."""
    from sbgrasp.grasp import validate_grasp_array

    assert g.ndim == 2 and g.shape[1] == 17
    assert len(g) >= min_grasps, f"{len(g)} grasps, expected at least {min_grasps}"
    assert np.all(np.isfinite(g)), "non-finite grasp values"
    validate_grasp_array(g, rotation_tol=1e-2)
    assert np.all(np.diff(g[:, 0]) <= 1e-12), "not score-sorted"
    assert np.all((g[:, 1] >= 0) & (g[:, 1] <= 0.1 + 1e-6))  # a float32 file reads 0.1 as 0.1000000015


def test_registered():
    from sbgrasp.detectors.registry import available_detectors

    assert set(NAMES) <= set(available_detectors())


@pytest.mark.parametrize("name", NAMES)
def test_detector_returns_valid_sorted_grasps_and_cd_switch_changes_output(name, tiny_weights, observation):
    inp = _inp(observation)
    off = _detector(name, tiny_weights, collision_detection=False).detect(inp)
    on_det = _detector(name, tiny_weights)  # CD on by default
    on = on_det.detect(inp)
    _check(off, min_grasps=20)  # 48 seeds, one grasp each
    _check(on)
    assert len(on) < len(off), "collision detection removed nothing"
    t = on_det.inner.last_timing
    assert set(t) == {"preprocess", "network", "decode", "cd"} and all(v >= 0 for v in t.values())
    # camera-frame grasps near the observed cloud (in front of the camera, within the depth range)
    z = off[:, 15]
    d = observation[0]["depth"]
    assert np.all(z > 0) and np.all(z < d[d > 0].max() + 0.05)


def test_detector_is_deterministic(tiny_weights, observation):
    inp = _inp(observation)
    a = _detector("full", tiny_weights).detect(inp)
    b = _detector("full", tiny_weights).detect(inp)
    np.testing.assert_array_equal(a, b)


class _NoClusters(torch.nn.Module):
    """A segmentation 'net' that finds nothing: all points background, K = 0 clusters."""

    def forward(self, points, **shared):
        B, N, _ = points.shape
        logits = torch.zeros(B, N, 2)
        logits[..., 0] = 1.0
        return {"fg_logits": logits, "center_offsets": torch.zeros(B, N, 3)}

    def segment(self, points, pred=None, **caps):
        return [torch.full((points.shape[1],), -1, dtype=torch.long) for _ in range(points.shape[0])]


@pytest.mark.parametrize("name", ["full+obs", "full+fs"])
def test_obs_and_fs_with_no_clusters_fall_back_to_plain_seeds(name, tiny_weights, observation):
    inp = _inp(observation)
    plain = _detector("full", tiny_weights, collision_detection=False).detect(inp)
    det = _detector(name, tiny_weights, collision_detection=False)
    used = det.detect(inp)
    assert det.inner.last_strategy_used == (2 if name == "full+obs" else 1)
    det.inner.seg_model = _NoClusters()
    g = det.detect(inp)
    assert det.inner.last_strategy_used == 0
    np.testing.assert_allclose(g, plain, atol=1e-6)
    if name == "full+obs":  # (FS over an all-foreground cloud is FPS over all points = the plain seeds)
        assert not (len(used) == len(plain) and np.allclose(used, plain))


def test_preprocess_keeps_the_workspace_and_samples_n(observation):
    from sbgrasp.detectors.learned import preprocess

    inp = _inp(observation)
    pts, scene = preprocess(inp, 5000, np.random.default_rng(0))
    assert pts.shape == (5000, 3) and len(scene) > 0
    T = inp.T_world_cam
    w = scene @ T[:3, :3].T + T[:3, 3]
    lo, hi = np.asarray(inp.workspace_min_m), np.asarray(inp.workspace_max_m)
    assert np.all(w[:, :2] >= lo[:2] - 1e-9) and np.all(w[:, :2] <= hi[:2] + 1e-9)
    assert np.all(w[:, 2] >= lo[2] - 0.02 - 1e-9)
    assert (w[:, 2] > lo[2] + 0.01).mean() > 0.05  # objects are in it


def test_missing_weights_name_the_rebuild_command(tmp_path):
    from sbgrasp.detectors.learned import LearnedDetector

    with pytest.raises(FileNotFoundError, match="train_shipped"):
        LearnedDetector("full", weights=tmp_path / "nope.pt")


def test_detect_cli_writes_grasps_and_picture(tiny_weights, observation, tmp_path, monkeypatch):
    import sbgrasp.detectors.learned as L
    from sbgrasp.grasp import load_grasps
    from sbgrasp.training.detect import run_detect

    obs, lo, hi = observation
    f = tmp_path / "obs.npz"
    np.savez(f, **obs, workspace_min_m=np.asarray(lo), workspace_max_m=np.asarray(hi))
    monkeypatch.setattr(L, "weights_path", lambda v, preset="cpu": tiny_weights[v])
    info = run_detect("full", tmp_path / "out", observation=str(f), top=10)
    g = load_grasps(tmp_path / "out" / "grasps.npy")
    _check(g)
    assert info["grasps"] == len(g) > 0 and info["top"] == min(10, len(g))  # every grasp saved, 10 drawn
    from PIL import Image

    im = np.asarray(Image.open(tmp_path / "out" / "grasps.png"))
    assert im.shape[:2] == obs["depth"].shape
    assert not np.array_equal(im[..., :3], obs["rgb"][..., :3])


SHIPPED = [n for n in NAMES]


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_weights(name, observation):
    from sbgrasp.detectors.learned import weights_path

    need = ["baseline" if name == "baseline" else "full"] + (["seg"] if "+" in name else [])
    missing = [str(weights_path(v)) for v in need if not weights_path(v).is_file()]
    assert not missing, f"shipped weights missing: {missing} (rebuild with scripts/train_shipped.sh)"
    from sbgrasp.detectors.registry import load_detector

    det = load_detector(name)
    g = det.detect(_inp(observation))
    _check(g, min_grasps=SHIPPED_MIN_GRASPS)
    for v in need:
        assert weights_path(v).stat().st_size < 5e6


def test_name_at_weights_spec_loads_other_checkpoints(tiny_weights, observation, tmp_path):
    from sbgrasp.detectors.registry import load_detector

    det = load_detector(f"full@{tiny_weights['full']}", seg_weights=tiny_weights["seg"])
    assert det.name == f"full@{tiny_weights['full']}"
    _check(det.detect(_inp(observation)))
    with pytest.raises(FileNotFoundError, match="no weights file"):
        load_detector(f"full@{tmp_path / 'missing.pt'}")
    with pytest.raises(ValueError, match="unknown detector"):
        load_detector(f"fancy@{tiny_weights['full']}")


def test_table_test_rejects_grasps_whose_fingers_go_below_the_table(observation):
    """Top-down grasps over the table: fingertips above the plane pass, below it fail, and a
    wide grasp tilted sideways fails when its lower finger reaches the table."""
    from sbgrasp.detectors.learned import table_collisions
    from sbgrasp.grasp import rotation_from_approach

    inp = _inp(observation)
    T = np.asarray(inp.T_world_cam)
    z_table = float(inp.workspace_min_m[2])
    centre = np.array([0.5, 0.0, 0.0])

    def row(height, width, depth=0.02, tilt=0.0, angle=0.0):
        a_world = np.array([np.sin(tilt), 0.0, -np.cos(tilt)])  # approach downwards, tilted about y
        R_world = rotation_from_approach(a_world[None], np.array([angle]))[0]
        t_world = centre + np.array([0, 0, z_table + height])
        g = np.zeros(17)
        g[0], g[1], g[2], g[3] = 1.0, width, 0.02, depth
        g[4:13] = (T[:3, :3].T @ R_world).reshape(-1)
        g[13:16] = T[:3, :3].T @ (t_world - T[:3, 3])
        return g

    g = np.stack([row(0.03, 0.04), row(0.015, 0.04), row(0.025, 0.04), row(0.05, 0.1, tilt=1.2, angle=np.pi / 2),
                  row(0.05, 0.1, tilt=1.2)])
    hit = table_collisions(g, inp)
    # fingertips at 0.03 - 0.02 = 0.01 above: ok; 0.015 - 0.02 < 0: hit; 0.025 - 0.02 = 5 mm: ok
    assert hit.tolist()[:3] == [False, True, False]
    # tilted 69 degrees, 0.10 wide, closing axis turned towards the vertical: the lower finger
    # reaches below the table; the same grasp closing horizontally stays clear
    assert hit[3] and not hit[4]


def test_fit_above_table_shortens_the_depth_of_grasps_on_thin_parts(observation):
    from sbgrasp.detectors.learned import MIN_DEPTH_M, TABLE_CLEARANCE_M, fit_above_table, table_collisions
    from sbgrasp.grasp import rotation_from_approach

    inp = _inp(observation)
    T = np.asarray(inp.T_world_cam)
    z_table = float(inp.workspace_min_m[2])

    def row(height, depth, approach):
        R_world = rotation_from_approach(np.asarray(approach, float)[None], np.array([0.0]))[0]
        g = np.zeros(17)
        g[0], g[1], g[2], g[3] = 1.0, 0.03, 0.02, depth
        g[4:13] = (T[:3, :3].T @ R_world).reshape(-1)
        g[13:16] = T[:3, :3].T @ (np.array([0.5, 0.0, z_table + height]) - T[:3, 3])
        return g

    down = (0.0, 0.0, -1.0)
    g = np.stack([row(0.004, 0.02, down),    # a 4 mm part: tips 16 mm below the table -> too deep to fix
                  row(0.012, 0.02, down),    # tips 8 mm below: shorten to 20 - 8 - 1.5 = 10.5 mm
                  row(0.03, 0.02, down),     # clear: unchanged
                  row(0.005, 0.02, (1.0, 0.0, 0.0))])  # horizontal approach below the table: no fix
    out, ok = fit_above_table(g, inp)
    assert ok.tolist() == [False, True, True, False]
    assert out[1, 3] == pytest.approx(0.02 - (0.02 - 0.012) - TABLE_CLEARANCE_M, abs=1e-9)
    assert out[2, 3] == 0.02 and out[1, 3] >= MIN_DEPTH_M
    assert not table_collisions(out[ok], inp).any()
    # shortened by exactly the clearance margin: the lowest point sits TABLE_CLEARANCE_M above the table
    from sbgrasp.geometry.collision import plane_clearance

    R = T[:3, :3][None] @ out[1:2, 4:13].reshape(-1, 3, 3)
    t = out[1:2, 13:16] @ T[:3, :3].T + T[:3, 3]
    assert plane_clearance(R, t, out[1:2, 1], out[1:2, 3], (0, 0, 1), z_table)[0] == pytest.approx(TABLE_CLEARANCE_M)


def test_learned_detector_counts_and_one_grasp_per_seed(observation, tiny_weights):
    inp = _inp(observation)
    det = _detector("baseline", tiny_weights).inner
    g = det.detect(inp)
    c = det.last_counts
    assert c["candidates"] == 4 * c["seeds"]          # one candidate per depth bin
    assert c["candidates"] >= c["table_ok"] >= c["cd_ok"] >= c["grasps"] == len(g)
    assert c["grasps"] <= c["seeds"]                  # at most one grasp per seed
    pos = np.round(g[:, 13:16], 9)
    assert len({tuple(p) for p in pos}) == len(g)     # seeds are distinct points
    # the table test never lets a finger below the table plane
    from sbgrasp.detectors.learned import table_collisions

    assert not table_collisions(g, inp).any()
    # all_seeds (AP evaluation): every seed gives a candidate set, so at least as many grasps
    det_all = _detector("baseline", tiny_weights, all_seeds=True).inner
    det_all.detect(inp)
    assert det_all.last_counts["seeds"] == det_all.config.num_seeds >= c["seeds"]


def test_lazy_candidate_checks_equal_checking_every_candidate(observation, tiny_weights):
    """Per seed the best-ranked candidate that survives fit, table test and CD: checking lazily
    (each seed's best first, then the next of the seeds that failed) gives what fitting and
    checking all candidates and keeping each seed's best does, with fewer candidates checked (the
    can steps off: the reference below has none of them)."""
    from sbgrasp.detectors.learned import CAN_STEPS_OFF, _clouds, fit_above_table, FG_HEIGHT_M, MARGIN_M, TABLE_BAND_M
    from sbgrasp.grasp import SCORE
    from sbgrasp.nn.collision import JawFit, ModelFreeCollisionDetector
    from sbgrasp.nn.decode import best_per_seed

    inp = _inp(observation)
    _, cd_cloud = _clouds(inp, FG_HEIGHT_M, MARGIN_M, TABLE_BAND_M)
    det = _detector("full", tiny_weights, **CAN_STEPS_OFF).inner
    rng = np.random.default_rng(0)
    base = _detector("full", tiny_weights, collision_detection=False, **CAN_STEPS_OFF).inner.detect(inp)
    assert len(base) >= 20
    # synthetic candidates: 4 per seed around the detector's own grasps, random scores, widths
    # and depths, so that some seeds lose their best candidate to the checks and some lose all
    cand = np.repeat(base[:20], 4, axis=0)
    seeds = np.repeat(np.arange(len(cand) // 4), 4)
    cand[:, 0] = rng.random(len(cand))
    cand[:, 1] = rng.uniform(0.0, 0.1, len(cand))
    cand[:, 3] = rng.choice([0.005, 0.01, 0.02, 0.03], len(cand))
    counts = {}
    got, _ = det._best_valid_per_seed(cand, seeds, inp, cd_cloud, counts)
    # reference: every candidate fitted and checked, upright-weighted, best per seed
    g = JawFit(cd_cloud).fit(cand, clearance_m=det.fit_clearance_m, center=True)
    g, ok = fit_above_table(g, inp)
    collide, empty = ModelFreeCollisionDetector(cd_cloud, det.collision_config).detect(g)
    ok &= ~collide & ~empty
    from sbgrasp.detectors.learned import _world_grasps

    _, R, _ = _world_grasps(g, inp)
    g[:, SCORE] *= np.clip(-R[:, 2, 0], 0.0, 1.0) ** det.upright_power
    want = best_per_seed(g[ok], seeds[ok])
    assert 0 < len(want) < 20                          # some seeds lose every candidate
    assert got.shape == want.shape
    np.testing.assert_allclose(got, want, atol=1e-7)   # float32 fits in other batches: ~1e-9 m apart
    assert counts["checked"] < len(cand)               # fewer candidates checked than all
    assert counts["checked"] >= counts["table_ok"] >= counts["cd_ok"] == len(got)


def test_lazy_checks_with_the_can_steps_equal_each_candidate_checked_on_its_own(observation, tiny_weights):
    """With the shipped can steps (and the thin-part precedence), the lazy rounds give each seed the
    best-ranked of its candidates that survive when each candidate is moved and checked alone; and
    checking all candidates in one round (each its own seed) gives what checking them one by one
    does: a candidate's steps and checks do not depend on the other candidates of its round."""
    from sbgrasp.detectors.learned import _clouds_and_thin, _world_grasps, FG_HEIGHT_M, MARGIN_M, TABLE_BAND_M
    from sbgrasp.grasp import SCORE

    inp = _inp(observation)
    _, cd_cloud, thin_cloud = _clouds_and_thin(inp, FG_HEIGHT_M, MARGIN_M, TABLE_BAND_M)
    det = _detector("full", tiny_weights).inner
    assert det.centre_closing and det.snap_upright_deg > 0 and det.top_anchor and det.thin_part_precedence
    rng = np.random.default_rng(1)
    base = _detector("full", tiny_weights, collision_detection=False).inner.detect(inp)
    assert len(base) >= 20
    # 4 candidates per seed drawn from different grasps (the steps refit width and depth, so copies
    # of one grasp would all survive or all fail), random scores: seeds lose their best, or all
    cand = base[rng.integers(0, len(base), 80)]
    seeds = np.repeat(np.arange(20), 4)
    cand[:, 0] = rng.random(len(cand))
    counts, one_round = {}, {}
    got, _ = det._best_valid_per_seed(cand, seeds, inp, cd_cloud, counts, thin_cloud)
    each, _ = det._best_valid_per_seed(cand, np.arange(len(cand)), inp, cd_cloud, one_round, thin_cloud)
    assert one_round["checked"] == len(cand) and one_round["centred"] > 0 and one_round["anchored"] > 0
    alone = [det._best_valid_per_seed(cand[i:i + 1], np.zeros(1, dtype=int), inp, cd_cloud, {}, thin_cloud)[0]
             for i in range(len(cand))]
    survived = np.array([len(a) == 1 for a in alone])
    np.testing.assert_allclose(each, np.concatenate(alone), atol=1e-7)
    _, R, _ = _world_grasps(cand, inp)
    ranked = cand[:, SCORE] * np.clip(-R[:, 2, 0], 0.0, 1.0) ** det.upright_power   # the rounds' ranking
    best = {}
    for i in np.lexsort((-ranked, seeds)):          # by seed, best first, ties by index
        if survived[i] and int(seeds[i]) not in best:
            best[int(seeds[i])] = alone[i][0]
    want = np.array([best[k] for k in sorted(best)])
    assert 0 < len(want) < 20 and counts["checked"] < len(cand)
    assert got.shape == want.shape
    np.testing.assert_allclose(got, want, atol=1e-7)


def test_min_seeds_tops_up_when_no_seed_is_graspable(observation, tmp_path):
    """A model whose graspable head says 'no' everywhere still proposes grasps (best-k seeds)."""
    from sbgrasp.nn.checkpoint import save_checkpoint
    from sbgrasp.nn.models import build_model, make_config

    torch.manual_seed(0)
    m = build_model(make_config("baseline", "tiny"))
    with torch.no_grad():
        m.approach.net[-1].bias[:2] = torch.tensor([5.0, -5.0])  # nothing graspable
    w = save_checkpoint(tmp_path / "b.pt", m, dataset_manifest_hash="test")
    from sbgrasp.detectors.registry import load_detector

    inp = _inp(observation)
    none = load_detector("baseline", weights=w, min_seeds=0).inner
    none.detect(inp)
    assert none.last_counts["seeds"] == 0
    some = load_detector("baseline", weights=w, min_seeds=8).inner
    some.detect(inp)
    assert some.last_counts["seeds"] == 8


def test_collision_cloud_keeps_the_workspace_without_the_table(observation):
    from sbgrasp.detectors.learned import TABLE_BAND_M, collision_cloud, preprocess

    inp = _inp(observation)
    cloud = collision_cloud(inp)
    T = np.asarray(inp.T_world_cam)
    w = cloud @ T[:3, :3].T + T[:3, 3]
    assert len(cloud) and (w[:, 2] > inp.workspace_min_m[2] + TABLE_BAND_M).all()
    _, cut = preprocess(inp, 1000, np.random.default_rng(0))
    wc = cut @ T[:3, :3].T + T[:3, 3]
    above = wc[wc[:, 2] > inp.workspace_min_m[2] + TABLE_BAND_M]
    assert len(cloud) >= len(above)  # the uncut cloud holds every object point of the cut one


def test_importing_the_learned_module_first_keeps_the_builtin_detectors():
    import subprocess
    import sys

    code = ("import sbgrasp.detectors.learned\n"
            "from sbgrasp.evaluation.predict import load_for_evaluation\n"
            "print(load_for_evaluation('antipodal').name)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().endswith("antipodal")


def test_crop_margin_and_foreground_height_set_the_network_input_crop(observation, tiny_weights, monkeypatch):
    import sbgrasp.detectors.learned as learned

    with pytest.raises(ValueError, match="crop_margin_m"):
        _detector("baseline", tiny_weights, crop_margin_m=-0.01)
    with pytest.raises(ValueError, match="fg_height_m"):
        _detector("baseline", tiny_weights, fg_height_m=-0.001)
    seen = []
    real = learned._clouds
    real_with_thin = learned._clouds_and_thin

    def spy(inp, fg_height_m, margin_m, table_band_m, thin_parts):
        seen.append((fg_height_m, margin_m, thin_parts))
        return real_with_thin(inp, fg_height_m, margin_m, table_band_m, thin_parts)

    monkeypatch.setattr(learned, "_clouds_and_thin", spy)
    inp = _inp(observation)
    _detector("baseline", tiny_weights).inner.detect(inp)
    _detector("baseline", tiny_weights, crop_margin_m=0.1, fg_height_m=0.03, thin_parts=False).inner.detect(inp)
    assert seen == [(learned.FG_HEIGHT_M, learned.MARGIN_M, True), (0.03, 0.1, False)]
    above_all, _ = real(inp, 0.19, learned.MARGIN_M, learned.TABLE_BAND_M)
    default, _ = real(inp, learned.FG_HEIGHT_M, learned.MARGIN_M, learned.TABLE_BAND_M)
    assert len(above_all) > len(default)  # no foreground: the crop falls back to the whole workspace
    narrow, _ = real(inp, 0.01, learned.MARGIN_M, learned.TABLE_BAND_M)
    wide, _ = real(inp, 0.01, 0.1, learned.TABLE_BAND_M)
    assert len(wide) > len(narrow)  # a wider box holds more of the table


def test_upright_power_prefers_upright_hands_and_fit_width_narrows_the_opening(observation, tiny_weights):
    from sbgrasp.detectors.learned import _world_grasps

    with pytest.raises(ValueError, match="upright_power"):
        _detector("baseline", tiny_weights, upright_power=-1.0)
    inp = _inp(observation)

    def upright(g):
        return -_world_grasps(g, inp)[1][:, 2, 0]

    raw = dict(fit_width=False, upright_power=0.0)
    plain = _detector("baseline", tiny_weights, **raw).inner.detect(inp)
    up = _detector("baseline", tiny_weights, fit_width=False, upright_power=32.0).inner.detect(inp)
    _check(plain), _check(up)
    assert upright(up).mean() > upright(plain).mean() + 0.05
    assert upright(up[:10]).min() > 0.9  # the best hands point (nearly) straight down
    fitted = _detector("baseline", tiny_weights, fit_width=True, upright_power=0.0).inner.detect(inp)
    _check(fitted)
    assert fitted[:, 1].min() < plain[:, 1].min() - 0.005   # narrowed to the points between the jaws
    with pytest.raises(ValueError, match="fit_width"):
        _detector("baseline", tiny_weights, fit_width="wide")
    with pytest.raises(ValueError, match="fit_clearance_m"):
        _detector("baseline", tiny_weights, fit_clearance_m=0.05)
    # the clearance is what the fit adds past the points: 1 cm more per side, 2 cm wider openings
    # wherever neither is capped at the gripper's 0.10 m
    tight = _detector("baseline", tiny_weights, fit_width="center", fit_clearance_m=0.0, upright_power=0.0,
                      collision_detection=False).inner.detect(inp)
    loose = _detector("baseline", tiny_weights, fit_width="center", fit_clearance_m=0.01, upright_power=0.0,
                      collision_detection=False).inner.detect(inp)
    a = {tuple(np.round(r[13:16], 6)): r[1] for r in tight}
    # (a grasp with nothing in reach keeps the tiny weights' constant 0.09 m in both)
    pairs = [(a[k], r[1]) for r in loose if (k := tuple(np.round(r[13:16], 6))) in a and r[1] < 0.1
             and abs(a[k] - 0.09) > 1e-6]  # (float32 0.09)
    assert len(pairs) >= 5 and all(abs(w1 - w0 - 0.02) < 1e-6 for w0, w1 in pairs)
    # collision_config from the command line (a dict) becomes a CollisionConfig; a bad key says so
    det = _detector("baseline", tiny_weights, collision_config={"voxel_m": 0.005}).inner
    assert det.settings()["collision_config"]["voxel_m"] == 0.005
    with pytest.raises(ValueError, match="collision_config"):
        _detector("baseline", tiny_weights, collision_config={"voxel": 0.005})
    # the deployed defaults: both on, and recorded with the effective settings and weight hashes
    from sbgrasp.detectors.learned import FIT_CLEARANCE_M, UPRIGHT_POWER

    s = _detector("full+obs", tiny_weights).inner.settings()
    assert s["fit_width"] == "center" and s["upright_power"] == UPRIGHT_POWER and s["fit_clearance_m"] == FIT_CLEARANCE_M
    assert s["thin_parts"] is True
    with pytest.raises(ValueError, match="thin_parts"):
        _detector("baseline", tiny_weights, thin_parts="no")
    assert len(s["weights"]["sha256"]) == 16 and s["seg_weights"]["sha256"] != s["weights"]["sha256"]
    import json

    json.dumps(s)
    # AP evaluation scores the network as trained: no deployment preference
    from sbgrasp.evaluation.predict import load_for_evaluation

    ev = load_for_evaluation("baseline", weights=tiny_weights["baseline"]).inner
    assert ev.fit_width is False and ev.upright_power == 0.0 and ev.all_seeds and ev.thin_parts is False
    assert ev.centre_closing is False and ev.snap_upright_deg == 0.0 and ev.top_anchor is False


def test_can_steps_are_on_by_default_validated_recorded_and_counted(observation, tiny_weights):
    """centre_closing / snap_upright_deg / top_anchor: on by default (the centring only where the
    jaw fit is "center", which it needs), validated, recorded; they move candidates (counted in
    last_counts) and still return valid grasps, and switched off they give other grasps."""
    from sbgrasp.detectors.learned import SNAP_UPRIGHT_DEG, TOP_ANCHOR

    s = _detector("baseline", tiny_weights).inner.settings()
    assert s["centre_closing"] is True and s["snap_upright_deg"] == SNAP_UPRIGHT_DEG == 10.0
    assert s["top_anchor"] == TOP_ANCHOR == "deep"
    for fit in (True, False):  # the default centring follows the jaw fit; asked for, it is refused
        assert _detector("baseline", tiny_weights, fit_width=fit).inner.centre_closing is False
        with pytest.raises(ValueError, match="centre_closing needs"):
            _detector("baseline", tiny_weights, centre_closing=True, fit_width=fit)
    with pytest.raises(ValueError, match="centre_closing"):
        _detector("baseline", tiny_weights, centre_closing="yes")
    with pytest.raises(ValueError, match="snap_upright_deg"):
        _detector("baseline", tiny_weights, snap_upright_deg=45.0)
    with pytest.raises(ValueError, match="top_anchor"):
        _detector("baseline", tiny_weights, top_anchor="high")
    with pytest.raises(ValueError, match="thin_part_precedence"):
        _detector("baseline", tiny_weights, thin_part_precedence="no")
    assert s["thin_part_precedence"] is True
    from sbgrasp.detectors.learned import CAN_STEPS_OFF, can_step_settings

    # as it acts: the precedence moves nothing where no other step moves a hand; absent from a
    # recorded run (made before it), off
    assert can_step_settings({})["thin_part_precedence"] is True
    assert can_step_settings({**CAN_STEPS_OFF, "thin_part_precedence": True}) == can_step_settings(recorded={})
    assert can_step_settings(recorded=s) == can_step_settings({})
    assert can_step_settings(recorded={**s, "thin_part_precedence": False})["thin_part_precedence"] is False
    # the narrow way: on by default, off in a run recorded before it, inert without a jaw fit or the snap
    assert s["narrow_way"] is True and can_step_settings({})["narrow_way"] is True
    assert can_step_settings(recorded={k: v for k, v in s.items() if k != "narrow_way"})["narrow_way"] is False
    assert can_step_settings({"fit_width": False})["narrow_way"] is False
    assert can_step_settings({"snap_upright_deg": 0.0})["narrow_way"] is False
    with pytest.raises(ValueError, match="narrow_way"):
        _detector("baseline", tiny_weights, narrow_way="no")
    inp = _inp(observation)
    det = _detector("baseline", tiny_weights, centre_closing=True, snap_upright_deg=10.0, top_anchor=True).inner
    g = det.detect(inp)
    _check(g)
    c = det.last_counts
    assert c["centred"] > 0 and c["anchored"] > 0 and c["snapped"] >= 0 and c["too_wide"] >= 0
    assert c["kept_unmoved"] <= c["checked"]
    s = det.settings()
    assert s["centre_closing"] is True and s["snap_upright_deg"] == 10.0 and s["top_anchor"] is True
    off = _detector("baseline", tiny_weights, centre_closing=False, snap_upright_deg=0.0, top_anchor=False).inner
    plain = off.detect(inp)
    assert "centred" not in off.last_counts and "anchored" not in off.last_counts
    assert not np.array_equal(plain, g)
    _check(_detector("baseline", tiny_weights).inner.detect(inp))


def test_obs_cluster_caps_reach_the_mean_shift_and_are_recorded(observation, tiny_weights, monkeypatch):
    import sbgrasp.nn.segnet as segnet
    from sbgrasp.detectors.learned import CLUSTER_MAX_SEEDS, CLUSTER_MAX_VOTES

    seen = []
    real = segnet.mean_shift_cluster

    def spy(votes, **kw):
        seen.append(kw)
        return real(votes, **kw)

    monkeypatch.setattr(segnet, "mean_shift_cluster", spy)
    inp = _inp(observation)
    default = _detector("full+obs", tiny_weights).inner
    default.detect(inp)
    # the default seed cap: CLUSTER_MAX_SEEDS, or the seg net's own when lower (tiny preset: 128)
    assert seen[-1]["max_seeds"] == min(CLUSTER_MAX_SEEDS, default.seg_model.config.ms_max_seeds) == 128
    assert seen[-1]["max_votes"] == CLUSTER_MAX_VOTES
    det = _detector("full+obs", tiny_weights, cluster_max_seeds=7, cluster_max_votes=300).inner
    det.detect(inp)
    assert seen[-1]["max_seeds"] == 7 and seen[-1]["max_votes"] == 300
    s = det.settings()
    assert s["cluster_max_seeds"] == 7 and s["cluster_max_votes"] == 300
    assert "cluster_max_seeds" not in _detector("full+fs", tiny_weights).inner.settings()  # FS does not cluster
    with pytest.raises(ValueError, match="cluster_max_seeds"):
        _detector("full+obs", tiny_weights, cluster_max_seeds=0)


def _script(name):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "scripts" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_seed_calibration_rates_every_seed_of_saved_observations_and_training_frames(
        observation, tiny_weights, tmp_path, capsys):
    from sbgrasp.data.primitives import build_tiny_dataset
    from sbgrasp.detectors.remote import save_observation

    cal = _script("seed_calibration")
    assert cal.main(["--obs", str(tmp_path / "empty"), "--weights", str(tiny_weights["baseline"])]) == 2
    assert "no observations" in capsys.readouterr().err
    save_observation(tmp_path / "obs" / "trial0000_attempt00.npz", _inp(observation))
    assert cal.main(["--obs", str(tmp_path / "obs"), "--weights", str(tiny_weights["baseline"])]) == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    import re

    n, table, objects, passed = map(int, re.search(
        r"seeds (\d+), on the table (\d+) .*on objects (\d+) .*pass (\d+)", line).groups())
    assert table + objects == n and table > 0 and objects > 0  # a clutter pile on a table
    assert passed == n  # the test weights call every seed graspable
    data = build_tiny_dataset(tmp_path / "tiny")
    assert cal.main(["--data", str(data), "--frames", "2", "--weights", str(tiny_weights["baseline"])]) == 0
    rows = [x for x in capsys.readouterr().out.splitlines() if "frame" in x]
    assert len(rows) == 2 and all("crop" in r and "pass" in r for r in rows)

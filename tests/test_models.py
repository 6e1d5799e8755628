"""Models, losses, decoding, sampling, collision and checkpoints on tiny inputs (tiny preset)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sbgrasp.grasp import DEPTH_BINS_M, MAX_WIDTH_M, generate_views, rotation_from_approach, validate_grasp_array
from sbgrasp.nn.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from sbgrasp.nn.collision import (CollisionConfig, ModelFreeCollisionDetector, filter_collisions, fit_width_to_points,
                                  voxel_downsample)
from sbgrasp.nn.decode import decode_predictions
from sbgrasp.nn.heads import rotation_from_approach_torch
from sbgrasp.nn.losses import (dummy_grasp_labels, grasp_loss, sbl_bin_edges, sbl_bin_index, sbl_histogram,
                               sbl_weights_from_counts, seg_loss)
from sbgrasp.nn.models import GraspNetModel, ModelConfig, build_model, count_parameters, make_config
from sbgrasp.nn.sampling import object_balanced_sample, predict_with_sampling
from sbgrasp.nn.segnet import SegNet, mean_shift_cluster

@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    """Tiny tensors: one thread is faster on a shared 2-core machine; restored afterwards."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def scene(B=1, N=1024, seed=0):
    """A table (z = 0.6) with three boxes standing on it, camera frame, metres."""
    g = torch.Generator().manual_seed(seed)
    n_tab = N // 2
    tab = torch.rand(B, n_tab, 3, generator=g) * torch.tensor([0.3, 0.3, 0.0]) + torch.tensor([-0.15, -0.15, 0.6])
    objs, inst = [], []
    per = (N - n_tab) // 3
    for k, (cx, cy, s) in enumerate([(-0.07, -0.05, 0.04), (0.06, 0.0, 0.03), (0.0, 0.08, 0.02)]):
        n = per if k < 2 else N - n_tab - 2 * per
        p = torch.rand(B, n, 3, generator=g) * s + torch.tensor([cx, cy, 0.6 - s])
        objs.append(p)
        inst.append(torch.full((B, n), k + 1))
    pts = torch.cat([tab, *objs], dim=1)
    instance = torch.cat([torch.zeros(B, n_tab, dtype=torch.long), *inst], dim=1)
    return pts.float(), instance


def tiny(variant, **kw):
    torch.manual_seed(0)
    return build_model(make_config(variant, "tiny", **kw))


# ------------------------------------------------------------------ configs and shapes


def test_presets_and_variants():
    paper = make_config("full", "paper")
    assert paper.num_points == 20000 and paper.num_seeds == 1024 and paper.sa1_npoint == 2048
    assert paper.crop_radii_m == (0.02, 0.04, 0.06, 0.08) and paper.crop_nsample == 64 and paper.seed_gate
    base = make_config("baseline", "paper")
    assert base.crop_radii_m == (0.05,) and not base.seed_gate and not base.sbl and not base.ncm
    cpu = make_config("full", "cpu")
    assert cpu.num_points == 10000 and cpu.num_seeds == 512 and cpu.crop_nsample == 16
    assert make_config("seg", "cpu").num_seeds == 256 and make_config("seg", "paper").num_seeds == 1024
    assert ModelConfig.from_dict(cpu.to_dict()) == cpu
    with pytest.raises(ValueError):
        make_config("nope")
    with pytest.raises(ValueError):
        make_config("full", "huge")


@pytest.mark.parametrize("variant", ["baseline", "full"])
def test_grasp_model_shapes(variant):
    m = tiny(variant).eval()
    cfg = m.config
    pts, _ = scene(2, cfg.num_points)
    with torch.no_grad():
        out = m(pts)
    B, M, D, A = 2, cfg.num_seeds, 4, 12
    assert out["seed_xyz"].shape == (B, M, 3)
    assert out["seed_inds"].shape == (B, M) and out["seed_inds"].dtype == torch.long
    assert torch.allclose(torch.gather(pts, 1, out["seed_inds"][..., None].expand(B, M, 3)), out["seed_xyz"])
    assert out["seed_features"].shape == (B, cfg.sa2_mlp[-1], M)
    assert out["graspable_logits"].shape == (B, M, 2)
    assert out["view_scores"].shape == (B, M, 300)
    assert out["top_view_inds"].shape == (B, M) and out["top_view_rot"].shape == (B, M, 3, 3)
    assert torch.equal(out["crop_xyz"], out["seed_xyz"])
    for k in ("grasp_score", "grasp_angle_logits", "grasp_width", "grasp_tolerance"):
        assert out[k].shape == (B, M, D, A), k
        assert torch.isfinite(out[k]).all()
    assert (m.grouping.gate is not None) == (variant == "full")
    assert len(m.grouping.mlps) == (4 if variant == "full" else 1)


def test_training_forward_matches_grasp_points():
    m = tiny("full").train()
    pts, _ = scene(1, m.config.num_points)
    lab = dummy_grasp_labels(pts, 20)
    lab["grasp_points_valid"][0, 10:] = False
    out = m(pts, lab["grasp_points"], lab["grasp_points_valid"])
    gi = out["seed_grasp_inds"]
    assert gi.shape == (1, m.config.num_seeds) and bool(out["seed_grasp_valid"].all())
    assert int(gi.max()) < 10  # padding rows are never matched
    d = torch.cdist(out["seed_xyz"][0].double(), lab["grasp_points"][0, :10].double())
    assert torch.equal(gi[0], d.argmin(1))
    assert torch.allclose(out["crop_xyz"][0], lab["grasp_points"][0][gi[0]])
    # a frame without any valid grasp point crops at the seeds and marks the match invalid
    lab["grasp_points_valid"][:] = False
    out = m(pts, lab["grasp_points"], lab["grasp_points_valid"])
    assert not bool(out["seed_grasp_valid"].any())
    assert torch.equal(out["crop_xyz"], out["seed_xyz"])


def test_segnet_shapes_and_loss():
    m = tiny("seg")
    assert isinstance(m, SegNet)
    pts, inst = scene(2, m.config.num_points)
    out = m(pts)
    assert out["fg_logits"].shape == (2, pts.shape[1], 2)
    assert out["center_offsets"].shape == (2, pts.shape[1], 3)
    loss, terms = seg_loss(out, {"instance": inst}, pts)
    assert torch.isfinite(loss)
    loss.backward()
    m.eval()
    labels = m.segment(pts)
    assert len(labels) == 2 and labels[0].shape == (pts.shape[1],) and labels[0].dtype == torch.long


def test_segnet_reuses_the_grasp_nets_sa1_grouping_with_the_same_answer():
    """FPS is greedy from index 0 and ball-query rows are per centre: the seg net's SA1 (fewer
    centres, same radius and samples) is a prefix of the grasp net's, so sharing it changes nothing."""
    from sbgrasp.nn.encoder import BallGrouping

    seg = tiny("seg").eval()
    grasp = build_model(make_config("full", "tiny", sa1_npoint=2 * seg.config.sa1_npoint)).eval()
    pts, _ = scene(2, seg.config.num_points)
    with torch.no_grad():
        g = grasp.encode(pts)["sa1_grouping"]
        assert g.serves(seg.encoder.sa1.npoint, seg.encoder.sa1.radius, seg.encoder.sa1.nsample)
        alone, shared = seg(pts), seg(pts, sa1_grouping=g)
        for k in alone:
            assert torch.equal(alone[k], shared[k]), k
        # a grouping that does not serve (another radius) is ignored, not misused
        other = BallGrouping(g.inds, g.idx, g.radius * 2, g.nsample)
        assert not other.serves(seg.encoder.sa1.npoint, seg.encoder.sa1.radius, seg.encoder.sa1.nsample)
        assert torch.equal(seg(pts, sa1_grouping=other)["center_offsets"], alone["center_offsets"])
        # ... and a wrong one that claims to serve would change the answer (the test can fail)
        wrong = BallGrouping(g.inds.flip(1), g.idx.flip(1), g.radius, g.nsample)
        assert not torch.equal(seg(pts, sa1_grouping=wrong)["center_offsets"], alone["center_offsets"])


def test_gate_is_sigmoid_conv_times_seed():
    m = tiny("full").eval()
    g = m.grouping
    pts, _ = scene(1, m.config.num_points)
    M = 10
    centers = pts[:, :M]
    rot = rotation_from_approach_torch(torch.tensor([[0.0, 0.0, 1.0]]).expand(1, M, 3))
    seed = torch.randn(1, g.out_channels, M)
    with torch.no_grad():
        with_seed = g(pts, centers, rot, seed)
        without = g(pts, centers, rot, torch.zeros_like(seed))
        want = torch.sigmoid(g.gate(seed)) * seed
    assert with_seed.shape == (1, g.out_channels, M, 4)
    assert torch.allclose(with_seed - without, want.unsqueeze(-1).expand_as(with_seed), atol=1e-5)
    g.infer_chunk = 3  # chunked inference path gives the same features
    with torch.no_grad():
        assert torch.allclose(g(pts, centers, rot, seed), with_seed, atol=1e-6)


def test_torch_rotation_twin_matches_numpy():
    rng = np.random.default_rng(0)
    a = np.concatenate([rng.normal(size=(20, 3)), [[0.0, 0.0, 1.0], [0.0, 0.0, -2.0]]])
    t = rng.random(len(a)) * np.pi
    got = rotation_from_approach_torch(torch.from_numpy(a), torch.from_numpy(t)).numpy()
    np.testing.assert_allclose(got, rotation_from_approach(a, t), atol=1e-12)


# ------------------------------------------------------------------ decode


def test_decode_valid_rotations_and_widths():
    m = tiny("full").eval()
    pts, _ = scene(2, m.config.num_points)
    with torch.no_grad():
        out = m(pts)
    out["grasp_width"] = out["grasp_width"] * 10.0  # push some widths out of range
    grasps = decode_predictions(out, graspable_only=False)
    assert len(grasps) == 2
    for b, g in enumerate(grasps):
        assert g.shape == (m.config.num_seeds, 17)
        validate_grasp_array(g)  # orthonormal, det +1, width in [0, 0.1]
        R = g[:, 4:13].reshape(-1, 3, 3)
        np.testing.assert_allclose(np.einsum("nji,njk->nik", R, R), np.broadcast_to(np.eye(3), R.shape), atol=1e-9)
        np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-9)
        assert (g[:, 1] >= 0).all() and (g[:, 1] <= MAX_WIDTH_M).all()
        assert set(np.round(g[:, 3], 6)) <= set(np.round(DEPTH_BINS_M, 6))
        assert np.all(np.diff(g[:, 0]) <= 1e-12)  # sorted by score
        # approach = -view of the top view
        views = generate_views()
        dots = R[:, :, 0] @ (-views.T)
        assert np.allclose(dots.max(1), 1.0, atol=1e-9)


def test_decode_filters_graspable_and_scores():
    m = tiny("baseline").eval()
    pts, _ = scene(1, m.config.num_points)
    with torch.no_grad():
        out = m(pts)
    M = m.config.num_seeds
    logits = torch.zeros(1, M, 2)
    logits[0, : M // 2, 1] = 5.0  # first half graspable
    out["graspable_logits"] = logits
    out["grasp_score"] = torch.full_like(out["grasp_score"], 1.0)
    out["grasp_tolerance"] = torch.full_like(out["grasp_tolerance"], 0.025)
    out["grasp_width"] = torch.full_like(out["grasp_width"], 0.05)
    g = decode_predictions(out)[0]
    assert len(g) == M // 2
    p = torch.softmax(torch.tensor([0.0, 5.0]), 0)[1].item()
    np.testing.assert_allclose(g[:, 0], p * 0.5, rtol=1e-5)
    np.testing.assert_allclose(g[:, 1], 0.05, rtol=1e-6)  # the prediction is the opening: no scale
    legacy = decode_predictions(out, width_scale=1.2)[0]  # checkpoints that regress contact widths
    np.testing.assert_allclose(legacy[:, 1], 0.06, rtol=1e-6)
    # fewer graspable seeds than min_seeds: topped up with the most probably graspable others
    logits2 = torch.zeros(1, M, 2)
    logits2[0, :, 1] = -5.0
    logits2[0, :3, 1] = 5.0
    logits2[0, 3:8, 1] = -0.5 + torch.arange(5.0) * 0.1  # below 0.5 probability, graded
    out["graspable_logits"] = logits2
    assert len(decode_predictions(out)[0]) == 3
    assert len(decode_predictions(out, min_seeds=6)[0]) == 6
    g6 = decode_predictions(out, min_seeds=6)[0]
    kept = {tuple(np.round(t, 9)) for t in g6[:, 13:16]}
    want = {tuple(np.round(t, 9)) for t in out["crop_xyz"][0, [0, 1, 2, 7, 6, 5]].double().numpy()}
    assert kept == want


def test_decode_reads_the_score_grid_and_per_depth_candidates():
    from sbgrasp.nn.decode import best_per_seed, decode_candidates

    m = tiny("baseline").eval()
    pts, _ = scene(1, m.config.num_points)
    with torch.no_grad():
        out = m(pts)
    M = m.config.num_seeds
    out["graspable_logits"] = torch.tensor([0.0, 5.0]).expand(1, M, 2).clone()
    out["grasp_tolerance"] = torch.full_like(out["grasp_tolerance"], 0.05)
    score = torch.zeros_like(out["grasp_score"])  # (1, M, D, A)
    score[..., 2, 7] = 2.0   # best cell: depth bin 2, angle 7
    score[..., 0, 3] = 1.0   # depth 0's best angle: 3
    out["grasp_score"] = score
    logits = torch.zeros_like(out["grasp_angle_logits"])
    logits[..., 5] = 9.0     # the angle head says 5 everywhere
    out["grasp_angle_logits"] = logits
    views = generate_views()
    g = decode_predictions(out, read="grid")[0]
    assert np.allclose(g[:, 3], 0.03)
    R = g[:, 4:13].reshape(-1, 3, 3)
    vi = out["top_view_inds"][0].numpy()
    order = np.argsort(-g[:, 0], kind="stable")
    from sbgrasp.grasp import rotation_from_approach
    # every row's rotation is the top view rotated by angle 7 (grid) ...
    expect = rotation_from_approach(-views[vi], np.full(M, 7 * np.pi / 12))
    trans = out["crop_xyz"][0].double().numpy()
    match = {tuple(np.round(t, 9)): i for i, t in enumerate(trans)}
    idx = np.array([match[tuple(np.round(t, 9))] for t in g[:, 13:16]])
    np.testing.assert_allclose(R, expect[idx], atol=1e-9)
    # ... and angle 5 when read from the angle head
    ga = decode_predictions(out, read="angle_head")[0]
    idx = np.array([match[tuple(np.round(t, 9))] for t in ga[:, 13:16]])
    np.testing.assert_allclose(ga[:, 4:13].reshape(-1, 3, 3), rotation_from_approach(-views[vi], np.full(M, 5 * np.pi / 12))[idx],
                               atol=1e-9)
    # per depth: D candidates per seed; the best per seed is the grid's choice
    cand, seeds = decode_candidates(out, per_depth=True)[0]
    assert len(cand) == 4 * M and np.array_equal(np.bincount(seeds), np.full(M, 4))
    best = best_per_seed(cand, seeds)
    assert len(best) == M and np.allclose(best[:, 3], 0.03)
    # dropping the depth-2 rows leaves depth 0 (score 1.0 beats the zeros of depths 1 and 3)
    keep = cand[:, 3] != 0.03
    best = best_per_seed(cand[keep], seeds[keep])
    assert len(best) == M and np.allclose(best[:, 3], 0.01)


# ------------------------------------------------------------------ losses and SBL


def test_sbl_weights_toy_histogram():
    edges = sbl_bin_edges()
    assert len(edges) == 33 and edges[0] == pytest.approx(0.003) and edges[-1] == pytest.approx(0.1)
    counts = np.zeros(32)
    counts[[0, 5, 31]] = [10, 100, 1000]
    w = sbl_weights_from_counts(counts)
    assert w[31] == pytest.approx(1.0) and w.min() == pytest.approx(1.0)
    assert w[5] == pytest.approx(1 - np.log(0.1)) and w[0] == pytest.approx(1 - np.log(0.01))
    assert w[1] == pytest.approx(w[0])  # empty bins get the largest weight
    h = sbl_histogram([0.0, 0.003, 0.0055, 0.05, 0.1, 0.2])
    assert h.sum() == 6 and h[0] == 3 and h[31] == 2
    assert int(sbl_bin_index(torch.tensor([0.0515], dtype=torch.float64))[0]) == int(sbl_bin_index(np.array([0.0515]))[0])


def _train_batch(variant="full", P=24, seed=0):
    m = tiny(variant).train()
    pts, inst = scene(1, m.config.num_points, seed=seed)
    lab = dummy_grasp_labels(pts, P, seed=seed)
    lab["objectness"] = (inst > 0).long()
    return m, pts, lab


def test_grasp_loss_finite_and_terms():
    m, pts, lab = _train_batch()
    out = m(pts, lab["grasp_points"], lab["grasp_points_valid"])
    w = sbl_weights_from_counts(np.arange(1, 33))
    loss, terms = grasp_loss(out, lab, sbl_weights=w)
    assert torch.isfinite(loss)
    for k in ("graspable", "view", "score", "angle", "width", "tolerance"):
        assert torch.isfinite(terms[k]) and float(terms[k]) >= 0, k
    expected = terms["graspable"] + terms["view"] + 0.2 * (terms["score"] + terms["angle"] + terms["width"]
                                                           + terms["tolerance"])
    assert float(loss.detach()) == pytest.approx(float(expected), rel=1e-5)
    loss.backward()
    assert all(torch.isfinite(p.grad).all() for p in m.parameters() if p.grad is not None)


def test_loss_zero_weight_behaviour():
    m, pts, lab = _train_batch()
    out = m(pts, lab["grasp_points"], lab["grasp_points_valid"])
    # SBL weights of zero silence the view and operation terms but not the graspable CE
    loss, terms = grasp_loss(out, lab, sbl_weights=np.zeros(32))
    assert float(terms["view"]) == 0 and float(terms["score"]) == 0 and float(terms["angle"]) == 0
    assert float(terms["graspable"]) > 0 and float(loss.detach()) == pytest.approx(float(terms["graspable"]))
    # no seed on an object: nothing is graspable, view / operation terms are 0 (not NaN)
    lab0 = dict(lab, objectness=torch.zeros_like(lab["objectness"]))
    loss, terms = grasp_loss(out, lab0)
    assert torch.isfinite(loss) and float(terms["view"]) == 0 and float(terms["op_samples"]) == 0
    assert float(terms["graspable_frac"]) == 0
    # all-zero score labels: negatives everywhere, still finite
    labz = dict(lab, grasp_scores=torch.zeros_like(lab["grasp_scores"]))
    loss, terms = grasp_loss(out, labz, sbl_weights=np.ones(32))
    assert torch.isfinite(loss) and float(terms["score"]) == 0
    # uniform weights of 1 equal no weighting
    l1, _ = grasp_loss(out, lab, sbl_weights=np.ones(32))
    l2, _ = grasp_loss(out, lab, sbl_weights=None)
    assert float(l1.detach()) == pytest.approx(float(l2.detach()), rel=1e-6)
    # SBL moves weight, it does not scale the loss: a constant weight of 3 changes nothing
    l3, t3 = grasp_loss(out, lab, sbl_weights=np.full(32, 3.0))
    assert float(l3.detach()) == pytest.approx(float(l2.detach()), rel=1e-5)


def test_dense_score_loss_teaches_bad_cells_low_and_the_angle_set_loss_accepts_any_tie():
    m, pts, lab = _train_batch()
    out = m(pts, lab["grasp_points"], lab["grasp_points_valid"])
    B, M, D, A = out["grasp_score"].shape
    # labels: every grasp point has one good grasp at every view: angle 2 and 8 tie, depth 1
    scores = torch.zeros_like(lab["grasp_scores"])
    scores[..., 2, 1] = 2.0
    scores[..., 8, 1] = 2.0
    lab = dict(lab, grasp_scores=scores, objectness=torch.ones_like(lab["objectness"]))
    fake = dict(out)
    # a prediction that is right on the good cells and high everywhere else
    high = torch.full((B, M, D, A), 2.0)
    fake["grasp_score"] = high
    _, dense = grasp_loss(fake, lab, score_loss="dense")
    _, masked = grasp_loss(fake, lab, score_loss="masked")
    assert float(masked["score"]) == pytest.approx(0.0, abs=1e-6)  # the masked loss never sees the bad cells
    assert float(dense["score"]) > 1.0
    exact = torch.zeros((B, M, D, A))
    exact[..., 1, 2] = 2.0
    exact[..., 1, 8] = 2.0
    fake["grasp_score"] = exact
    _, dense = grasp_loss(fake, lab, score_loss="dense")
    assert float(dense["score"]) == pytest.approx(0.0, abs=1e-6) and float(dense["grid_hit"]) == 1.0
    # angle logits that put all mass on angle 8 (the second of the tie): the set loss is ~0,
    # the argmax loss (target = first argmax, 2) is large
    logits = torch.full((B, M, D, A), -20.0)
    logits[..., 8] = 20.0
    fake["grasp_angle_logits"] = logits
    _, s_set = grasp_loss(fake, lab, angle_loss="set")
    _, s_arg = grasp_loss(fake, lab, angle_loss="argmax")
    assert float(s_set["angle"]) < 1e-6 and float(s_arg["angle"]) > 10 and float(s_set["angle_hit"]) == 1.0
    with pytest.raises(ValueError, match="score_loss"):
        grasp_loss(fake, lab, score_loss="nope")


def test_robust_graspable_label_counts_views():
    m, pts, lab = _train_batch()
    out = m(pts, lab["grasp_points"], lab["grasp_points_valid"])
    scores = torch.zeros_like(lab["grasp_scores"])
    scores[0, 0, :11, 0, 0] = 1.0  # grasp point 0: 11 good views -> graspable
    scores[0, 1, :10, 0, 0] = 1.0  # grasp point 1: 10 good views -> not
    lab = dict(lab, grasp_scores=scores, objectness=torch.ones_like(lab["objectness"]))
    _, terms = grasp_loss(out, lab)
    gi = out["seed_grasp_inds"]
    assert float(terms["graspable_frac"]) == pytest.approx(float((gi == 0).float().mean()))


def test_training_step_reduces_loss():
    m, pts, lab = _train_batch("full", P=16, seed=1)
    w = sbl_weights_from_counts(np.arange(1, 33))
    opt = torch.optim.Adam(m.parameters(), lr=3e-3)
    losses = []
    for _ in range(12):
        out = m(pts, lab["grasp_points"], lab["grasp_points_valid"])
        loss, _ = grasp_loss(out, lab, sbl_weights=w)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert np.mean(losses[-3:]) < 0.8 * np.mean(losses[:2]), losses


# ------------------------------------------------------------------ sampling


def test_mean_shift_recovers_clusters():
    g = torch.Generator().manual_seed(0)
    centres = torch.tensor([[0.0, 0.0, 0.6], [0.15, 0.0, 0.6], [0.0, 0.2, 0.6]])
    votes = torch.cat([c + 0.004 * torch.randn(n, 3, generator=g) for c, n in zip(centres, (200, 120, 40))]
                      + [torch.tensor([[0.5, 0.5, 0.5]] * 5)])  # a 5-point outlier cluster is dropped
    lab = mean_shift_cluster(votes)
    assert int(lab.max()) == 2
    assert (lab[-5:] == -1).all()
    for s, e in ((0, 200), (200, 320), (320, 360)):
        assert len(torch.unique(lab[s:e])) == 1 and int(lab[s]) >= 0
    assert lab[0] == 0 and lab[200] == 1 and lab[320] == 2  # renumbered by size
    # converged seeds stop early: the same labels as running every iteration (tol 0), also on
    # touching clusters far from the origin (the distances are taken on centred coordinates)
    near = torch.cat([c + 0.01 * torch.randn(800, 3, generator=g)
                      for c in torch.tensor([[3.0, 2.0, 1.0], [3.06, 2.0, 1.0], [3.0, 2.07, 1.0]])])
    for v in (votes, near):
        assert torch.equal(mean_shift_cluster(v), mean_shift_cluster(v, tol_m=0.0))
    assert int(mean_shift_cluster(near).max()) == 2


def test_object_balanced_sampling_quotas():
    pts, inst = scene(1, 1024)
    lab = inst[0] - 1  # -1 table, 0..2 objects
    idx = object_balanced_sample(pts[0], lab, 100)
    assert idx.shape == (100,)
    per = torch.bincount(lab[idx] + 1, minlength=4)
    assert per[0] == 0  # never on the background
    assert sorted(per[1:].tolist()) == [33, 33, 34]
    # a mask smaller than its share passes the shortfall on
    lab2 = lab.clone()
    small = torch.nonzero(lab2 == 2).squeeze(-1)
    lab2[small[10:]] = -1
    idx = object_balanced_sample(pts[0], lab2, 90)
    per = torch.bincount(lab2[idx] + 1, minlength=4)
    assert idx.shape == (90,) and per[3] == 10 and per[1:].sum() == 90
    assert object_balanced_sample(pts[0], torch.full_like(lab, -1), 10) is None


def test_predict_with_sampling_strategies():
    m = tiny("full").eval()
    pts, inst = scene(1, m.config.num_points)
    M = m.config.num_seeds
    plain = predict_with_sampling(m, pts, "plain")
    with torch.no_grad():
        ref = m(pts)
    assert torch.allclose(plain["grasp_score"], ref["grasp_score"], atol=1e-5)
    labels = [inst[0] - 1]
    obs = predict_with_sampling(m, pts, "obs", seg_labels=labels)
    assert int(obs["strategy_used"][0]) == 2 and obs["grasp_score"].shape == (1, M, 4, 12)
    assert bool((labels[0][obs["seed_inds"][0]] >= 0).all())
    fs = predict_with_sampling(m, pts, "fs", seg_labels=labels)
    assert int(fs["strategy_used"][0]) == 1 and bool((labels[0][fs["seed_inds"][0]] >= 0).all())
    # K = 0 falls back to plain seeds
    none = predict_with_sampling(m, pts, "obs", seg_labels=[torch.full_like(labels[0], -1)])
    assert int(none["strategy_used"][0]) == 0
    assert torch.equal(none["seed_inds"], plain["seed_inds"])
    # with a segmentation net (untrained): runs end to end
    seg = tiny("seg").eval()
    out = predict_with_sampling(m, pts, "obs", seg_model=seg)
    assert out["grasp_score"].shape == (1, M, 4, 12)
    with pytest.raises(ValueError):
        predict_with_sampling(m, pts, "obs")


# ------------------------------------------------------------------ collision


def _grasp_row(t, approach=(0.0, 0.0, 1.0), width=0.04, depth=0.02):
    row = np.zeros(17)
    row[0], row[1], row[2], row[3] = 1.0, width, 0.02, depth
    row[4:13] = rotation_from_approach(np.asarray(approach, dtype=float)).reshape(9)
    row[13:16] = t
    row[16] = -1
    return row


def _box_points(centre, half, step=0.003):
    axes = [np.arange(c - h, c + h + 1e-9, step) for c, h in zip(centre, half)]
    g = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    return g


def test_collision_detector_cases():
    # a 3 cm cube (top face at z = 0.585) on a table at z = 0.6 (camera looks along +z)
    cube = _box_points((0.0, 0.0, 0.6), (0.015, 0.015, 0.015))
    table = _box_points((0.0, 0.0, 0.62), (0.15, 0.15, 0.002), step=0.005)
    cloud = np.concatenate([cube, table])
    ok = _grasp_row((0.0, 0.0, 0.585), width=0.05, depth=0.02)  # fingers outside, cube between
    narrow = _grasp_row((0.0, 0.0, 0.585), width=0.02, depth=0.02)  # fingers inside the cube
    air = _grasp_row((0.1, -0.1, 0.5), width=0.05, depth=0.02)  # nothing between the fingers
    deep = _grasp_row((0.0, 0.0, 0.585), width=0.05, depth=0.04)  # fingertips into the table
    det = ModelFreeCollisionDetector(cloud, CollisionConfig())
    collide, empty = det.detect(np.stack([ok, narrow, air, deep]))
    assert collide.tolist() == [False, True, False, True]
    assert empty.tolist() == [False, False, True, False]
    kept = filter_collisions(np.stack([ok, narrow, air, deep]), cloud)
    np.testing.assert_allclose(kept, ok[None])
    vox = voxel_downsample(cloud, 0.01)
    assert len(vox) < len(cloud)
    assert filter_collisions(np.zeros((0, 17)), cloud).shape == (0, 17)


def test_fit_width_to_points_sets_the_opening_from_the_points_in_reach():
    cube = _box_points((0.0, 0.0, 0.6), (0.015, 0.015, 0.015))  # 3 cm cube, top face z = 0.585
    table = _box_points((0.0, 0.0, 0.62), (0.15, 0.15, 0.002), step=0.005)
    cloud = np.concatenate([cube, table])
    wide = _grasp_row((0.0, 0.0, 0.585), width=0.10, depth=0.02)
    tight = _grasp_row((0.0, 0.0, 0.585), width=0.02, depth=0.02)  # fingers would land on the cube
    air = _grasp_row((0.1, -0.1, 0.5), width=0.08, depth=0.02)
    rows = np.stack([wide, tight, air])
    out = fit_width_to_points(rows, cube, clearance_m=0.005)
    y_axis = wide[4:13].reshape(3, 3)[:, 1]
    span = np.abs(cube @ y_axis).max()  # the cube's half-extent along the jaws' closing axis
    assert out[0, 1] == pytest.approx(2 * span + 0.01, abs=0.003)
    assert out[1, 1] == pytest.approx(out[0, 1], abs=1e-6)  # narrowed and widened to the same opening
    assert out[2, 1] == air[1]  # nothing in reach: unchanged
    np.testing.assert_array_equal(np.delete(out, 1, axis=1), np.delete(rows, 1, axis=1))
    collide, empty = ModelFreeCollisionDetector(cloud, CollisionConfig()).detect(out[:2])
    assert not collide.any() and not empty.any()
    # off centre by 1 cm along the closing axis: in place the opening covers the far side of the
    # cube; centred, the grasp point moves back onto the cube's middle and the opening is tight
    off = _grasp_row(tuple(np.array([0.0, 0.0, 0.585]) + 0.01 * y_axis), width=0.10, depth=0.02)
    assert fit_width_to_points(off[None], cube)[0, 1] > out[0, 1] + 0.015
    c = fit_width_to_points(off[None], cube, center=True)[0]
    assert c[1] < out[0, 1] + 0.004
    assert abs((c[13:16] - np.array([0.0, 0.0, 0.585])) @ y_axis) < 0.003
    assert fit_width_to_points(np.zeros((0, 17)), cube).shape == (0, 17)


# ------------------------------------------------------------------ checkpoints


def test_checkpoint_round_trip(tmp_path):
    m = tiny("full").eval()
    pts, _ = scene(1, m.config.num_points)
    path = save_checkpoint(tmp_path / "full.pt", m, dataset_manifest_hash="abc123",
                           extra={"final_loss": np.float32(1.5), "epochs": 3})
    m2, meta = load_checkpoint(path, variant="full", preset="tiny")
    assert isinstance(m2, GraspNetModel) and m2.config == m.config
    assert meta["dataset_manifest_hash"] == "abc123" and meta["extra"]["final_loss"] == 1.5
    assert meta["sbgrasp_version"] and meta["preset"] == "tiny"
    with torch.no_grad():
        a, b = m(pts), m2(pts)
    assert torch.equal(a["grasp_score"], b["grasp_score"])
    assert count_parameters(m2) == count_parameters(m)
    seg = tiny("seg")
    s_path = save_checkpoint(tmp_path / "seg.pt", seg)
    assert isinstance(load_checkpoint(s_path, variant="seg")[0], SegNet)


def test_checkpoint_errors(tmp_path):
    m = tiny("full")
    path = save_checkpoint(tmp_path / "full.pt", m)
    with pytest.raises(CheckpointError, match="expected 'baseline'"):
        load_checkpoint(path, variant="baseline")
    with pytest.raises(CheckpointError, match="preset"):
        load_checkpoint(path, preset="cpu")
    # truncated / garbage file
    bad = tmp_path / "bad.pt"
    bad.write_bytes(path.read_bytes()[:200])
    with pytest.raises(CheckpointError):
        load_checkpoint(bad)
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint at all")
    with pytest.raises(CheckpointError):
        load_checkpoint(tmp_path / "junk.pt")
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "missing.pt")
    # a torch file that is not ours
    torch.save({"weights": torch.zeros(3)}, tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match="not an sbgrasp checkpoint"):
        load_checkpoint(tmp_path / "other.pt")
    # missing keys
    ck = torch.load(path, weights_only=True)
    ck["state_dict"].pop(next(iter(ck["state_dict"])))
    torch.save(ck, tmp_path / "missing_keys.pt")
    with pytest.raises(CheckpointError, match="missing"):
        load_checkpoint(tmp_path / "missing_keys.pt")
    # weights of another variant under this config
    ck = torch.load(path, weights_only=True)
    ck["state_dict"] = tiny("baseline").state_dict()
    torch.save(ck, tmp_path / "mismatch.pt")
    with pytest.raises(CheckpointError):
        load_checkpoint(tmp_path / "mismatch.pt")
    # an arbitrary pickled object is refused by weights_only
    torch.save({"format": "sbgrasp-checkpoint", "obj": _Evil()}, tmp_path / "evil.pt")
    with pytest.raises(CheckpointError):
        load_checkpoint(tmp_path / "evil.pt")
    assert issubclass(CheckpointError, ValueError)


class _Evil:
    pass


def test_graspable_only_and_fused_inference_match():
    from sbgrasp.nn.models import fuse_for_inference

    m = tiny("full").eval()
    # make BN statistics non-trivial so that folding is actually tested
    pts, _ = scene(2, m.config.num_points)
    m.train()
    with torch.no_grad():
        m(pts)
    m.eval()
    with torch.no_grad():
        ref = m(pts)
        diff = ref["graspable_logits"][..., 1] - ref["graspable_logits"][..., 0]
        m.approach.net[-1].bias[1] -= diff.median()  # about half the seeds graspable
        ref = m(pts)
        part = m(pts, graspable_only=True)
        fused = fuse_for_inference(m)(pts)
    keep = ref["graspable_logits"].argmax(-1) == 1
    assert 0 < int(keep.sum()) < keep.numel()
    for k in ("grasp_score", "grasp_width", "grasp_tolerance", "grasp_angle_logits"):
        assert torch.allclose(part[k][keep], ref[k][keep], atol=1e-5), k
        assert bool((part[k][~keep] == 0).all())
        assert torch.allclose(fused[k], ref[k], atol=1e-4, rtol=1e-4), k
    for a, b in zip(decode_predictions(ref), decode_predictions(part)):
        np.testing.assert_allclose(a, b, atol=1e-5)
    with pytest.raises(ValueError):
        m.train()
        m(pts, graspable_only=True)

"""Trainer: loss goes down, checkpoints every epoch, resume, corrupt / mismatched checkpoints, CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch


@pytest.fixture(scope="session")
def tiny_data(tmp_path_factory):
    """The ``tiny`` dataset preset on the primitive library (shared with test_dataset.py's fixture path)."""
    from sbgrasp.data.primitives import build_tiny_dataset

    return build_tiny_dataset(tmp_path_factory.getbasetemp() / "sbgrasp_tiny")


def _tc(data, out, **kw):
    from sbgrasp.training.trainer import TrainConfig

    base = dict(model="baseline", preset="tiny", data=str(data), out=str(out), epochs=2, progress=False,
                batch_size=1, max_frames=2, seed=0)
    base.update(kw)
    return TrainConfig(**base)


def test_bn_momentum_schedule():
    from sbgrasp.training.trainer import bn_momentum

    assert [bn_momentum(e) for e in range(6)] == [0.5, 0.5, 0.25, 0.25, 0.125, 0.125]
    assert bn_momentum(100) == 0.001


def test_short_training_lowers_the_loss_and_writes_checkpoints(tiny_data, tmp_path):
    from sbgrasp.nn.checkpoint import load_checkpoint
    from sbgrasp.training.trainer import train

    out = tmp_path / "run"
    s = train(_tc(tiny_data, out, epochs=16, max_frames=1, augment=False, lr=3e-3))  # overfit one frame
    assert (out / "last.pt").is_file() and (out / "final.pt").is_file()
    first, last = s["first_epoch_losses"]["loss"], s["final_losses"]["loss"]
    assert last < first, (first, last)
    lines = [json.loads(x) for x in (out / "losses.jsonl").read_text().splitlines()]
    assert sum(r["kind"] == "iter" for r in lines) == 16 and sum(r["kind"] == "epoch" for r in lines) == 16
    model, meta = load_checkpoint(out / "final.pt", variant="baseline", preset="tiny")
    assert meta["dataset_manifest_hash"] and meta["dataset_manifest_hash"] == s["dataset_manifest_hash"]
    assert meta["extra"]["epoch"] == 15 and meta["extra"]["train"]["epochs"] == 16
    assert meta["sbgrasp_version"]
    _, lm = load_checkpoint(out / "last.pt")
    assert "optimizer" in lm and "scheduler" in lm
    summary = json.loads((out / "final.json").read_text())
    assert summary["preset"] == "tiny" and summary["epochs"] == 16 and summary["wall_time_s"] > 0


@pytest.mark.parametrize("model", ["full", "seg"])
def test_resume_continues_from_the_saved_epoch_and_matches_an_uninterrupted_run(tiny_data, tmp_path, model):
    from sbgrasp.nn.checkpoint import load_checkpoint
    from sbgrasp.training.trainer import train

    ref = train(_tc(tiny_data, tmp_path / "ref", model=model, epochs=3))
    part = train(_tc(tiny_data, tmp_path / "res", model=model, epochs=3, stop_after=1))
    assert part == {"interrupted": True, "epoch": 0}
    _, meta = load_checkpoint(tmp_path / "res" / "last.pt")
    assert meta["extra"]["epoch"] == 0
    log = tmp_path / "res" / "losses.jsonl"
    with open(log, "a") as f:  # as if killed in the middle of epoch 1: its rows are run again
        f.write(json.dumps({"kind": "iter", "epoch": 1, "iter": 0, "step": 10**6, "loss": 9.0}) + "\n" + '{"kind": "it')
    res = train(_tc(tiny_data, tmp_path / "res", model=model, epochs=3), resume=True)
    hist = load_checkpoint(tmp_path / "res" / "final.pt")[1]["extra"]["history"]
    assert [h["epoch"] for h in hist] == [0, 1, 2] and res["epochs"] == 3
    lines = [json.loads(x) for x in (tmp_path / "res" / "losses.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in lines if r["kind"] == "epoch"] == [0, 1, 2]
    steps = [r["step"] for r in lines if r["kind"] == "iter"]
    assert len(steps) == len(set(steps)) and 10**6 not in steps  # the killed epoch's rows are gone
    a = load_checkpoint(tmp_path / "ref" / "final.pt")[0].state_dict()
    b = load_checkpoint(tmp_path / "res" / "final.pt")[0].state_dict()
    for k in a:
        assert torch.allclose(a[k].float(), b[k].float(), atol=1e-5), k
    assert res["final_losses"]["loss"] == pytest.approx(ref["final_losses"]["loss"], rel=1e-4)


def test_corrupt_or_mismatched_checkpoint_gives_a_clear_error(tiny_data, tmp_path):
    from sbgrasp.nn.checkpoint import CheckpointError
    from sbgrasp.training.trainer import train

    out = tmp_path / "run"
    train(_tc(tiny_data, out, epochs=2, stop_after=1))
    # mismatched: a seg run resumed over a baseline checkpoint
    with pytest.raises(CheckpointError, match="baseline"):
        train(_tc(tiny_data, out, model="seg", epochs=2), resume=True)
    # mismatched schedule
    with pytest.raises(CheckpointError, match="epochs"):
        train(_tc(tiny_data, out, epochs=5), resume=True)
    # corrupt file
    raw = (out / "last.pt").read_bytes()
    (out / "last.pt").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(CheckpointError, match="cannot read checkpoint"):
        train(_tc(tiny_data, out, epochs=2), resume=True)


def test_cli_train_and_corrupt_resume(tiny_data, tmp_path, capsys):
    from sbgrasp.cli import main

    out = tmp_path / "cli"
    rc = main(["train", "--model", "full", "--preset", "tiny", "--data", str(tiny_data), "--out", str(out),
               "--epochs", "1", "--max-frames", "1", "--no-progress"])
    assert rc == 0 and (out / "final.pt").is_file()
    (out / "last.pt").write_bytes(b"not a checkpoint")
    rc = main(["train", "--model", "full", "--preset", "tiny", "--data", str(tiny_data), "--out", str(out),
               "--epochs", "1", "--max-frames", "1", "--no-progress", "--resume"])
    assert rc == 2
    assert "cannot read checkpoint" in capsys.readouterr().err


def test_batch_to_labels_pads_and_scores():
    import numpy as np

    from sbgrasp.training.trainer import batch_to_labels

    V, A, D = 300, 12, 4
    mu = np.zeros((3, V, A, D), np.float32)
    mu[0, 0, 0, 0] = 0.2
    mu[1, 0, 0, 0] = 0.4
    batch = {
        "point_clouds": torch.zeros(2, 16, 3), "objectness_label": torch.zeros(2, 16, dtype=torch.long),
        "cloud_labels": torch.zeros(2, 16, dtype=torch.long),
        "grasp_points": [[torch.zeros(3, 3)], []], "grasp_mu": [[torch.from_numpy(mu)], []],
        "grasp_widths": [[torch.full((3, V, A, D), 0.05)], []], "grasp_tolerance": [[torch.zeros(3, V, A, D)], []],
    }
    pts, lab = batch_to_labels(batch)
    assert lab["grasp_points"].shape == (2, 3, 3)
    assert lab["grasp_points_valid"].tolist() == [[True] * 3, [False] * 3]
    assert lab["grasp_scores"][0, 0, 0, 0, 0] == pytest.approx(float(np.log(0.4 / 0.2)))
    assert lab["grasp_scores"][0, 1, 0, 0, 0] == 0.0 and lab["grasp_scores"][0, 2].abs().sum() == 0


def test_compact_labels_give_the_same_loss_as_float_labels(tiny_data):
    """The trainer's compact batches (uint8 codes, float16 widths) are the float labels, losslessly
    up to float16 rounding of widths / tolerances."""
    from sbgrasp.data.dataset import GraspDataset, SampleConfig, collate_fn
    from sbgrasp.nn.losses import grasp_loss, sbl_weights_from_counts
    from sbgrasp.nn.models import build_model, make_config
    from sbgrasp.training.trainer import batch_to_labels

    cfg = make_config("full", "tiny")
    torch.manual_seed(0)
    model = build_model(cfg).eval()
    sbl = sbl_weights_from_counts(np.arange(1, 33))
    out = {}
    for compact in (False, True):
        ds = GraspDataset(tiny_data, "train", SampleConfig(num_points=cfg.num_points, seed=3, compact_labels=compact))
        pts, lab = batch_to_labels(collate_fn([ds[0], ds[1]]))
        assert ("grasp_score_codes" in lab) == compact
        with torch.no_grad():
            pred = model(pts, lab["grasp_points"], lab["grasp_points_valid"])
            out[compact] = grasp_loss(pred, lab, sbl_weights=sbl)[1]
    assert float(out[False]["op_samples"]) > 0
    for k in ("loss", "graspable", "view", "score", "angle", "width", "tolerance", "op_samples"):
        assert float(out[True][k]) == pytest.approx(float(out[False][k]), rel=2e-3, abs=1e-5), k


def test_model_overfits_two_frames(tiny_data):
    """A model that cannot fit two frames it sees 300 times has a defect (labels, frames, loss),
    not a schedule problem: after overfitting, eval-mode decoding must pick labelled grasps."""
    from sbgrasp.training.overfit import overfit

    r = overfit(str(tiny_data), "baseline", "tiny", frames=2, iters=300, lr=3e-3, seed=1, log_every=1000)
    before, after = r["before"], r["after"]
    assert after["graspable_acc"] > 0.95, after
    assert after["view_hit"] >= 0.9, after   # the top view of (almost) every positive seed is valid
    # the decoded (depth, angle) cell is a labelled grasp far more often than by chance
    assert after["grid_hit"] >= max(0.5, before["grid_hit"] + 0.2), (before, after)
    assert r["curve"][-1]["grid_hit"] >= 0.6, r["curve"][-1]
    assert after["loss"] < 0.5 * before["loss"], (before, after)


def test_seg_net_overfits_two_frames(tiny_data):
    """The seg net fits two frames it sees 300 times: foreground nearly perfect, centre votes
    within a centimetre (they start at decimetres)."""
    from sbgrasp.training.overfit import overfit_seg

    r = overfit_seg(str(tiny_data), "tiny", frames=2, iters=300, lr=3e-3, seed=1, log_every=1000)
    before, after = r["before"], r["after"]
    assert after["fg_acc"] > 0.97, after
    assert after["vote_err_median_m"] < 0.01, after
    assert after["vote_err_median_m"] < 0.25 * before["vote_err_median_m"], (before, after)


def test_loader_workers_give_the_same_training(tiny_data, tmp_path):
    """Samples depend only on (seed, epoch, index): worker processes change nothing but speed."""
    from sbgrasp.training.trainer import train

    runs = {}
    for w in (0, 1):
        out = tmp_path / f"w{w}"
        train(_tc(tiny_data, out, epochs=2, workers=w))
        runs[w] = [json.loads(x)["loss"] for x in (out / "losses.jsonl").read_text().splitlines()
                   if json.loads(x)["kind"] == "iter"]
    assert len(runs[0]) == 4 and runs[0] == pytest.approx(runs[1], rel=1e-5)


def test_single_object_crops_cut_the_sample_to_one_object(tiny_data):
    from sbgrasp.data.dataset import GraspDataset, SampleConfig

    with pytest.raises(ValueError, match="single_object_crop_p"):
        SampleConfig(single_object_crop_p=1.5)
    base = dict(num_points=2000, augment=False, seed=0)
    pile = GraspDataset(tiny_data, "train", SampleConfig(**base))
    single = GraspDataset(tiny_data, "train", SampleConfig(**base, single_object_crop_p=1.0))
    again = GraspDataset(tiny_data, "train", SampleConfig(**base, single_object_crop_p=1.0))
    narrower = 0
    for i in range(min(4, len(pile))):
        a, b = pile[i], single[i]
        np.testing.assert_array_equal(b["point_clouds"], again[i]["point_clouds"])  # deterministic
        objects_a = set(np.unique(a["cloud_labels"])) - {0}
        objects_b = set(np.unique(b["cloud_labels"])) - {0}
        assert objects_b <= objects_a
        ext_a = np.ptp(a["point_clouds"][:, :2], axis=0).prod()
        ext_b = np.ptp(b["point_clouds"][:, :2], axis=0).prod()
        assert ext_b <= ext_a + 1e-9
        narrower += (len(objects_b) < len(objects_a)) or (ext_b < 0.9 * ext_a)
    assert narrower > 0  # some pile holds more than one object, and its crop shrank to one


def test_init_starts_from_given_weights_and_checks_their_config(tiny_data, tmp_path):
    from sbgrasp.nn.checkpoint import CheckpointError, load_checkpoint
    from sbgrasp.training.trainer import train

    first = tmp_path / "first"
    train(_tc(tiny_data, first, epochs=1, max_frames=1, augment=False))
    w0, _ = load_checkpoint(first / "final.pt", variant="baseline", preset="tiny")
    tuned = tmp_path / "tuned"
    s = train(_tc(tiny_data, tuned, epochs=1, max_frames=1, augment=False, lr=1e-9, init=str(first / "final.pt"),
                  single_object_crop_p=0.5))
    w1, meta = load_checkpoint(tuned / "final.pt", variant="baseline", preset="tiny")
    for (k, a), b in zip(w0.state_dict().items(), w1.state_dict().values()):
        if a.dtype.is_floating_point and "running" not in k and "num_batches" not in k:
            assert torch.allclose(a, b, atol=1e-5), k  # a ~zero learning rate keeps the initial weights
    assert meta["extra"]["train"]["init"] == str(first / "final.pt")
    assert meta["extra"]["sample"]["single_object_crop_p"] == 0.5 and s["epochs"] == 1
    fresh = tmp_path / "fresh"
    train(_tc(tiny_data, fresh, epochs=1, max_frames=1, augment=False, lr=1e-9))
    w2, _ = load_checkpoint(fresh / "final.pt", variant="baseline", preset="tiny")
    assert any(not torch.allclose(a, b) for a, b in zip(w1.state_dict().values(), w2.state_dict().values())
               if a.dtype.is_floating_point)  # a random init is another model
    with pytest.raises(CheckpointError, match="expected 'full'"):
        train(_tc(tiny_data, tmp_path / "other", model="full", epochs=1, max_frames=1, init=str(first / "final.pt")))
    full = tmp_path / "full"
    train(_tc(tiny_data, full, model="full", epochs=1, max_frames=1))
    with pytest.raises(CheckpointError, match="--init"):  # the same variant, another config (no MsCG)
        train(_tc(tiny_data, tmp_path / "nomscg", model="full", mscg=False, epochs=1, max_frames=1,
                  init=str(full / "final.pt")))


def test_init_of_a_seg_net_from_a_checkpoint_older_than_the_grasp_loss_switches(tiny_data, tmp_path):
    """The shipped seg net predates score_loss / angle_loss / width_target (grasp-head switches it
    has no heads for): it initialises a seg run, whose checkpoints then carry the run's config;
    a grasp model without them still refuses."""
    from sbgrasp.nn.checkpoint import CheckpointError, load_checkpoint
    from sbgrasp.training.trainer import GRASP_LOSS_FIELDS, train

    def strip(src, dst):
        ck = torch.load(src, map_location="cpu", weights_only=False)
        for f in GRASP_LOSS_FIELDS:
            ck["config"].pop(f)
        torch.save(ck, dst)
        return str(dst)

    seg = tmp_path / "seg"
    train(_tc(tiny_data, seg, model="seg", epochs=1, max_frames=1, augment=False))
    old = strip(seg / "final.pt", tmp_path / "old_seg.pt")
    assert load_checkpoint(old, variant="seg", preset="tiny")[0].config.score_loss != "dense"  # the legacy value
    train(_tc(tiny_data, tmp_path / "tuned", model="seg", epochs=1, max_frames=1, augment=False, init=old))
    cfg = load_checkpoint(tmp_path / "tuned" / "final.pt", variant="seg", preset="tiny")[0].config
    assert cfg.score_loss == "dense" and cfg.width_target == "opening"
    base = tmp_path / "base"
    train(_tc(tiny_data, base, epochs=1, max_frames=1, augment=False))
    with pytest.raises(CheckpointError, match="--init"):
        train(_tc(tiny_data, tmp_path / "b2", epochs=1, max_frames=1,
                  init=strip(base / "final.pt", tmp_path / "old_base.pt")))


def test_cli_train_checks_init_and_single_object_crops(tiny_data, tmp_path, capsys):
    from sbgrasp.cli import main

    args = ["train", "--model", "baseline", "--preset", "tiny", "--data", str(tiny_data), "--epochs", "1",
            "--max-frames", "1", "--no-progress"]
    assert main(args + ["--out", str(tmp_path / "a"), "--init", str(tmp_path / "nope.pt")]) == 2
    assert "no such checkpoint" in capsys.readouterr().err
    assert main(args + ["--out", str(tmp_path / "b"), "--single-object-crops", "2"]) == 2
    assert "--single-object-crops" in capsys.readouterr().err
    assert main(args + ["--out", str(tmp_path / "c"), "--single-object-crops", "0.5"]) == 0


def test_resume_ignores_init(tiny_data, tmp_path):
    from sbgrasp.training.trainer import train

    out = tmp_path / "run"
    train(_tc(tiny_data, out, epochs=2, stop_after=1))
    s = train(_tc(tiny_data, out, epochs=2, init=str(tmp_path / "missing.pt")), resume=True)  # never read
    assert s["epochs"] == 2 and (out / "final.pt").is_file()


def test_export_keeps_the_lineage_of_fine_tuned_weights(tiny_data, tmp_path):
    from sbgrasp.nn.checkpoint import load_checkpoint
    from sbgrasp.training.export import export
    from sbgrasp.training.trainer import train

    weights = tmp_path / "weights"
    first = tmp_path / "first"
    train(_tc(tiny_data, first, epochs=1, max_frames=1, augment=False))
    shipped = export(first, "baseline", weights_dir=weights)  # a run folder: final.pt + final.json
    base_rec = json.loads((weights / "baseline_tiny.json").read_text())
    assert base_rec["epochs"] == 1 and "init_from" not in base_rec
    tuned = tmp_path / "tuned"
    train(_tc(tiny_data, tuned, epochs=2, max_frames=1, augment=False, lr=1e-4, seed=3, init=str(shipped)))
    copy = tmp_path / "committed_copy.pt"  # a checkpoint file alone, as committed under checkpoints/
    copy.write_bytes((tuned / "final.pt").read_bytes())
    export(copy, "baseline", weights_dir=weights)  # replaces the weights it was tuned from
    rec = json.loads((weights / "baseline_tiny.json").read_text())
    assert rec["epochs"] == 2 and rec["train"]["seed"] == 3 and rec["train"]["init"] == str(shipped)
    assert rec["init_from"]["epochs"] == 1 and rec["init_from"]["train"]["seed"] == 0  # the replaced stage
    assert rec["final_losses"]["loss"] > 0 and len(rec["epoch_times_s"]) == 2
    m1, _ = load_checkpoint(weights / "baseline_tiny.pt")
    m2, _ = load_checkpoint(tuned / "final.pt")
    assert all(torch.equal(a, b) for a, b in zip(m1.state_dict().values(), m2.state_dict().values()))
    with pytest.raises(FileNotFoundError, match="neither"):
        export(tmp_path / "nope", "baseline", weights_dir=weights)


def test_export_records_repository_paths_relative_to_the_root():
    from sbgrasp.training.export import REPO_ROOT, _portable

    rec = {"dataset": str(REPO_ROOT / "runs" / "large"), "train": {"out": "/elsewhere/run", "lr": 3e-4},
           "list": [str(REPO_ROOT / "checkpoints" / "x.pt"), "runs/default"]}
    assert _portable(rec) == {"dataset": "runs/large", "train": {"out": "/elsewhere/run", "lr": 3e-4},
                              "list": ["checkpoints/x.pt", "runs/default"]}

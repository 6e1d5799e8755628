"""Training loop for ``baseline`` / ``full`` grasp models and the ``seg`` net (``sbgrasp train``).

- Adam (lr 1e-3), OneCycle schedule stepped per iteration, BatchNorm momentum
  ``max(0.5 * 0.5 ** (epoch // 2), 0.001)`` set at the start of every epoch (method.md).
- Data: :class:`sbgrasp.data.GraspDataset` on the training split with the model's
  ``num_points`` and its ``ncm`` switch (Noisy-clean Mix for ``full``); the SBL weights come
  from the dataset's ``sbl_histogram.json`` (counted on first use if missing).
- Every epoch writes ``OUT/last.pt`` atomically (model + optimizer + scheduler + epoch), so
  ``--resume`` continues after the last finished epoch (``keep_epochs``: also
  ``OUT/epoch_NNN.pt``, the model after epoch NNN, for validation curves); the final model (no optimizer) goes
  to ``OUT/final.pt`` with ``OUT/final.json`` (training config, preset, dataset manifest
  hash, epochs, final losses, wall time).
- ``OUT/losses.jsonl``: one JSON line per iteration (``"kind": "iter"``) and per epoch
  (``"kind": "epoch"``: mean losses, epoch wall time, total wall time).
- Seeds: ``torch.manual_seed(seed * 1000 + epoch)`` at every epoch and the dataset's
  ``(seed, epoch, index)`` draws, so a resumed run sees the same data as an uninterrupted one.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import random
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from sbgrasp.nn.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from sbgrasp.nn.models import build_model, make_config, set_bn_momentum

LAST = "last.pt"


FINAL = "final.pt"
LOG = "losses.jsonl"


@dataclass
class TrainConfig:
    """Everything of a training run besides the model config (saved in every checkpoint)."""

    model: str = "full"           # baseline | full | seg
    preset: str = "cpu"           # cpu | paper | tiny
    data: str = ""
    out: str = ""
    epochs: int = 18
    batch_size: int = 2
    lr: float = 1e-3
    weight_decay: float = 0.0
    seed: int = 0
    mscg: bool = True             # full only: False = single-radius crop, no gate
    sbl: bool = True              # full only
    ncm: bool = True              # full only
    grasp_points_per_object: int = 64
    augment: bool = True          # flip / rotation augmentation of the samples
    max_frames: int | None = None  # use only the first frames of the split (quick runs)
    threads: int = 1
    workers: int = 0              # DataLoader worker processes building samples (0 = in the training process)
    device: str = "cpu"           # torch device of the model and the batches ("cuda" on a GPU machine)
    progress: bool = True
    stop_after: int | None = None  # stop this invocation after that many epochs (tests: a simulated interruption)
    keep_epochs: bool = False     # also keep every epoch's model as OUT/epoch_NNN.pt (validation curves)
    overrides: dict = field(default_factory=dict)  # extra ModelConfig overrides
    single_object_crop_p: float = 0.0  # share of samples cropped to one object (SampleConfig)
    init: str | None = None       # start from these weights (a checkpoint of the same model config), not at random

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def bn_momentum(epoch: int, init: float = 0.5, decay: float = 0.5, step: int = 2, floor: float = 0.001) -> float:
    """BatchNorm momentum of ``epoch`` (0-based): ``max(init * decay ** (epoch // step), floor)``."""
    return max(init * decay ** (epoch // step), floor)


#: grasp-loss switches: a segmentation net neither has the heads they train nor depends on them
GRASP_LOSS_FIELDS = ("score_loss", "angle_loss", "width_target")


def _init_config(init, run):
    """The ``--init`` checkpoint's config as this run sees it: for a segmentation net the grasp-loss
    switches (absent from checkpoints older than them) are the run's."""
    if run.variant == "seg":
        return init.replace(**{f: getattr(run, f) for f in GRASP_LOSS_FIELDS})
    return init


def model_config_for(tc: TrainConfig):
    """The ``ModelConfig`` of a training run (variant, preset, ablation switches)."""
    ov = dict(tc.overrides)
    if tc.model == "full":
        if not tc.mscg:
            ov.update(crop_radii_m=(0.05,), seed_gate=False)
        if not tc.sbl:
            ov["sbl"] = False
        if not tc.ncm:
            ov["ncm"] = False
    return make_config(tc.model, tc.preset, **ov)


def manifest_hash(data_dir) -> str:
    """The dataset's config hash from its ``manifest.json`` ("" if it has none)."""
    p = Path(data_dir) / "manifest.json"
    if not p.is_file():
        return ""
    try:
        return str(json.loads(p.read_text()).get("config_hash", ""))
    except (OSError, ValueError):
        return ""


def _sbl_weights(data_dir) -> torch.Tensor:
    from sbgrasp.data.histogram import HISTOGRAM_FILE, compute_histogram, load_histogram, save_histogram

    p = Path(data_dir) / HISTOGRAM_FILE
    if p.is_file():
        hist = load_histogram(p)
    else:
        hist = compute_histogram(data_dir, split="train", progress=False)
        save_histogram(hist, p)
    return torch.tensor(hist["weights"], dtype=torch.float32)


def batch_to_labels(batch: dict) -> tuple[torch.Tensor, dict]:
    """A ``collate_fn`` batch -> ``(points (B, N, 3), labels)`` in the ``sbgrasp.nn.losses`` interface.

    Per frame, the grasp points of all objects are concatenated and padded to the batch's
    largest count (``grasp_points_valid`` False on padding); score labels are
    ``ln(u_max / mu)`` with ``u_max`` the largest mu of the batch. A compact batch
    (``grasp_mu_code``, ``SampleConfig.compact_labels``) stays compact: uint8
    ``grasp_score_codes`` with the lookup table ``score_lut`` (code -> score), float16
    widths / tolerances, and the per-point ``view_scores`` / ``best_widths`` precomputed,
    so the loss decodes only what it gathers. Both forms give the same loss.
    """
    from sbgrasp.data.dataset import mu_to_score

    compact = "grasp_mu_code" in batch
    mu_key = "grasp_mu_code" if compact else "grasp_mu"
    pts = batch["point_clouds"].float()
    B = pts.shape[0]
    per = []
    for b in range(B):
        gp = batch["grasp_points"][b]
        if len(gp):
            per.append(tuple(torch.cat(batch[k][b]) for k in ("grasp_points", mu_key, "grasp_widths",
                                                                 "grasp_tolerance")))
        else:
            per.append(None)
    shape = next((p[1].shape[1:] for p in per if p is not None), (300, 12, 4))
    P = max(1, max((len(p[0]) for p in per if p is not None), default=1))
    fdt = torch.float16 if compact else torch.float32
    gpts = torch.zeros(B, P, 3)
    mu = torch.zeros(B, P, *shape, dtype=torch.uint8 if compact else torch.float32)
    wid = torch.zeros(B, P, *shape, dtype=fdt)
    tol = torch.zeros(B, P, *shape, dtype=fdt)
    valid = torch.zeros(B, P, dtype=torch.bool)
    for b, p in enumerate(per):
        if p is None or len(p[0]) == 0:
            continue
        n = len(p[0])
        gpts[b, :n], mu[b, :n], wid[b, :n], tol[b, :n] = p
        valid[b, :n] = True
    labels = {
        "objectness": batch["objectness_label"].long(),
        "instance": batch["cloud_labels"].long(),
        "grasp_points": gpts, "grasp_points_valid": valid,
        "grasp_widths": wid, "grasp_tolerance": tol,
    }
    if not compact:
        umax = mu.max() if bool((mu > 0).any()) else torch.tensor(1.0)
        labels["grasp_scores"] = mu_to_score(mu, umax)
        return pts, labels
    grid = torch.tensor([0.0, *next((g for g in batch["mu_grid"] if g), (1.0,))], dtype=torch.float64)
    top = int(mu.max())
    umax = grid[top] if top > 0 else torch.tensor(1.0, dtype=torch.float64)
    lut = torch.zeros(len(grid), dtype=torch.float64)
    lut[1:] = torch.log(umax / grid[1:])
    # view label = best score over (A, D) = the score of the smallest positive code
    key = torch.where(mu > 0, mu, torch.tensor(255, dtype=torch.uint8))
    best_code = key.amin(dim=(-2, -1))  # (B, P, V)
    lut256 = torch.zeros(256, dtype=torch.float32)
    lut256[: len(lut)] = lut.float()
    flat = key.reshape(B, P, -1)
    j = flat.argmin(-1)  # first smallest positive code = the float path's first best score
    bw = torch.gather(wid.reshape(B, P, -1), -1, j.unsqueeze(-1)).squeeze(-1).float()
    labels.update({"grasp_score_codes": mu, "score_lut": lut256, "view_scores": lut256[best_code.long()],
                   "best_widths": bw, "best_positive": torch.gather(flat, -1, j.unsqueeze(-1)).squeeze(-1) < 255})
    return pts, labels


class Trainer:
    """One training run; ``run()`` trains (resuming when asked) and returns the final summary."""

    def __init__(self, tc: TrainConfig, resume: bool = False):
        self.tc = tc
        self.resume = resume
        self.out = Path(tc.out)
        if tc.model not in ("baseline", "full", "seg"):
            raise ValueError(f"unknown model {tc.model!r}; expected baseline, full or seg")

    # ------------------------------------------------------------------ data
    def _dataset(self, mcfg):
        from sbgrasp.data.dataset import GraspDataset, SampleConfig

        sc = SampleConfig(num_points=mcfg.num_points, ncm=bool(mcfg.ncm and mcfg.variant == "full"),
                          grasp_points_per_object=self.tc.grasp_points_per_object, seed=self.tc.seed,
                          augment=self.tc.augment, compact_labels=True,
                          single_object_crop_p=float(self.tc.single_object_crop_p))
        ds = GraspDataset(self.tc.data, "train", sc)
        if len(ds) == 0:
            raise ValueError(f"dataset {self.tc.data} has no training frames")
        if self.tc.max_frames:
            ds.items = ds.items[: int(self.tc.max_frames)]
        return ds, sc

    def _order(self, n: int, epoch: int) -> list[int]:
        rng = np.random.default_rng([int(self.tc.seed), int(epoch), 12345])
        return rng.permutation(n).tolist()

    # ------------------------------------------------------------------ loop
    def run(self) -> dict:
        from sbgrasp.data.dataset import collate_fn
        from sbgrasp.nn.losses import grasp_loss, seg_loss

        tc = self.tc
        torch.set_num_threads(max(1, int(tc.threads)))
        self.out.mkdir(parents=True, exist_ok=True)
        mcfg = model_config_for(tc)
        torch.manual_seed(tc.seed)
        random.seed(tc.seed)
        np.random.seed(tc.seed)
        ds, sc = self._dataset(mcfg)
        steps = math.ceil(len(ds) / tc.batch_size)
        mhash = manifest_hash(tc.data)

        start_epoch = 0
        wall_before = 0.0
        history: list[dict] = []
        if self.resume and (self.out / LAST).is_file():
            model, meta = load_checkpoint(self.out / LAST, variant=mcfg.variant, preset=mcfg.preset, eval_mode=False)
            if model.config != mcfg:
                raise CheckpointError(f"{self.out / LAST} was trained with another model config; "
                                      "use a fresh --out or the same switches")
            ex = meta.get("extra", {})
            if ex.get("steps_per_epoch") != steps or ex.get("train", {}).get("epochs") != tc.epochs:
                raise CheckpointError(f"{self.out / LAST}: saved run has {ex.get('train', {}).get('epochs')} epochs x "
                                      f"{ex.get('steps_per_epoch')} steps, asked for {tc.epochs} x {steps}; "
                                      "resume with the same --epochs and data")
            if meta.get("dataset_manifest_hash", "") != mhash:
                raise CheckpointError(f"{self.out / LAST} was trained on dataset {meta.get('dataset_manifest_hash')!r}, "
                                      f"not {mhash!r}")
            start_epoch = int(ex["epoch"]) + 1
            wall_before = float(ex.get("wall_time_s", 0.0))
            history = list(ex.get("history", []))
        elif tc.init:
            model, _ = load_checkpoint(tc.init, variant=mcfg.variant, preset=mcfg.preset, eval_mode=False)
            if _init_config(model.config, mcfg) != mcfg:
                raise CheckpointError(f"--init {tc.init} has another model config than this run; "
                                      "use weights trained with the same model and switches")
            model.config = mcfg
            meta = {}
        else:
            model = build_model(mcfg)
            meta = {}
        dev = torch.device(tc.device)
        model.to(dev)  # before the optimizer: its state (when resumed) is cast to the parameters' device
        opt = torch.optim.Adam(model.parameters(), lr=tc.lr, weight_decay=tc.weight_decay)
        sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=tc.lr, total_steps=max(1, tc.epochs * steps))
        if meta.get("optimizer"):
            opt.load_state_dict(meta["optimizer"])
        if meta.get("scheduler"):
            sched.load_state_dict(meta["scheduler"])

        sbl_w = _sbl_weights(tc.data) if (mcfg.variant == "full" and mcfg.sbl) else None
        if start_epoch:  # a run killed mid-epoch logged iterations that the resume runs again
            _drop_log_rows_from(self.out / LOG, start_epoch)
        log_f = open(self.out / LOG, "a", buffering=1)  # line-buffered: the log can be followed live
        if start_epoch >= tc.epochs:
            log_f.close()
            return self._finish(model, mhash, history, wall_before, sc, steps)
        try:
            from tqdm import tqdm
        except ImportError:  # pragma: no cover
            tqdm = None
        for epoch in range(start_epoch, tc.epochs):
            if tc.stop_after is not None and epoch - start_epoch >= tc.stop_after:
                log_f.close()
                return {"interrupted": True, "epoch": epoch - 1}
            t0 = time.time()
            torch.manual_seed(tc.seed * 1000 + epoch)
            ds.set_epoch(epoch)
            set_bn_momentum(model, bn_momentum(epoch))
            model.train()
            order = self._order(len(ds), epoch)
            batches = [order[i:i + tc.batch_size] for i in range(0, len(order), tc.batch_size)]
            # samples depend only on (seed, epoch, index): the same batches with or without workers
            if tc.workers > 0:
                from torch.utils.data import DataLoader

                it = DataLoader(ds, batch_sampler=batches, collate_fn=lambda b: batch_to_labels(collate_fn(b)),
                                num_workers=int(tc.workers), prefetch_factor=2)
            else:
                it = (batch_to_labels(collate_fn([ds[j] for j in bidx])) for bidx in batches)
            bar = None
            if tc.progress and tqdm is not None:
                bar = tqdm(it, total=len(batches), desc=f"{tc.model} epoch {epoch + 1}/{tc.epochs}", unit="it",
                           leave=True)
                it = bar
            sums: dict[str, float] = {}
            for i, (pts, labels) in enumerate(it):
                pts = pts.to(dev, non_blocking=True)
                if mcfg.variant == "seg":
                    pred = model(pts)
                    loss, terms = seg_loss(pred, labels, pts)
                else:
                    pred = model(pts, labels["grasp_points"].to(dev), labels["grasp_points_valid"].to(dev))
                    loss, terms = grasp_loss(pred, labels, sbl_weights=sbl_w, alpha=mcfg.loss_alpha,
                                             graspable_min_views=mcfg.graspable_min_views,
                                             graspable_score_thresh=mcfg.graspable_score_thresh,
                                             operation_score_thresh=mcfg.operation_score_thresh,
                                             score_loss=mcfg.score_loss, angle_loss=mcfg.angle_loss)
                if not torch.isfinite(loss):
                    raise FloatingPointError(f"non-finite loss at epoch {epoch} iteration {i}: {terms}")
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                sched.step()
                vals = {k: float(v) for k, v in terms.items()}
                for k, v in vals.items():
                    sums[k] = sums.get(k, 0.0) + v
                log_f.write(json.dumps({"kind": "iter", "epoch": epoch, "iter": i, "step": epoch * steps + i,
                                        "lr": sched.get_last_lr()[0], **vals}) + "\n")
                if bar is not None:
                    bar.set_postfix(loss=f"{vals['loss']:.3f}")
            if bar is not None:
                bar.close()
            n = max(1, len(batches))
            mean = {k: v / n for k, v in sums.items()}
            dt = time.time() - t0
            wall_before += dt
            rec = {"kind": "epoch", "epoch": epoch, "epoch_time_s": dt, "wall_time_s": wall_before,
                   "bn_momentum": bn_momentum(epoch), **mean}
            history.append(rec)
            log_f.write(json.dumps(rec) + "\n")
            log_f.flush()
            print(f"[train] {tc.model} epoch {epoch + 1}/{tc.epochs}: loss {mean.get('loss', float('nan')):.4f} "
                  f"({dt:.1f} s, total {wall_before:.1f} s)", flush=True)
            save_checkpoint(self.out / LAST, model, dataset_manifest_hash=mhash,
                            extra=self._extra(epoch, history, wall_before, sc, steps),
                            optimizer_state=opt.state_dict(), scheduler_state=sched.state_dict())
            if tc.keep_epochs:
                save_checkpoint(self.out / f"epoch_{epoch + 1:03d}.pt", model, dataset_manifest_hash=mhash,
                                extra=self._extra(epoch, history, wall_before, sc, steps))
        log_f.close()
        return self._finish(model, mhash, history, wall_before, sc, steps)

    def _extra(self, epoch, history, wall, sc, steps) -> dict:
        return {"epoch": int(epoch), "train": self.tc.to_dict(), "sample": sc.to_dict(), "steps_per_epoch": steps,
                "history": history, "wall_time_s": wall,
                "final_losses": {k: v for k, v in (history[-1] if history else {}).items()
                                 if k not in ("kind", "epoch")}}

    def _finish(self, model, mhash, history, wall, sc, steps) -> dict:
        epoch = history[-1]["epoch"] if history else -1
        extra = self._extra(epoch, history, wall, sc, steps)
        save_checkpoint(self.out / FINAL, model, dataset_manifest_hash=mhash, extra=extra)
        summary = run_summary(model.config.to_dict(), mhash, extra)
        (self.out / "final.json").write_text(json.dumps(summary, indent=1, default=str))
        return summary


def run_summary(model_config: dict, manifest_hash: str, extra: dict) -> dict:
    """The ``final.json`` summary of a run from its model config and checkpoint ``extra``
    (training and sampling configs, per-epoch history, steps per epoch, wall time in s)."""
    history = [h for h in extra.get("history", []) if h.get("kind", "epoch") == "epoch"]
    train_cfg = extra.get("train", {})
    summary = {
        "model": train_cfg.get("model", model_config.get("variant")), "preset": model_config.get("preset"),
        "config": model_config, "train": train_cfg, "sample": extra.get("sample", {}),
        "dataset_manifest_hash": manifest_hash, "dataset": str(train_cfg.get("data", "")),
        "epochs": (history[-1]["epoch"] + 1) if history else 0, "steps_per_epoch": extra.get("steps_per_epoch"),
        "first_epoch_losses": {k: v for k, v in history[0].items() if k != "kind"} if history else {},
        "final_losses": extra.get("final_losses", {k: v for k, v in (history[-1] if history else {}).items()
                                                   if k not in ("kind", "epoch")}),
        "wall_time_s": extra.get("wall_time_s"),
        "epoch_times_s": [h["epoch_time_s"] for h in history],
    }
    try:
        from sbgrasp import __version__ as v
    except Exception:  # pragma: no cover
        v = "unknown"
    summary["sbgrasp_version"] = str(v)
    return summary


def train(tc: TrainConfig, resume: bool = False) -> dict:
    return Trainer(tc, resume=resume).run()


def _drop_log_rows_from(path: Path, epoch: int) -> None:
    """Keep only the log rows of epochs before ``epoch`` (rewritten atomically; unreadable
    lines, e.g. a last line cut by the kill, are dropped too)."""
    if not path.is_file():
        return
    keep = []
    for line in path.read_text().splitlines():
        try:
            row = json.loads(line)
        except ValueError:
            continue
        if int(row.get("epoch", -1)) < epoch:
            keep.append(line)
    tmp = path.with_suffix(".tmp")
    tmp.write_text("".join(x + "\n" for x in keep))
    os.replace(tmp, path)

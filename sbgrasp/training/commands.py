"""``sbgrasp train`` and ``sbgrasp detect``."""

from __future__ import annotations

from pathlib import Path


def register(subparsers) -> None:
    from sbgrasp.cli_support import non_negative_int, positive_float, positive_int

    t = subparsers.add_parser(
        "train", help="train a grasp model (baseline / full) or the OBS segmentation net (seg)",
        description="Adam + OneCycle (per iteration), BN momentum 0.5*0.5^(epoch//2) (floor 0.001); a checkpoint "
                    "OUT/last.pt every epoch (--resume continues from it), OUT/final.pt + final.json at the end, "
                    "OUT/losses.jsonl with the losses of every iteration and epoch.")
    t.add_argument("--model", required=True, choices=("baseline", "full", "seg"))
    t.add_argument("--preset", default="cpu", choices=("cpu", "paper", "tiny"))
    t.add_argument("--data", required=True, help="dataset folder (sbgrasp data generate)")
    t.add_argument("--out", required=True, help="run folder")
    t.add_argument("--epochs", type=positive_int, default=None, help="default: 18 (paper), 6 (cpu), 2 (tiny)")
    t.add_argument("--batch-size", type=positive_int, default=2, help="frames per batch (default 2)")
    t.add_argument("--lr", type=positive_float, default=1e-3, help="peak learning rate of OneCycle (default 1e-3)")
    t.add_argument("--seed", type=non_negative_int, default=0, help="seed of the weights and the batches (default 0)")
    t.add_argument("--no-mscg", action="store_true", help="full: single-radius crop, no gate (ablation)")
    t.add_argument("--no-sbl", action="store_true", help="full: no SBL weights (ablation)")
    t.add_argument("--no-ncm", action="store_true", help="full: noisy data only (ablation)")
    t.add_argument("--resume", action="store_true", help="continue from OUT/last.pt")
    t.add_argument("--max-frames", type=positive_int, default=None,
                   help="only the first frames of the split (quick runs)")
    t.add_argument("--threads", type=positive_int, default=1, help="torch CPU threads (default 1)")
    t.add_argument("--workers", type=non_negative_int, default=0,
                   help="DataLoader worker processes (default 0: load in-process)")
    t.add_argument("--device", default="cpu", help="torch device, e.g. cuda (default cpu)")
    t.add_argument("--keep-epochs", action="store_true", help="also keep each epoch's model as OUT/epoch_NNN.pt")
    t.add_argument("--single-object-crops", type=float, default=0.0, metavar="P",
                   help="share of samples cropped to one object's box instead of the pile's (default 0)")
    t.add_argument("--init", default=None, metavar="CHECKPOINT",
                   help="start from these weights (same model config) instead of a random init; ignored by --resume")
    t.add_argument("--no-progress", action="store_true")
    t.set_defaults(func=_train)

    d = subparsers.add_parser(
        "detect", help="run a detector on a saved observation or a fresh scene; grasps .npy + a picture",
        description="Writes OUT/grasps.npy (GraspNet N x 17, camera frame, score-sorted) and OUT/grasps.png: the "
                    "top grasps drawn on the RGB image, coloured by width class (small < 0.04 m red, medium < "
                    "0.07 m green, large blue), like the paper's Figure 7.")
    d.add_argument("--detector", required=True,
                   help="registered name (antipodal, baseline, full, full+fs, full+obs, ...), NAME@WEIGHTS or "
                        "module:callable")
    src = d.add_mutually_exclusive_group(required=True)
    src.add_argument("--observation", help=".npz with depth, intrinsics, cam_pose (and rgb)")
    src.add_argument("--scene-seed", type=non_negative_int, help="render a fresh scene with the gymnasium env")
    d.add_argument("--clutter", action="store_true", help="fresh scene: cluttered (default: the env's default)")
    d.add_argument("--out", required=True)
    d.add_argument("--top", type=positive_int, default=20, help="grasps drawn (default 20)")
    d.add_argument("--no-cd", action="store_true", help="learned detectors: collision detection off")
    d.add_argument("--threads", type=positive_int, default=1, help="torch CPU threads (default 1)")
    d.set_defaults(func=_detect)


def _train(args) -> int:
    from sbgrasp.cli_support import UserError, check_input_dir, check_output_dir
    from sbgrasp.nn.checkpoint import CheckpointError
    from sbgrasp.training.trainer import TrainConfig, train

    check_input_dir(args.data, "--data", "dataset folder")
    check_output_dir(args.out)
    if args.device != "cpu":
        import torch

        try:
            dev = torch.device(args.device)
        except (RuntimeError, ValueError) as exc:
            raise UserError(f"--device {args.device!r} is not a torch device ({' '.join(str(exc).split())})") from exc
        if dev.type == "cuda" and not torch.cuda.is_available():
            raise UserError(f"--device {args.device}: CUDA is not available on this machine (torch "
                            f"{torch.__version__}); use --device cpu")

    if not 0.0 <= args.single_object_crops <= 1.0:
        raise UserError(f"--single-object-crops must be in [0, 1], got {args.single_object_crops}")
    if args.init is not None:
        from pathlib import Path

        if not Path(args.init).is_file():
            raise UserError(f"--init {args.init}: no such checkpoint file")
    epochs = args.epochs if args.epochs is not None else {"paper": 18, "cpu": 6, "tiny": 2}[args.preset]
    tc = TrainConfig(model=args.model, preset=args.preset, data=args.data, out=args.out, epochs=epochs,
                     batch_size=args.batch_size, lr=args.lr, seed=args.seed, mscg=not args.no_mscg,
                     sbl=not args.no_sbl, ncm=not args.no_ncm, max_frames=args.max_frames, threads=args.threads,
                     progress=not args.no_progress, keep_epochs=args.keep_epochs,
                     workers=args.workers, device=args.device, single_object_crop_p=args.single_object_crops,
                     init=args.init)
    try:
        s = train(tc, resume=args.resume)
    except CheckpointError as exc:  # a user error (exit 2), in one short line: torch's text runs to a paragraph
        import re

        text = " ".join(str(exc).split())
        m = re.search(r"[.!?](\s|$)", text)
        hint = " (--resume continues from OUT/last.pt: remove it to start again)" if args.resume else ""
        raise UserError((text[: m.start()] if m else text) + hint) from exc
    fl = s["final_losses"]
    print(f"[train] done: {s['epochs']} epochs, {s['wall_time_s']:.1f} s; final loss {fl.get('loss', float('nan')):.4f} "
          f"-> {args.out}/final.pt")
    return 0


def _detect(args) -> int:
    from sbgrasp.cli_support import check_output_dir
    from sbgrasp.detectors.registry import load_detector
    from sbgrasp.training.detect import run_detect

    check_output_dir(args.out)
    if args.observation is not None:
        _check_observation(args.observation)
    learned = args.detector in ("baseline", "full", "full+fs", "full+obs")
    # fail fast on a bad spec, before a scene is rendered (learned weights are cached for the real load)
    load_detector(args.detector, **({"collision_detection": not args.no_cd} if learned else {}))

    run_detect(args.detector, out=args.out, observation=args.observation, scene_seed=args.scene_seed,
               clutter=args.clutter, top=args.top, collision_detection=not args.no_cd, threads=args.threads)
    return 0


def _check_observation(path: str) -> None:
    """``detect --observation``: an .npz with depth, intrinsics and cam_pose."""
    import zipfile

    import numpy as np

    from sbgrasp.cli_support import UserError

    p = Path(path)
    if not p.is_file():
        raise UserError(f"--observation {path}: no such file" if not p.exists()
                        else f"--observation {path} is a folder")
    try:
        z = np.load(p, allow_pickle=False)
        keys = set(z.files) if hasattr(z, "files") else None
        if hasattr(z, "close"):
            z.close()
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise UserError(f"--observation {path} is not a readable .npz file ({type(exc).__name__})") from exc
    if keys is None:
        raise UserError(f"--observation {path} holds one array; expected an .npz with depth, intrinsics, cam_pose")
    missing = [k for k in ("depth", "intrinsics", "cam_pose") if k not in keys]
    if missing:
        raise UserError(f"--observation {path} lacks {', '.join(missing)} "
                        f"(it has: {', '.join(sorted(keys)) or 'nothing'})")

"""``sbgrasp train`` and ``sbgrasp detect``."""

from __future__ import annotations


def register(subparsers) -> None:
    t = subparsers.add_parser(
        "train", help="train a grasp model (baseline / full) or the OBS segmentation net (seg)",
        description="Adam + OneCycle (per iteration), BN momentum 0.5*0.5^(epoch//2) (floor 0.001); a checkpoint "
                    "OUT/last.pt every epoch (--resume continues from it), OUT/final.pt + final.json at the end, "
                    "OUT/losses.jsonl with the losses of every iteration and epoch.")
    t.add_argument("--model", required=True, choices=("baseline", "full", "seg"))
    t.add_argument("--preset", default="cpu", choices=("cpu", "paper", "tiny"))
    t.add_argument("--data", required=True, help="dataset folder (sbgrasp data generate)")
    t.add_argument("--out", required=True, help="run folder")
    t.add_argument("--epochs", type=int, default=None, help="default: 18 (paper), 6 (cpu), 2 (tiny)")
    t.add_argument("--batch-size", type=int, default=2)
    t.add_argument("--lr", type=float, default=1e-3)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--no-mscg", action="store_true", help="full: single-radius crop, no gate (ablation)")
    t.add_argument("--no-sbl", action="store_true", help="full: no SBL weights (ablation)")
    t.add_argument("--no-ncm", action="store_true", help="full: noisy data only (ablation)")
    t.add_argument("--resume", action="store_true", help="continue from OUT/last.pt")
    t.add_argument("--max-frames", type=int, default=None, help="only the first frames of the split (quick runs)")
    t.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1)")
    t.add_argument("--workers", type=int, default=0, help="DataLoader worker processes (default 0: load in-process)")
    t.add_argument("--device", default="cpu", help="torch device, e.g. cuda (default cpu)")
    t.add_argument("--keep-epochs", action="store_true", help="also keep each epoch's model as OUT/epoch_NNN.pt")
    t.add_argument("--no-progress", action="store_true")
    t.set_defaults(func=_train)

    d = subparsers.add_parser(
        "detect", help="run a detector on a saved observation or a fresh scene; grasps .npy + a picture",
        description="Writes OUT/grasps.npy (GraspNet N x 17, camera frame, score-sorted) and OUT/grasps.png: the "
                    "top grasps drawn on the RGB image, coloured by width class (small < 0.04 m red, medium < "
                    "0.07 m green, large blue), like the paper's Figure 7.")
    d.add_argument("--detector", required=True, help="registered name (baseline, full, full+fs, full+obs, ...)")
    src = d.add_mutually_exclusive_group(required=True)
    src.add_argument("--observation", help=".npz with depth, intrinsics, cam_pose (and rgb)")
    src.add_argument("--scene-seed", type=int, help="render a fresh scene with the gymnasium env")
    d.add_argument("--clutter", action="store_true", help="fresh scene: cluttered (default: the env's default)")
    d.add_argument("--out", required=True)
    d.add_argument("--top", type=int, default=20, help="grasps drawn (default 20)")
    d.add_argument("--no-cd", action="store_true", help="learned detectors: collision detection off")
    d.add_argument("--threads", type=int, default=1)
    d.set_defaults(func=_detect)


def _train(args) -> int:
    from sbgrasp.nn.checkpoint import CheckpointError
    from sbgrasp.training.trainer import TrainConfig, train

    epochs = args.epochs if args.epochs is not None else {"paper": 18, "cpu": 6, "tiny": 2}[args.preset]
    tc = TrainConfig(model=args.model, preset=args.preset, data=args.data, out=args.out, epochs=epochs,
                     batch_size=args.batch_size, lr=args.lr, seed=args.seed, mscg=not args.no_mscg,
                     sbl=not args.no_sbl, ncm=not args.no_ncm, max_frames=args.max_frames, threads=args.threads,
                     progress=not args.no_progress, keep_epochs=args.keep_epochs,
                     workers=args.workers, device=args.device)
    try:
        s = train(tc, resume=args.resume)
    except CheckpointError as exc:
        print(f"error: {exc}")
        return 2
    fl = s["final_losses"]
    print(f"[train] done: {s['epochs']} epochs, {s['wall_time_s']:.1f} s; final loss {fl.get('loss', float('nan')):.4f} "
          f"-> {args.out}/final.pt")
    return 0


def _detect(args) -> int:
    from sbgrasp.training.detect import run_detect

    run_detect(args.detector, out=args.out, observation=args.observation, scene_seed=args.scene_seed,
               clutter=args.clutter, top=args.top, collision_detection=not args.no_cd, threads=args.threads)
    return 0

"""``sbgrasp data generate`` and ``sbgrasp data histogram``."""

from __future__ import annotations

import os

from sbgrasp.data.presets import PRESETS


def register(subparsers) -> None:
    from sbgrasp.cli_support import needs_subcommand, non_negative_int, positive_int

    p = subparsers.add_parser("data", help="synthetic GraspNet-style dataset: generate, SBL histogram")
    sub = p.add_subparsers(dest="data_command", metavar="SUBCOMMAND")

    g = sub.add_parser(
        "generate",
        help="label the objects, build and render clutter scenes (resumable)",
        description=(
            "Generate a dataset: per-object grasp labels (cached by content hash), clutter scenes "
            "rendered from several views (clean + noisy depth, segmentation, poses), scene collision "
            "labels and the clean clouds for Noisy-clean Mix. Re-running the same command resumes: "
            "finished scenes are skipped. Presets: tiny (tests, < 1 min), "
            "ci (the benchmark suite's AP test set, test scenes only), default (whole library, "
            "< 1 h on 2 cores), paper (GraspNet-1Billion scale)."),
    )
    g.add_argument("--config", default="default", choices=PRESETS, help="preset")
    g.add_argument("--out", required=True, help="output folder")
    g.add_argument("--workers", type=positive_int, default=max(1, min(2, os.cpu_count() or 1)),
                   help="processes for labelling and scenes (default: min(2, cores))")
    g.add_argument("--cache", default=None, help="label cache folder (default: $SBGRASP_CACHE/grasp_labels "
                                                 "or ~/.cache/sbgrasp/grasp_labels)")
    g.add_argument("--max-scenes", type=non_negative_int, default=None,
                   help="stop after this many new scenes (partial run; 0: labels only)")
    g.add_argument("--seed", type=non_negative_int, default=None, help="override the preset's seed")
    g.add_argument("--no-progress", action="store_true", help="no progress bars")
    g.set_defaults(func=_generate)

    h = sub.add_parser("histogram", help="count and store the SBL width histogram of a training split",
                       description="C_i over 32 width bins (0.003-0.100 m) of the best grasp of every visible "
                                   "labelled point in the training frames; W_i = 1 - ln(C_i / C_max).")
    h.add_argument("--data", required=True, help="dataset folder")
    h.add_argument("--split", default="train", help="dataset split to count (default: train)")
    h.add_argument("--out", default=None, help="output JSON (default: DATA/sbl_histogram.json)")
    h.add_argument("--no-progress", action="store_true")
    h.set_defaults(func=_histogram)
    p.set_defaults(func=needs_subcommand(p))


def _generate(args) -> int:
    from sbgrasp.cli_support import check_output_dir
    from sbgrasp.data.generate import generate_dataset
    from sbgrasp.data.presets import preset

    check_output_dir(args.out)
    if args.cache:
        check_output_dir(args.cache, "--cache")
    cfg = preset(args.config)
    if args.seed is not None:
        cfg = cfg.replace(seed=int(args.seed))
    m = generate_dataset(cfg, args.out, cache_dir=args.cache, workers=args.workers,
                         progress=not args.no_progress, max_scenes=args.max_scenes)
    run = m["timing_s"]["last_run"]
    print(f"dataset {args.out}: {m['status']}; {m['scenes_done']} scenes; labels {run['labels']:.1f} s, "
          f"scenes {run['scenes']:.1f} s, total {run['total']:.1f} s")
    return 0


def _histogram(args) -> int:
    from pathlib import Path

    from sbgrasp.cli_support import check_input_dir, check_output_file
    from sbgrasp.data.histogram import HISTOGRAM_FILE, compute_histogram, save_histogram

    check_input_dir(args.data, "--data", "dataset folder")
    out = Path(args.out) if args.out else Path(args.data) / HISTOGRAM_FILE
    check_output_file(out, "--out")
    hist = compute_histogram(args.data, split=args.split, progress=not args.no_progress)
    save_histogram(hist, out)
    w = hist["weights"]
    print(f"SBL histogram of {hist['frames']} frames -> {out}: counts {hist['counts']}, "
          f"negatives {hist['negatives']}, weights {min(w):.2f}..{max(w):.2f}")
    return 0

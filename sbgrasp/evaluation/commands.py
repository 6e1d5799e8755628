"""``sbgrasp eval-ap``: score GraspNet-format grasp files on a generated dataset's test frames."""

from __future__ import annotations

import argparse
import json


def register(subparsers) -> None:
    from sbgrasp.cli_support import positive_float, positive_int

    p = subparsers.add_parser(
        "eval-ap",
        help="AP of GraspNet-format grasps (graspnetAPI protocol + the AP_S/M/L scale variant)",
        description=(
            "Score one N x 17 GraspNet .npy per test frame (camera frame), laid out as "
            "GRASPS/<scene_id>/<frame:04d>.npy (e.g. GRASPS/test_seen_0003/0001.npy), on the test "
            "frames of a dataset made by `sbgrasp data generate`. Prints the standard AP / AP_0.8 / "
            "AP_0.4 (top 50, 10 per object) next to AP_S / AP_M / AP_L (widths < 0.04, 0.04-0.07, "
            ">= 0.07 m; top 20, 5 per object); the two are never averaged together."),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--grasps", required=True, help="folder of <scene_id>/<frame:04d>.npy grasp files "
                   "(with --detector: where the detector's files are written; existing ones are kept)")
    p.add_argument("--detector", default=None,
                   help="first run this detector (a registered name such as antipodal, baseline, full, "
                        "full+fs, full+obs; NAME@WEIGHTS, e.g. full@runs/train/full/final.pt; "
                        "module:callable; or remote:HOST:PORT, a detector served by `sbgrasp serve-detector` "
                        "(serve a learned one with --detector-arg all_seeds=true, as in-process AP does); "
                        "not a privileged one) on the test frames and write its grasp files")
    p.add_argument("--detector-timeout", type=positive_float, metavar="S", default=None,
                   help="with --detector remote:HOST:PORT: seconds the served detector may take per frame "
                        "(default 60)")
    p.add_argument("--threads", type=positive_int, default=None, help="torch threads for --detector")
    p.add_argument("--data", required=True, help="dataset folder (sbgrasp data generate --out)")
    p.add_argument("--split", choices=("seen", "similar", "novel"), default=None,
                   help="test split to score (default: all three)")
    p.add_argument("--out", default=None, help="write the full report as JSON here")
    p.add_argument("--no-scale", action="store_true", help="skip the AP_S/M/L variant")
    p.add_argument("--strict", action="store_true", help="fail on a missing grasp file (default: score it as empty)")
    p.add_argument("--json", action="store_true", help="print the JSON report instead of the table")
    p.set_defaults(func=_run)


def _run(args) -> int:
    from sbgrasp.cli_support import RunFailedError, UserError, check_input_dir, check_output_dir, check_output_file
    from sbgrasp.evaluation.ap import APConfig, ScaleAPConfig, evaluate, format_report, save_report

    if args.detector_timeout is not None and not (args.detector or "").startswith("remote:"):
        raise UserError("--detector-timeout applies to --detector remote:HOST:PORT")

    check_input_dir(args.data, "--data", "dataset folder")
    if args.detector:
        check_output_dir(args.grasps, "--grasps")
    else:
        check_input_dir(args.grasps, "--grasps", "grasp folder")
    if args.out:
        check_output_file(args.out, "--out")
    if args.detector:
        from sbgrasp.evaluation.predict import load_for_evaluation, predict_dataset

        if args.threads:
            import torch

            torch.set_num_threads(args.threads)
        from sbgrasp.detectors.remote import RemoteDetectError, RemoteDetectorError

        splits = (args.split,) if args.split else ("seen", "similar", "novel")
        kwargs = {} if args.detector_timeout is None else {"timeout_s": args.detector_timeout}
        det = load_for_evaluation(args.detector, **kwargs)  # a remote server that is not there: exit 2 here
        try:
            rec = predict_dataset(det, args.data, args.grasps, splits=splits, progress=True)
        except (RemoteDetectorError, RemoteDetectError) as exc:  # the server failed during the run
            msg = " ".join(str(exc).split("\n--- server traceback ---", 1)[0].split())
            raise RunFailedError(f"{msg}; the frames done are kept in {args.grasps}: rerun the same "
                                 "command to go on") from exc
        spf = rec["seconds_per_frame"]
        print(f"{rec['detector']}: {rec['frames']} frames"
              + (f", {spf:.2f} s per frame" if spf is not None else ""))
    report = evaluate(args.grasps, args.data, split=args.split, config=APConfig(),
                      scale_config=None if args.no_scale else ScaleAPConfig(), progress=True, strict=args.strict)
    if args.out:
        save_report(report, args.out)
    print(json.dumps(report, indent=1) if args.json else format_report(report))
    return 0

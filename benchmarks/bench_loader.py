"""Training data loading: seconds per batch of the float and the compact label path (the trainer's).

Measures ``GraspDataset.__getitem__`` x batch + ``collate_fn`` + ``batch_to_labels`` on a generated
dataset's training frames, both label forms on the same frames in the same run (compare the
ratio; the machine is noisy). Run: ``python benchmarks/bench_loader.py DATA [--batches 8] [--ncm]``.
"""

from __future__ import annotations

import argparse
import time


def main(argv=None) -> int:
    from sbgrasp.data.dataset import GraspDataset, SampleConfig, collate_fn
    from sbgrasp.training.trainer import batch_to_labels

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data")
    ap.add_argument("--batches", type=int, default=8)
    ap.add_argument("--batch-size", type=int, default=2)
    ap.add_argument("--points", type=int, default=10000)
    ap.add_argument("--ncm", action="store_true")
    a = ap.parse_args(argv)
    res = {}
    for compact in (False, True):
        ds = GraspDataset(a.data, "train", SampleConfig(num_points=a.points, ncm=a.ncm, compact_labels=compact))
        n = a.batches * a.batch_size
        batch_to_labels(collate_fn([ds[i] for i in range(a.batch_size)]))  # warm: object labels loaded once
        t0 = time.perf_counter()
        for i in range(0, n, a.batch_size):
            batch_to_labels(collate_fn([ds[(i + j) % len(ds)] for j in range(a.batch_size)]))
        res[compact] = (time.perf_counter() - t0) / a.batches
        print(f"{'compact' if compact else 'float  '} labels: {res[compact]:.3f} s per batch of {a.batch_size}")
    print(f"ratio float / compact: {res[False] / res[True]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""The reduced dataset the shipped ``cpu`` weights are trained on (``scripts/train_shipped.sh``).

``default`` (whole library, 256 labelled points per object, 40 x 8 training frames) takes
about an hour on 2 cores; the shipped weights were trained under a short time budget on
one core, so they use this smaller configuration (recorded in the dataset manifest, whose
hash goes into every checkpoint):

* 24 seen + 4 similar + 4 novel objects (the first by name), 128 labelled points each;
* 80 training scenes x 4 views, 8 test scenes x 2 views per split, 4-6 objects per scene;
* 640 x 360 frames (image scale 0.5), ``d435`` noise, settle time 1.5 s.

Its own test splits are narrow (the first 4 similar / novel objects by name are variants of
two families and three-quarters large), so the AP tables are measured on a separate test set,
:func:`shipped_test_config` ("shipped-cpu-test"): the same 24 seen objects, the 48 similar
variants of those 24 families and all 30 novel objects, 10 test scenes x 2 views per split,
same labels, noise and image size; no training scenes.

Run: ``python -m sbgrasp.training.shipped_data OUT [--workers 1] [--test]``.
"""

from __future__ import annotations

import argparse

from sbgrasp.data.annotate import AnnotationConfig
from sbgrasp.data.generate import DatasetConfig


def shipped_config() -> DatasetConfig:
    return DatasetConfig(
        name="shipped-cpu", seed=2022,
        annotation=AnnotationConfig(num_points=128, candidate_points=4000),
        objects_per_split={"seen": 24, "similar": 4, "novel": 4},
        scenes={"train": 80, "test_seen": 8, "test_similar": 8, "test_novel": 8},
        views=(4, 2), objects_per_scene=(4, 6), settle_max_s=1.5, image_scale=0.5,
    )


def shipped_test_config() -> DatasetConfig:
    base = shipped_config()
    return base.replace(
        name="shipped-cpu-test", seed=2024,
        objects_per_split={"seen": 24, "similar": 48, "novel": None},
        scenes={"train": 0, "test_seen": 10, "test_similar": 10, "test_novel": 10},
    )


def main(argv=None) -> int:
    from sbgrasp.data.generate import generate_dataset

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument("--test", action="store_true", help="the separate test set (shipped_test_config)")
    a = ap.parse_args(argv)
    m = generate_dataset(shipped_test_config() if a.test else shipped_config(), a.out, workers=a.workers, progress=not a.no_progress)
    run = m["timing_s"]["last_run"]
    print(f"dataset {a.out}: {m['status']}; {m['scenes_done']} scenes; labels {run['labels']:.1f} s, "
          f"scenes {run['scenes']:.1f} s, total {run['total']:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

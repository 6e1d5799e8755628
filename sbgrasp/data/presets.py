"""Named dataset configurations: ``tiny`` (tests), ``default`` (shipped models), ``paper``.

* ``tiny`` -- 5 seen + 1 similar + 1 novel object (GSS / GDS; the first by name), 24
  labelled points each, 1 training and 1 test scene per split (up to 5 objects each),
  2 views per scene, 320x180 frames. Builds in well under a minute on 2 cores.
* ``default`` -- the whole object library, 256 labelled points per object, 40 training
  scenes x 8 views and 8 test scenes x 4 views per split (seen / similar / novel),
  640x360 frames, ``d435`` noise. Budget: under an hour on 2 cores (labels under 30 min).
* ``ci`` -- the regression suite's AP test set (``benchmarks/suites/ci.json``): 4 seen
  objects of the shipped weights' training library (2 small, 1 medium, 1 large), 2 similar
  (dice_v1, mug_v1) and 2 novel (apple, key), no training scenes, 8 / 4 / 4 test piles x 1 view
  (16 piles: the AP check pairs piles, and views of one pile are not independent), 128
  labelled points per object (the shipped dataset's labels), 640x360 frames, ``d435`` noise.
  About 2 minutes on 2 cores from nothing, seconds with the label cache.
* ``large`` -- ``default`` with 160 training scenes (1280 training frames, 4x ``default``'s;
  the validation curves of the ``default``-trained models flatten after 5 epochs); the same
  labels (cached) and test splits' size. About 15 minutes on 2 cores with the label cache.
* ``wide`` -- the widened training set (issue 28): 128 training scenes x 8 views, half of them
  of the ``seen`` objects as in ``large``, half of the ``shapes_train`` objects (300 pybullet_data
  random shapes and 3 perturbed copies of every seen object, :mod:`sbgrasp.assets.shapes`;
  build them first with ``sbgrasp assets build-shapes``); 128 labelled points per object (the
  ``large`` labels are 256: twice the labelling time for 400 more objects); 2 seen test scenes
  (a smoke check; the AP test is ``ap_test``), no similar or novel objects (no labels for them).
* ``ap_test`` -- the sealed AP test set (experiments/table3_test.json): ``default``'s objects,
  labels (cached) and test-split size (8 piles x 4 views per split), no training scenes, and a
  seed (61001) no training, tuning or choice has seen. Nothing is chosen on it.
* ``paper`` -- GraspNet-1Billion's scale: 100 training scenes and 30 test scenes per
  split, 256 views each, 512 points per object, 1280x720 frames (days on 2 cores).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:  # imported where a preset is built: the command line needs only the names
    from sbgrasp.data.generate import DatasetConfig

PRESETS = ("tiny", "ci", "default", "large", "wide", "ap_test", "paper")


def preset(name: str) -> DatasetConfig:
    """The named :class:`DatasetConfig`; raises ValueError naming the choices."""
    from sbgrasp.data.annotate import AnnotationConfig
    from sbgrasp.data.generate import DatasetConfig, ViewConfig

    if name == "tiny":
        return DatasetConfig(
            name="tiny", seed=7,
            annotation=AnnotationConfig(num_points=24, candidate_points=3000, tolerance=True),
            objects_per_split={"seen": 5, "similar": 1, "novel": 1},
            scale_classes=("GSS", "GDS"),
            scenes={"train": 1, "test_seen": 1, "test_similar": 1, "test_novel": 1},
            views=(2, 2), objects_per_scene=(5, 5), settle_max_s=1.5,
            image_scale=0.25, camera=ViewConfig(),
        )
    if name == "ci":
        return DatasetConfig(
            name="ci", seed=2023,
            annotation=AnnotationConfig(num_points=128, candidate_points=4000),
            object_names={"seen": ["banana", "baseball", "dice", "large_marker"],
                          "similar": ["dice_v1", "mug_v1"], "novel": ["apple", "key"]},
            scenes={"train": 0, "test_seen": 8, "test_similar": 4, "test_novel": 4},
            views=(1, 1), objects_per_scene=(4, 6), settle_max_s=1.5, image_scale=0.5,
        )
    if name == "default":
        return DatasetConfig(
            name="default", seed=2022,
            annotation=AnnotationConfig(num_points=256),
            objects_per_split={"seen": None, "similar": None, "novel": None},
            scenes={"train": 40, "test_seen": 8, "test_similar": 8, "test_novel": 8},
            views=(8, 4), objects_per_scene=(5, 8), image_scale=0.5,
        )
    if name == "large":
        return preset("default").replace(
            name="large", seed=2025,
            scenes={"train": 160, "test_seen": 8, "test_similar": 8, "test_novel": 8})
    if name == "wide":
        return preset("default").replace(
            name="wide", seed=2028, annotation=AnnotationConfig(num_points=128),
            objects_per_split={"seen": None, "similar": 0, "novel": 0, "shapes_train": None},
            train_extra_splits=("shapes_train",), train_extra_share=0.5,
            scenes={"train": 128, "test_seen": 2, "test_similar": 0, "test_novel": 0})
    if name == "ap_test":
        return preset("default").replace(
            name="ap_test", seed=61001,
            scenes={"train": 0, "test_seen": 8, "test_similar": 8, "test_novel": 8})
    if name == "paper":
        return DatasetConfig(
            name="paper", seed=2022,
            annotation=AnnotationConfig(num_points=512),
            objects_per_split={"seen": None, "similar": None, "novel": None},
            scenes={"train": 100, "test_seen": 30, "test_similar": 30, "test_novel": 30},
            views=(256, 256), objects_per_scene=(8, 10), image_scale=1.0,
        )
    raise ValueError(f"unknown dataset preset {name!r}; choose from {list(PRESETS)}")

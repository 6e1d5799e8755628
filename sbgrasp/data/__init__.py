"""Synthetic GraspNet-style data: per-object grasp labels, clutter scenes and frames, torch datasets.

Modules (import what you need; nothing heavy is imported here):

* :mod:`~sbgrasp.data.annotate` -- dense per-object labels (views x angles x depths), cached by content hash;
* :mod:`~sbgrasp.data.generate` -- scenes, rendered frames, scene collision labels, clean clouds, manifest;
* :mod:`~sbgrasp.data.presets` -- the ``tiny`` / ``default`` / ``paper`` dataset configurations;
* :mod:`~sbgrasp.data.layout` -- the on-disk layout of a generated dataset and its readers;
* :mod:`~sbgrasp.data.frame_labels` -- the objects' labels per frame, scene collisions applied;
* :mod:`~sbgrasp.data.dataset` -- the torch ``Dataset`` of training samples (+ collate);
* :mod:`~sbgrasp.data.ncm` -- Noisy-clean Mix;
* :mod:`~sbgrasp.data.histogram` -- the SBL width histogram and weights;
* :mod:`~sbgrasp.data.groundtruth` -- ground-truth grasps of stored frames (GraspNet rows, camera frame);
* :mod:`~sbgrasp.data.primitives` -- a small library of primitive objects (tests, smoke runs);
* :mod:`~sbgrasp.data.commands` -- ``sbgrasp data generate`` / ``sbgrasp data histogram``.
"""

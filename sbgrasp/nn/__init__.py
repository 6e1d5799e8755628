"""Torch side of sbgrasp: point operators, the grasp detector networks, losses, decoding.

Modules (import them directly; this package imports nothing heavy on its own):

- ``pointops``   farthest-point sampling, ball / cylinder query, k-NN, 3-NN interpolation, gathers
- ``encoder``    set abstraction + Point Transformer encoder (the M seeds)
- ``heads``      approach head (graspable + 300 views), operation and tolerance heads
- ``grouping``   single-radius cylinder crop and Multi-scale Cylinder Grouping (MsCG)
- ``models``     ``ModelConfig`` presets (``paper``, ``cpu``, ``tiny``), ``GraspNetModel``, ``build_model``
- ``segnet``     instance segmentation net for OBS + mean-shift clustering
- ``sampling``   plain seeds, Foreground Sampling, Object Balanced Sampling at inference
- ``losses``     label interface, GraspNet / SBL loss, SBL histogram helpers, segmentation loss
- ``decode``     predictions -> N x 17 GraspNet rows (camera frame)
- ``collision``  model-free collision detection post-process
- ``checkpoint`` save / load with config, preset, manifest hash and version (``CheckpointError``)

Everything runs on CPU or CUDA with the same code (plain torch, no compiled extensions).
"""

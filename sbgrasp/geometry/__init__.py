"""Grasp geometry tests on meshes and point clouds (numpy / open3d; no simulator, no torch).

* :mod:`~sbgrasp.geometry.force_closure` -- ray-cast jaw contacts and the antipodal test;
* :mod:`~sbgrasp.geometry.collision` -- the GraspNet box gripper against points, meshes and the table.

The labels (:mod:`sbgrasp.data.annotate`), the learned detectors' table test and the AP
metric (:mod:`sbgrasp.evaluation.ap`) all use them, so they sit below all three.
"""

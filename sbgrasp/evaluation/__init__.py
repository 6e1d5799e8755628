"""Grasp evaluation: force closure, box-gripper collision, and the AP metric (graspnetAPI protocol).

Modules (numpy / open3d only; nothing here imports pybullet or torch):

* :mod:`~sbgrasp.evaluation.force_closure` -- ray-cast jaw contacts and the antipodal test;
* :mod:`~sbgrasp.evaluation.collision` -- the GraspNet box gripper against points, meshes and the table;
* :mod:`~sbgrasp.evaluation.ap` -- AP / AP_0.8 / AP_0.4 and the scale-split AP_S / AP_M / AP_L.
"""

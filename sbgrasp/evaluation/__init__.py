"""Grasp evaluation: the AP metric (graspnetAPI protocol) and detector predictions on a dataset.

Modules (nothing here imports pybullet or torch at module level):

* :mod:`~sbgrasp.evaluation.ap` -- AP / AP_0.8 / AP_0.4 and the scale-split AP_S / AP_M / AP_L;
* :mod:`~sbgrasp.evaluation.predict` -- run a detector over a dataset's frames for the AP.

The force-closure and box-gripper collision tests it scores with live in :mod:`sbgrasp.geometry`.
"""

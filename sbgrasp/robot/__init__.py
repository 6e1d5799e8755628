"""The robot model: the Diana-7 arm and its parallel-jaw gripper (:mod:`~sbgrasp.robot.diana7`).

Numpy only: the modified-DH table, forward kinematics and Jacobian, the gripper's figures
and the URDF writer for ``sim_assets/robots``. The simulator (:mod:`sbgrasp.sim`), the
oracle detectors and the asset tools all build on it; it imports nothing of sbgrasp.
"""

"""sbgrasp: scale-balanced 6-DoF grasp detection and a simulated Diana-7 grasp-trial harness.

Importing the package registers the gymnasium environments
(``sbgrasp/IsolatedGrasp-v0`` and ``sbgrasp/ClutterGrasp-v0``); nothing heavy
(pybullet, torch, open3d) is imported here.
"""

from sbgrasp._version import __version__  # noqa: F401

from sbgrasp.envs.registration import register_envs as _register_envs

_register_envs()

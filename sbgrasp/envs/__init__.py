"""Gymnasium environments built on :mod:`sbgrasp.sim`.

:mod:`~sbgrasp.envs.grasp_env` holds ``IsolatedGraspEnv`` and ``ClutterGraspEnv`` (their
docstrings give spaces, rewards and episode ends), :mod:`~sbgrasp.envs.registration` their
gymnasium ids, :mod:`~sbgrasp.envs.vector` a picklable env factory for vector envs.
"""

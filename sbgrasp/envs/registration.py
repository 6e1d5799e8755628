"""Registration of the sbgrasp gymnasium environments (cheap: no simulator import)."""

from __future__ import annotations

from sbgrasp.envs.limits import DEFAULT_MAX_ATTEMPTS, ENV_IDS, MAX_EPISODE_STEPS  # noqa: F401  (re-exported)


def register_envs() -> None:
    """Register the environments with gymnasium once; safe to call repeatedly."""
    try:
        import gymnasium
    except ImportError:  # gymnasium is a hard dependency; stay importable without it
        return
    registry = gymnasium.envs.registration.registry
    if "sbgrasp/IsolatedGrasp-v0" not in registry:
        gymnasium.register(
            id="sbgrasp/IsolatedGrasp-v0",
            entry_point="sbgrasp.envs.grasp_env:IsolatedGraspEnv",
            max_episode_steps=MAX_EPISODE_STEPS["sbgrasp/IsolatedGrasp-v0"],
        )
    if "sbgrasp/ClutterGrasp-v0" not in registry:
        gymnasium.register(
            id="sbgrasp/ClutterGrasp-v0",
            entry_point="sbgrasp.envs.grasp_env:ClutterGraspEnv",
            max_episode_steps=MAX_EPISODE_STEPS["sbgrasp/ClutterGrasp-v0"],
        )

"""Vector environments: a picklable env factory for ``gymnasium.vector`` (cheap to import).

``SyncVectorEnv`` runs its sub-environments in this process, where only the first gets the
EGL renderer (its state is process-wide) and the others TinyRenderer, as ``info["renderer"]``
reports; ``camera={"renderer": "tiny"}`` makes them all alike. ``AsyncVectorEnv`` gives each
its own process (use the "spawn" or "forkserver" context: a forked child inherits the
parent's PyBullet and EGL state), so each renders with EGL where it loads.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class EnvFactory:
    """``gym.make(env_id, **kwargs)`` as a picklable callable: an ``env_fn`` for
    ``gymnasium.vector.SyncVectorEnv`` / ``AsyncVectorEnv``. It registers the sbgrasp envs
    first, which a spawned worker (a fresh interpreter) has not done yet."""

    env_id: str
    kwargs: dict[str, Any] = field(default_factory=dict)

    def __call__(self):
        import gymnasium as gym

        from sbgrasp.envs.registration import register_envs

        register_envs()
        return gym.make(self.env_id, **self.kwargs)


def make_vector_env(env_id: str, num_envs: int, *, asynchronous: bool = False, context: str | None = "spawn",
                    **kwargs):
    """``num_envs`` copies of ``gym.make(env_id, **kwargs)`` in a ``SyncVectorEnv`` or, with
    ``asynchronous=True``, an ``AsyncVectorEnv`` whose workers start with ``context``."""
    import gymnasium as gym

    if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
        raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
    fns = [EnvFactory(env_id, dict(kwargs)) for _ in range(num_envs)]
    if asynchronous:
        return gym.vector.AsyncVectorEnv(fns, context=context)
    return gym.vector.SyncVectorEnv(fns)

"""The registered environment ids and their episode limits: a leaf module that both
:mod:`sbgrasp.envs.registration` and :mod:`sbgrasp.envs.grasp_env` import (no gymnasium, no simulator)."""

from __future__ import annotations

ENV_IDS = ("sbgrasp/IsolatedGrasp-v0", "sbgrasp/ClutterGrasp-v0")

#: ``max_attempts`` of each environment by default (one grasp attempt per step).
DEFAULT_MAX_ATTEMPTS = {"isolated": 1, "clutter": 8}

#: The registered ``max_episode_steps`` (gymnasium's TimeLimit wrapper). Clutter: its attempt
#: limit, where the env itself truncates too. Isolated: none, because its episode always
#: *terminates* by ``max_attempts`` steps (the attempt budget is the task), and a TimeLimit would
#: only add ``truncated=True`` to that terminal step or, with ``gym.make(..., max_attempts=3)``,
#: cut the trial after one attempt. Passing ``max_attempts`` to ``gym.make`` for clutter: pass
#: ``max_episode_steps`` with the same value (or -1 to leave the limit to the env).
MAX_EPISODE_STEPS = {"sbgrasp/IsolatedGrasp-v0": None, "sbgrasp/ClutterGrasp-v0": DEFAULT_MAX_ATTEMPTS["clutter"]}

"""Gymnasium environments of planar mobile manipulators.

Importing this package registers every env id (string entry points, so
registration imports nothing heavy)::

    import gymnasium as gym
    import mobman.envs  # noqa: F401

    env = gym.make("mobman/Reach3R-v0")

``gym.make("mobman.envs:mobman/Reach3R-v0")`` works without the import --
use that form where worker processes build envs (``gym.make_vec`` with
``vectorization_mode="async"``, SB3's ``SubprocVecEnv``), since a fresh
worker has not imported this package.
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

#: Control steps before truncation (30 s at the default dt = 0.05 s).
MAX_EPISODE_STEPS = 600

_FLAT = "mobman.envs.mobile_manipulator:MobileManipulatorEnv"
_GOAL = "mobman.envs.mobile_manipulator:GoalConditionedMobileManipulatorEnv"
#: The native vector env of each entry point (``gym.make_vec``'s ``vector_entry_point``).
VECTOR_ENTRY_POINTS = {
    _FLAT: "mobman.envs.vector:MobileManipulatorVectorEnv",
    _GOAL: "mobman.envs.vector:GoalConditionedMobileManipulatorVectorEnv",
}

#: Registered ids: (entry point, keyword arguments).
ENV_IDS = {
    "mobman/Reach3R-v0": (_FLAT, {"robot": "paper_3r"}),
    "mobman/ReachRPR-v0": (_FLAT, {"robot": "rpr"}),
    "mobman/ReachDualArm-v0": (_FLAT, {"robot": "dual_arm"}),
    "mobman/Reach3RGoal-v0": (_GOAL, {"robot": "paper_3r"}),
    "mobman/PathFollow3R-v0": (_FLAT, {"robot": "paper_3r", "task": "path"}),
    "mobman/PathFollowDualArm-v0": (_FLAT, {"robot": "dual_arm", "task": "path"}),
}

#: Control steps before truncation of the path-following ids (60 s at dt = 0.05 s).
PATH_MAX_EPISODE_STEPS = 1200


def _register() -> None:
    for env_id, (entry_point, kwargs) in ENV_IDS.items():
        if env_id in registry:
            continue
        register(
            id=env_id,
            entry_point=entry_point,
            vector_entry_point=VECTOR_ENTRY_POINTS[entry_point],
            max_episode_steps=PATH_MAX_EPISODE_STEPS if kwargs.get("task") == "path" else MAX_EPISODE_STEPS,
            kwargs=dict(kwargs),
        )


_register()

from mobman.envs.mobile_manipulator import GoalConditionedMobileManipulatorEnv, MobileManipulatorEnv  # noqa: E402
from mobman.envs.presets import dual_arm, get_robot, paper_3r, rpr  # noqa: E402
from mobman.envs.robot import Joint, Platform, RobotDescription  # noqa: E402

__all__ = [
    "ENV_IDS",
    "GoalConditionedMobileManipulatorEnv",
    "MAX_EPISODE_STEPS",
    "Joint",
    "MobileManipulatorEnv",
    "Platform",
    "RobotDescription",
    "dual_arm",
    "get_robot",
    "paper_3r",
    "rpr",
]

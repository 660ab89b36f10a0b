"""Small policies written against the shared kinematic model, for exercising the harness."""

from __future__ import annotations

import numpy as np

from mobman.envs.observation import decode


def pseudo_inverse(J: np.ndarray) -> np.ndarray:  # noqa: N803
    """Moore-Penrose inverse ``J^T (J J^T)^{-1}`` of a full-rank ``(2, n)`` ``J``; shape ``(n, 2)``."""
    return J.T @ np.linalg.inv(J @ J.T)


class PseudoInverseLaw:
    """Platform still, ``u_q = J^dagger k (p* - p_e)``, normalised by the bounds and clipped."""

    def __init__(self, env, gain: float = 1.0) -> None:
        self.robot = env.unwrapped.robot
        self.gain = float(gain)
        self.bounds = np.asarray(self.robot.input_bounds, dtype=float)

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        decoded = decode(observation, self.robot.n)
        J = self.robot.kinematics.jacobian(decoded.q, decoded.base_pose[2])
        u_e = self.gain * (np.asarray(decoded.goal) - np.asarray(decoded.ee_pos))
        u_q = pseudo_inverse(J) @ u_e
        action = np.zeros(self.robot.action_dim, dtype=np.float32)
        action[2:] = np.clip(u_q / self.bounds[2:], -1.0, 1.0)
        return action, state


class ScriptedModes(PseudoInverseLaw):
    """The pseudo-inverse law, reporting a fixed cycle of modes: e(10) t(e,m)(4) m(6) t(m,e)(4), repeated."""

    CYCLE = [("e", None)] * 10 + [("t", ("e", "m"))] * 4 + [("m", None)] * 6 + [("t", ("m", "e"))] * 4

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        action, _ = super().predict(observation)
        step = 0 if state is None or (episode_start is not None and bool(np.asarray(episode_start).any())) else state
        return action, step + 1

    def describe(self, state):
        mode, transition = self.CYCLE[(int(state) - 1) % len(self.CYCLE)]
        task_space = mode == "e" or (mode == "t" and transition[0] == "e")
        return [{"mode": mode, "task_space": task_space, "transition": transition}]


def make_pinv(env, **params):
    return PseudoInverseLaw(env, **params)


def make_scripted(env, **params):
    return ScriptedModes(env, **params)

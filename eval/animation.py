"""GIFs of an episode per policy, replayed from the env's ``rgb_array`` frames.

An animation builds the env and the policy, so it is made only from a
:class:`Replay`: the env and policies a user named on a command line
(``mobman-eval run``), never a results folder's ``run.json``, which is data
that anyone could have written.
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mobman.envs.ids import make_env
from mobman.eval.figures import instants
from mobman.eval.policies import build_policy, describer
from mobman.eval.storage import atomic_write_bytes

#: Frames of one animation at most (the episode is subsampled to fit).
ANIMATION_FRAMES = 60
#: Frame rate of the animations [1/s].
ANIMATION_FPS = 12


@dataclass(frozen=True)
class Replay:
    """What the animations may replay: an env and policies the user named on a command line.

    Never built from a results folder, whose ``run.json`` is data that anyone
    could have written; :func:`~mobman.eval.report.write_report` replays only these.

    Attributes
    ----------
    env_id, env_kwargs:
        The env of the run, as given on the command line.
    policies:
        The :class:`~mobman.eval.policies.PolicySpec` recipes given on the
        command line (matched to the folder's policies by label).
    """

    env_id: str
    env_kwargs: Mapping[str, Any] = field(default_factory=dict)
    policies: Sequence[Any] = ()


def record_animation(
    path: Path, env_id: str, env_kwargs: Mapping[str, Any], spec, condition, frames: int = ANIMATION_FRAMES
) -> Path:
    """Replay ``condition`` with the policy of ``spec`` and write a GIF of the env's ``rgb_array`` frames.

    This builds the env and the policy, so ``env_id``, ``env_kwargs`` and
    ``spec`` must come from the user's command line (a :class:`Replay`),
    never from a results folder.

    Raises
    ------
    ValueError
        If the env cannot render or the policy cannot be built.
    """
    import imageio.v3 as iio

    env = make_env(env_id, env_kwargs, render_mode="rgb_array")
    try:
        policy = build_policy(spec, env)
        describe = describer(policy)
        observation, _ = env.reset(seed=condition.seed, options=condition.reset_options())
        images = [env.render()]
        state, start = None, np.array([True])
        while True:
            action, state = policy.predict(observation, state=state, episode_start=start, deterministic=True)
            if describe is not None:
                describe(state)
            start = np.array([False])
            observation, _, terminated, truncated, _ = env.step(action)
            images.append(env.render())
            if terminated or truncated:
                break
    except ImportError as error:
        raise ValueError(f"the env cannot render rgb_array frames ({error})") from None
    finally:
        env.close()
    picks = instants(frames, len(images))
    clip = np.stack([np.asarray(images[k])[::2, ::2] for k in picks])
    buffer = io.BytesIO()
    iio.imwrite(buffer, clip, extension=".gif", duration=1000.0 / ANIMATION_FPS, loop=0)
    atomic_write_bytes(path, buffer.getvalue())
    return path

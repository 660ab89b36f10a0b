"""An env whose steps wait for a gate file, to hold a ``mobman-eval`` run mid-episode from a test.

Importing this module registers :data:`GATED_ID`; a command line names it as
``tests.eval.gated_env:mobman-test/GatedReach3R-v0``, so that spawned worker
processes register it too.  The gate is the folder named by the environment
variable :data:`GATE_VARIABLE`: each process that steps the env writes
``started-<pid>`` into it at its first step, and every step waits until the
file ``open`` exists there (at most :data:`MAX_WAIT` seconds, so that nothing
a failed test leaves behind runs for long).
"""

from __future__ import annotations

import os
import time
from pathlib import Path

from gymnasium.envs.registration import register, registry

from mobman.envs import MAX_EPISODE_STEPS, MobileManipulatorEnv

GATED_ID = "mobman-test/GatedReach3R-v0"
#: The id with its module, as a command line gives it.
GATED_MODULE_ID = f"{__name__}:{GATED_ID}"
GATE_VARIABLE = "MOBMAN_TEST_GATE"
#: Longest wait of one step for the gate [s].
MAX_WAIT = 60.0


class GatedEnv(MobileManipulatorEnv):
    """:class:`~mobman.envs.MobileManipulatorEnv` whose ``step`` waits for the gate to open."""

    def step(self, action):
        gate = os.environ.get(GATE_VARIABLE)
        if gate:
            started = Path(gate) / f"started-{os.getpid()}"
            if not started.exists():
                started.write_text("")
            deadline = time.monotonic() + MAX_WAIT
            while not (Path(gate) / "open").exists() and time.monotonic() < deadline:
                time.sleep(0.02)
        return super().step(action)


if GATED_ID not in registry:
    register(
        id=GATED_ID,
        entry_point=f"{__name__}:GatedEnv",
        max_episode_steps=MAX_EPISODE_STEPS,
        kwargs={"robot": "paper_3r"},
    )

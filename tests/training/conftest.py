"""Fixtures of the training tests: one torch thread, small fast runs."""

from __future__ import annotations

import pytest
import torch

#: Env kwargs of the fast tests: exact simulator, short episodes so that episodes end within a few hundred steps.
FAST_ENV_KWARGS = {"backend": "kinematic", "max_episode_steps": 50}

#: Small networks and early updates, so a few hundred steps exercise training.
FAST_HYPERPARAMS = {
    "ppo": {"n_steps": 64, "batch_size": 64, "n_epochs": 2, "policy_kwargs": "dict(net_arch=[32, 32])"},
    "sac": {"learning_starts": 100, "batch_size": 64, "buffer_size": 2000, "policy_kwargs": "dict(net_arch=[32, 32])"},
    "td3": {"learning_starts": 100, "batch_size": 64, "buffer_size": 2000, "policy_kwargs": "dict(net_arch=[32, 32])"},
    "tqc": {
        "learning_starts": 100,
        "batch_size": 64,
        "buffer_size": 2000,
        "policy_kwargs": "dict(net_arch=[32, 32], n_critics=2, n_quantiles=5)",
        "top_quantiles_to_drop_per_net": 1,
    },
    "her": {"learning_starts": 100, "batch_size": 64, "buffer_size": 2000, "policy_kwargs": "dict(net_arch=[32, 32])"},
}


@pytest.fixture(autouse=True)
def one_torch_thread():
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)

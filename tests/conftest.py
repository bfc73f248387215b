"""Shared pytest setup: repo root on sys.path, and slow/bench tests skipped unless asked for."""
import os
import sys

import pytest
import torch

# One thread per test process: the models here are small, and a second thread on a busy 2-core
# machine slows torch down several-fold instead of speeding it up.
torch.set_num_threads(1)

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: learning checks, minutes each (run with -m slow)")
    config.addinivalue_line("markers", "bench: speed/outcome benchmarks (run with -m bench)")


def pytest_collection_modifyitems(config, items):
    if config.option.markexpr:  # the user chose what to run with -m
        return
    skip = pytest.mark.skip(reason="slow/bench: run with -m slow or -m bench")
    for item in items:
        if "slow" in item.keywords or "bench" in item.keywords:
            item.add_marker(skip)


@pytest.fixture
def eval_outcomes(monkeypatch):
    """Spies on VoxelMineEnv.step while the test runs. -> a function giving, over the episodes played so far
    on evaluation worlds, {task: {"SR", "SVR"}} from each episode's last step info (what the env recorded:
    the materials collected and whether the agent died), independently of any metrics helper."""
    import envs
    ends, step = [], envs.VoxelMineEnv.step

    def spy(self, action):
        out = step(self, action)
        if (out[2] or out[3]) and self.world_seed >= envs.EVAL_WORLDS_START:
            ends.append(out[4])
        return out

    monkeypatch.setattr(envs.VoxelMineEnv, "step", spy)

    def outcomes():
        assert ends, "no episode was played on an evaluation world"
        return {t: {"SR": sum(t in e["collected_at"] for e in ends) / len(ends),
                    "SVR": sum(not e["died"] for e in ends) / len(ends)} for t in envs.VOXELMINE_TASKS}
    return outcomes

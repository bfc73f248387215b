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

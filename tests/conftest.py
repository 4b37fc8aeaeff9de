"""Shared test helpers."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# The slowest files, slowest first (seconds of test time on 2 cores, 2026-12-14). `make test`
# hands whole files to two workers in collection order (--dist loadfile --no-loadscope-reorder),
# so starting these first keeps one of them from beginning last on a worker while the other
# worker idles. The remaining files follow in their usual order.
SLOW_FILES_FIRST = (
    "test_benchmarks.py",  # 344 s
    "test_pretrain_learning.py",  # 286 s
    "test_pretrain.py",  # 94 s
    "test_probe.py",  # 84 s
    "test_notebooks.py",  # 69 s
)


def pytest_collection_modifyitems(items):
    rank = {name: i for i, name in enumerate(SLOW_FILES_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: files keep their order inside


@pytest.fixture
def run_on_two_cpu_devices():
    """``run(args, timeout=300, **env) -> stdout``: ``python *args`` in the repository root,
    in a fresh process with two host CPU devices (the flag must be set before JAX starts);
    fails the test, showing the output's tails, unless the process exits 0."""

    def run(args, timeout: int = 300, **extra_env) -> str:
        env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2",
                   JAX_PLATFORMS="cpu", **extra_env)
        proc = subprocess.run([sys.executable, *args], cwd=REPO, env=env, capture_output=True,
                              text=True, timeout=timeout)
        assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
        return proc.stdout

    return run

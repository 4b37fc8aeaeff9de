"""Shared test helpers."""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
import sys
import tempfile
import time

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# The scripts of experiments/ and its subfolders import each other as top-level modules; the
# tests import them so.
for _folder in ("experiments", "experiments/benchmarks", "experiments/analysis"):
    sys.path.insert(0, os.path.join(REPO, _folder))
import compile_report  # noqa: E402
CACHE_DIR = pytest.StashKey[str]()
# LLVM's level-1 pipeline for the CPU programs of the tests: 15-35% less compile time than the
# default for the tiny env's reset, the trainer's init and its update, and a few per cent more
# run time. Compiling is most of the suite's time on 2 cores.
# One thread per program run and per compile: `make test`'s two workers already keep both cores
# busy, and a process's thread pools, each as large as the machine, only wait on each other's
# threads there (two test files side by side: 8-15% less wall time, 5-8% less CPU time).
TEST_XLA_FLAGS = ("--xla_backend_optimization_level=1", "--xla_cpu_multi_thread_eigen=false",
                  "--xla_cpu_parallel_codegen_split_count=1")

# The slowest files, slowest first (seconds of test time on 2 cores). `make test`
# hands whole files to two workers in collection order (--dist loadfile --no-loadscope-reorder),
# so starting these first keeps one of them from beginning last on a worker while the other
# worker idles. The remaining files follow in their usual order. The notebooks come after the
# learning test, whose compiled training step the pretraining notebook loads from the cache.
SLOW_FILES_FIRST = (
    "test_benchmarks.py",  # 320 s
    "test_pretrain_learning.py",  # 130 s
    "test_distributed.py",  # 150 s (two processes)
    "test_notebooks.py",  # 330 s (two notebooks)
    "test_notebook_objectnav.py",  # 50 s
    "test_pretrain.py",  # 100 s
    "test_env.py",  # 90 s
    "test_explorer.py",  # 60 s
    "test_probe.py",  # 60 s
)


# ECL_JAX_COMPILE_REPORT=PATH: each test process appends a JSON line per test to PATH, with the
# seconds its JAX programs spent compiling, tracing and lowering (jax.monitoring's events; a
# process the test starts is not counted). `python experiments/analysis/compile_report.py PATH` sums it.
_compile_totals: dict = {}


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    """With ``ECL_JAX_COMPILE_REPORT`` set: the test's (setup, call and teardown) wall time and
    its compile totals, one JSON line per test."""
    path = os.environ.get(compile_report.ENV_VAR)
    if not path:
        yield
        return
    before, start = dict(_compile_totals), time.perf_counter()
    yield
    compile_report.append_row(path, item.nodeid, time.perf_counter() - start, before, _compile_totals)


def with_test_xla_flags(flags: str = "") -> str:
    """``flags`` (an ``XLA_FLAGS`` value) with :data:`TEST_XLA_FLAGS` added where it does not
    set them itself."""
    extra = [f for f in TEST_XLA_FLAGS if f.split("=")[0] not in flags]
    return " ".join([flags, *extra]).strip()


def pytest_configure(config):
    """The test processes' XLA settings. :data:`TEST_XLA_FLAGS` go into ``XLA_FLAGS`` (read
    when JAX starts its CPU backend; ones the user set are kept), and one persistent XLA
    compilation cache serves every process of a test run: the xdist workers, the notebook
    kernels and the scripts the tests start inherit both, so a program that one of them
    compiled (the tiny env, networks and training step appear in several files) is loaded by
    the others. Compiling is most of the suite's time on 2 cores. The cache folder is new for
    each run and removed after it; a JAX_COMPILATION_CACHE_DIR already set is kept."""
    global _compile_totals
    os.environ["XLA_FLAGS"] = with_test_xla_flags(os.environ.get("XLA_FLAGS", ""))
    if os.environ.get(compile_report.ENV_VAR):
        _compile_totals = compile_report.start_counting()
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return                      # the user's, or this run's (an xdist worker inherits it)
    path = tempfile.mkdtemp(prefix="ecl_jax_test_xla_cache_")
    os.environ["JAX_COMPILATION_CACHE_DIR"] = path
    config.stash[CACHE_DIR] = path
    if "jax" in sys.modules:        # imported before this hook (by a plugin): set it there too
        sys.modules["jax"].config.update("jax_compilation_cache_dir", path)


def pytest_unconfigure(config):
    path = config.stash.get(CACHE_DIR, None)
    if path:
        shutil.rmtree(path, ignore_errors=True)


# Files whose tests compile far longer than their programs run: their programs are compiled with
# most XLA optimisations off (``jax_disable_most_optimizations``), 10-45% less test time each in a
# whole-suite run with and without.
# Not the files whose programs run long (the learning tests, the env's full episodes, the
# notebooks), which the setting slows.
QUICK_COMPILE_FILES = (
    "test_benchmarks.py", "test_models.py", "test_perception.py", "test_planning.py", "test_ppo.py",
    "test_pretrain.py", "test_render.py", "test_render_camera.py", "test_rl_loop.py", "test_scenes.py", "test_tools.py",
    "test_mapping_wrapper.py", "test_recognition.py", "test_distributed.py", "test_explorer.py", "test_discriminator.py",
    "test_losses.py", "test_mapping.py", "test_probe.py",
)


@contextlib.contextmanager
def most_optimizations_off(off: bool = True):
    """XLA's most optimisations off (``off``) or on inside the block; the setting is put back after it."""
    import jax

    old = jax.config.values["jax_disable_most_optimizations"]
    jax.config.update("jax_disable_most_optimizations", off)
    try:
        yield
    finally:
        jax.config.update("jax_disable_most_optimizations", old)


@pytest.fixture(scope="module", autouse=True)
def quick_compiles_for_compile_bound_files(request):
    """:data:`QUICK_COMPILE_FILES` compile with most XLA optimisations off; put back after each."""
    if request.path.name not in QUICK_COMPILE_FILES:
        yield
        return
    with most_optimizations_off():
        yield


@pytest.fixture
def quick_compiles():
    """Most XLA optimisations off for one test, in a file whose other tests run long programs
    (not one of :data:`QUICK_COMPILE_FILES`)."""
    with most_optimizations_off():
        yield


@pytest.fixture
def optimized_compiles():
    """XLA's optimisations on for one test of a :data:`QUICK_COMPILE_FILES` file whose programs
    another file compiles with them on: the test loads them from the run's compilation cache
    (or compiles them for the other), one compile in the suite instead of two. JAX's in-memory
    caches are emptied first: the eager ops and small programs that build scenes and episodes, if
    this process compiled them with the optimisations off, give the scene's constants other last
    bits (the switch is not part of JAX's in-memory cache key), and the programs holding them
    would then miss the other file's entries in the compilation cache."""
    import jax

    jax.clear_caches()
    with most_optimizations_off(False):
        yield


def pytest_collection_modifyitems(items):
    rank = {name: i for i, name in enumerate(SLOW_FILES_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: files keep their order inside


@pytest.fixture
def run_on_two_cpu_devices():
    """``run(args, timeout=300, **env) -> stdout``: ``python *args`` in the repository root,
    in a fresh process with two host CPU devices (the flag must be set before JAX starts);
    fails the test, showing the output's tails, unless the process exits 0."""

    def run(args, timeout: int = 300, **extra_env) -> str:
        env = dict(os.environ, XLA_FLAGS=with_test_xla_flags("--xla_force_host_platform_device_count=2"),
                   JAX_PLATFORMS="cpu", **extra_env)
        proc = subprocess.run([sys.executable, *args], cwd=REPO, env=env, capture_output=True,
                              text=True, timeout=timeout)
        assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
        return proc.stdout

    return run

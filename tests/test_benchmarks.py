"""Smoke tests of ``experiments/benchmark.py``: each suite runs end to end at a toy size
(4 envs, 16x16 frames, one scene, one-step rollouts, ``--min-time=0``), writes its ``--json``
rows, and every speed figure in them is finite and positive.

The figures themselves are meaningless here; what is tested is that the suites run, print
their goal rows first and keep the rows' columns (they are pasted into BENCHMARKS.md).
"""

from __future__ import annotations

import json
import math

import jax
import pytest

import benchmark  # experiments/benchmark.py (tests/conftest.py puts experiments/ on the path)
from conftest import most_optimizations_off

TOY = {"batch": "4", "res": "16x16", "steps": "1", "scenes": "1"}


@pytest.fixture(scope="module", autouse=True)
def shared_compile_cache():
    """These programs run a few steps, so compiling is nearly all of their time: this file is one
    of conftest.py's QUICK_COMPILE_FILES (most XLA optimisations off), and the suites share the
    programs they have in common (the same env's reset and rollout) through the run's persistent
    compilation cache (conftest.py's folder), which keeps every program of this module however
    quick to compile. The settings are put back after this module."""
    settings = {"jax_persistent_cache_min_compile_time_secs": 0.0,
                "jax_persistent_cache_min_entry_size_bytes": 0}
    old = {name: jax.config.values[name] for name in settings}
    for name, value in settings.items():
        jax.config.update(name, value)
    yield
    for name, value in old.items():
        jax.config.update(name, value)


def run_suite(tmp_path, suite: str, *flags: str) -> dict:
    out = tmp_path / f"{suite}.json"
    assert benchmark.main([f"--suite={suite}", "--min-time=0", f"--json={out}", *flags]) == 0
    result = json.loads(out.read_text())
    assert result["suite"] == suite and result["rows"], result
    return result


def assert_speeds(row: dict, keys) -> None:
    for key in keys:
        value = row[key]
        assert isinstance(value, float) and math.isfinite(value) and value > 0, (key, value)


def test_env_suite(tmp_path):
    result = run_suite(tmp_path, "env", f"--env-batches={TOY['batch']}", f"--env-res={TOY['res']}",
                       f"--env-steps={TOY['steps']}", f"--env-scenes={TOY['scenes']}")
    (row,) = result["rows"]
    assert list(row) == ["batch", "res", "env_steps_per_s", "render_frames_per_s"]
    assert (row["batch"], row["res"]) == (4, "16x16")
    assert_speeds(row, ["env_steps_per_s", "render_frames_per_s"])


def test_mapping_suite_prints_the_goal_pair_first(tmp_path, capsys):
    from ecl_jax.mapping.config import MapConfig

    # The default map size, as the agent suite's: the two share the mapped env's reset program.
    # The neighbour queries on one of the final clouds: the brute force over a whole cloud (8,192
    # slots) takes seconds a call here, and it runs three times.
    result = run_suite(tmp_path, "mapping", f"--map-batches={TOY['batch']}", f"--map-res={TOY['res']}",
                       f"--map-steps={TOY['steps']}", f"--map-scenes={TOY['scenes']}", "--map-knn-batch=1")
    (row,) = result["rows"]
    assert list(row) == ["batch", "res", "map", "env_steps_per_s", "mapped_steps_per_s", "overhead",
                         "map_updates_per_s", "segment_per_s", "map2d_per_s", "map3d_per_s", "knn_grid_per_s",
                         "cloud_points", "knn_certified", "knn_brute_per_s", "knn_grid_equals_brute"]
    assert_speeds(row, ["env_steps_per_s", "mapped_steps_per_s", "map_updates_per_s", "segment_per_s",
                        "map2d_per_s", "map3d_per_s", "knn_grid_per_s", "knn_brute_per_s"])
    assert math.isfinite(row["overhead"]) and row["overhead"] > -1.0
    assert (row["batch"], row["res"], row["map"], row["knn_grid_equals_brute"]) == (4, "16x16", MapConfig().size, True)
    lines = capsys.readouterr().out.splitlines()
    first = [i for i, line in enumerate(lines) if "steps/s" in line or "_per_s=" in line]
    assert "env alone" in lines[first[0]] and "mapping adds" in lines[first[1]], lines
    assert "map_updates_per_s=" in lines[first[2]], lines


def test_agent_suite_prints_the_agent_beside_env_alone_first(tmp_path, capsys):
    """The agent, then the same-run reference that ``--agent-reference-option`` asks for. Here
    the agent's options already hold the reference's setting (no check before STOP), so that
    the reference's program is the agent's, loaded from the compilation cache rather than
    compiled a second time: what is tested is that the reference is timed and reported."""
    result = run_suite(tmp_path, "agent", f"--agent-batches={TOY['batch']}", f"--agent-res={TOY['res']}",
                       f"--agent-steps={TOY['steps']}", f"--agent-scenes={TOY['scenes']}",
                       "--agent-option=verify_max_depth=2.5", "--agent-option=verify_goal_pixels=0",
                       "--agent-reference-option=verify_goal_pixels=0")
    (row,) = result["rows"]
    assert list(row) == ["batch", "res", "agent", "segmenter", "preset", "map_size", "agent_steps_per_s", "reference_options",
                         "reference_agent_steps_per_s", "env_mapping_steps_per_s", "env_steps_per_s",
                         "mapping_overhead", "geodesic_ms_per_batch_call"]
    assert row["reference_options"] == "verify_goal_pixels=0"
    assert_speeds(row, ["agent_steps_per_s", "reference_agent_steps_per_s", "env_mapping_steps_per_s",
                        "env_steps_per_s", "geodesic_ms_per_batch_call"])
    lines = [line for line in capsys.readouterr().out.splitlines() if "steps/s" in line]
    assert "env alone" in lines[0] and "beside env alone" in lines[1], lines
    assert "with {'verify_goal_pixels': 0}" in lines[2] and "env+maps" in lines[3], lines


def test_ppo_suite(tmp_path):
    # Rollouts as long as the env suite's steps: the env-alone program is that suite's. ResNet-10:
    # half the layers of the default ResNet-18 to compile, once, in bfloat16 (the cast path;
    # float32 is every other trainer test's).
    result = run_suite(tmp_path, "ppo", f"--ppo-envs={TOY['batch']}", f"--ppo-res={TOY['res']}",
                       f"--ppo-rollout={TOY['steps']}", f"--ppo-scenes={TOY['scenes']}", "--ppo-resnet=resnet10", "--ppo-width=8",
                       "--ppo-epochs=1", "--ppo-minibatches=1", "--ppo-updates=1", "--ppo-dtype=bfloat16")
    rows = result["rows"]
    assert [row["dtype"] for row in rows] == ["bfloat16"]
    for row in rows:
        assert row["resnet"] == "resnet10/w8"
        assert list(row) == ["envs", "res", "resnet", "dtype", "epochs", "train_frames_per_s", "env_frames_per_s",
                             "update_s", "loss"]
        assert_speeds(row, ["train_frames_per_s", "env_frames_per_s", "update_s"])


def test_pretrain_suite(tmp_path, optimized_compiles):
    """The tiny preset's update as tests/test_pretrain_learning.py trains it (its batch, frames,
    network and PPO passes, XLA's optimisations on as there): the trainer's two programs are
    that test's, compiled once in a run of the suite and loaded from the cache by the other."""
    from ecl_jax.pretrain import tiny_config

    tiny = tiny_config()
    result = run_suite(tmp_path, "pretrain", "--pretrain-preset=tiny", f"--pretrain-envs={tiny.ppo.num_envs}",
                       f"--pretrain-res={tiny.env.height}x{tiny.env.width}", f"--pretrain-width={tiny.model.width}",
                       f"--pretrain-scenes={tiny.env.num_scenes}", f"--pretrain-rollout={tiny.ppo.rollout_length}",
                       f"--pretrain-epochs={tiny.ppo.num_epochs}", f"--pretrain-minibatches={tiny.ppo.num_minibatches}",
                       f"--pretrain-segmenter={tiny.env.segmenter}", "--pretrain-updates=1")
    (row,) = result["rows"]
    assert (row["envs"], row["res"], row["encoder"]) == (8, "16x16", "resnet18/w8")
    assert_speeds(row, ["train_fps", "env_fps", "explore_env_fps", "update_s", "s_819k", "compile_s"])
    assert math.isfinite(row["loss"])


def test_scatter_suite(tmp_path):
    result = run_suite(tmp_path, "scatter", "--scatter-batch=2", "--scatter-updates=64", "--scatter-cells=300",
                       "--scatter-distinct=10")
    rows = result["rows"]
    assert [(r["pattern"], r["dtype"]) for r in rows] == [
        (p, d) for p in ("clustered", "spread") for d in ("uint8", "int32", "float32")]
    for row in rows:
        assert (row["batch"], row["updates"], row["cells"]) == (2, 64, 300)
        assert_speeds(row, ["ms", "gupdates_per_s"])
    with pytest.raises(ValueError, match="--scatter-distinct=400: must be > 0 and <= --scatter-cells=300"):
        benchmark.main(["--suite=scatter", "--scatter-cells=300", "--scatter-distinct=400"])


def test_scaling_suite(tmp_path, capsys):
    """The scaling suite's row on this process's one device, at the tiny preset with 8 envs:
    the pretrain suite's config, so after that test the suite times the same env and trainer
    (bench_common.pretrain_trainer), traced and compiled once in this process; alone, the
    trainer of tests/test_pretrain_learning.py (XLA's optimisations on as there and in the
    pretrain suite; JAX's in-memory caches kept, unlike ``optimized_compiles``), loaded from the
    run's compilation cache. Several devices are the trainers' tests' (test_ppo.py,
    test_pretrain.py and test_distributed.py train on two); here the suite's row is tested,
    whose efficiency is 1 by definition on one device."""
    with most_optimizations_off(False):
        result = run_suite(tmp_path, "scaling", "--scaling-devices=1", "--scaling-tiny",
                           "--scaling-envs-per-device=8", "--scaling-updates=1")
    (row,) = result["rows"]
    assert list(row) == ["devices", "envs", "frames_per_s", "efficiency", "params_identical"]
    assert (row["devices"], row["envs"], row["efficiency"], row["params_identical"]) == (1, 8, 1.0, True)
    assert_speeds(row, ["frames_per_s"])
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("scaling ")]
    assert lines and lines[0].startswith("scaling 1 device(s), 8 envs") and "efficiency 100%" in lines[0], lines

"""The developer tools of ``experiments/``: the device profiler's trace and HLO readers
(``profile_mapping.py``), the M2D pixel-write variants (``m2d_variants.py``), which must
write exactly what the library writes, the test suite's compile report
(``ECL_JAX_COMPILE_REPORT``, ``compile_report.py``), a quiet start of the package and its
launchers, and the paired comparison of evaluation runs (``compare.py``) with its bootstrap
intervals."""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import compare
import compile_report
import m2d_variants  # experiments/ (tests/conftest.py puts it on the path)
import profile_mapping
import stop_frames
from ecl_jax import cli
from ecl_jax.mapping import map2d
from ecl_jax.mapping.config import MapConfig
from ecl_jax.render.camera import Camera


def test_profile_reads_op_times_sources_and_large_copies(tmp_path):
    def program(x):
        return jnp.cumsum(jnp.sin(x) * 2.0, axis=0)  # the line the ops must point to

    x = jnp.linspace(0.0, 1.0, 1 << 16).reshape(256, 256)
    compiled = jax.jit(program).lower(x).compile()
    sources = profile_mapping.op_sources(compiled.as_text())
    line = program.__code__.co_firstlineno + 1
    assert any(src.startswith(f"test_tools.py:{line}") for src in sources.values()), sources

    with jax.profiler.trace(str(tmp_path)):
        for _ in range(2):
            jax.block_until_ready(compiled(x))
    times = profile_mapping.device_op_times(str(tmp_path))
    assert times and all(ns >= 0 for ns in times.values()) and sum(times.values()) > 0
    assert set(times) & set(sources), (times, sources)  # the trace names the HLO's ops

    hlo = "\n".join(["  %copy.1 = u8[1024,912,912,15]{3,2,1,0} copy(%p.0)",
                     "  %copy.2 = f32[2,3]{1,0} copy(%p.1)",
                     "  %fusion.3 = u8[1024,912,912]{2,1,0} fusion(%copy.1), kind=kLoop"])
    assert profile_mapping.large_copies(hlo, 64e6) == [hlo.splitlines()[0].strip()]

    # An in-place update writes its update, not the buffer it returns: a fusion rooted at one.
    fused = "\n".join(["%fused_computation.1 (param_0: u8[4,100], param_1: u8[4,10]) -> u8[4,100] {",
                       "  %param_0 = u8[4,100]{1,0} parameter(0)",
                       "  %param_1 = u8[4,10]{1,0} parameter(1)",
                       "  %c = s32[] constant(0)",
                       "  ROOT %dynamic-update-slice.1 = u8[4,100]{1,0} dynamic-update-slice(%param_0, %param_1, %c, %c)",
                       "}", "",
                       "ENTRY %main (p: u8[4,100], q: u8[4,10]) -> u8[4,100] {",
                       "  %p = u8[4,100]{1,0} parameter(0)",
                       "  %q = u8[4,10]{1,0} parameter(1)",
                       "  %add.2 = u8[4,100]{1,0} add(%p, %p)",
                       "  %slice.3 = u8[4,10]{1,0} slice(%add.2), slice={[0:4], [0:10]}",
                       "  %reduce.4 = u8[4]{0} reduce(%add.2, %c.5), dimensions={1}, to_apply=%max",
                       "  ROOT %fusion.1 = u8[4,100]{1,0} fusion(%add.2, %q), kind=kLoop, calls=%fused_computation.1",
                       "}"])
    written = profile_mapping.op_output_bytes(fused)
    assert written["fusion.1"] == 40 and written["add.2"] == 400
    traffic = profile_mapping.op_traffic(fused)
    assert traffic["fusion.1"] == (40, 40)     # the update read; the buffer updated in place is not
    assert traffic["add.2"] == (800, 400)      # each operand, up to the output's size
    assert traffic["slice.3"] == (40, 40)      # a slice reads what it makes
    assert traffic["reduce.4"] == (400, 4)     # a reduction reads all of its input


@pytest.mark.parametrize("variant", ["split", "int32", "every_pixel", "every_pixel_split", "every_pixel_int32"])
def test_pixel_write_variants_write_what_the_library_writes(variant):
    """A wall 1.2 m ahead and a floor: most pixels share their cell with the pixel above or to
    the left (the writes the library drops, the ``every_pixel`` variants make); peaked random class
    probabilities."""
    camera = Camera(height=24, width=32)
    cfg = MapConfig(size=256)
    rng = np.random.default_rng(0)
    rows = np.arange(camera.height)[:, None] * np.ones((1, camera.width))
    depth = np.where(rows < 14, 1.2, 1.2 - 0.05 * (rows - 13)).astype(np.float32)
    depth[:, :5] = camera.max_depth  # some columns see nothing
    probs = rng.dirichlet(np.full(cfg.num_classes + 1, 0.2), (camera.height, camera.width)).astype(np.float32)
    pose = jnp.array([0.3, -0.2, 0.7], jnp.float32)
    n = map2d.view_window(camera, cfg)
    start = jnp.array([60, 70], jnp.int32)
    win = jnp.asarray(rng.integers(0, 256, (n, n, cfg.num_channels)) * (rng.random((n, n, 1)) < 0.1), jnp.uint8)
    args = (win, start, jnp.asarray(depth), jnp.asarray(probs), pose, camera, cfg)
    ref = jax.jit(lambda *a: m2d_variants.LIB(*a, camera, cfg))(*args[:5])
    out = jax.jit(lambda *a: m2d_variants.make_variant(variant)(*a, camera, cfg))(*args[:5])
    assert int(jnp.sum(ref != win)) > 20  # the frame wrote something
    np.testing.assert_array_equal(np.asarray(out), np.asarray(ref))


def test_compile_report_counts_each_tests_programs(tmp_path):
    """A test process with ECL_JAX_COMPILE_REPORT set writes one row per test (here through
    tests/conftest.py loaded as a plugin), and compile_report.py sums them."""
    (tmp_path / "test_two.py").write_text(
        "import jax, jax.numpy as jnp\n"
        "def test_compiles():\n    jax.jit(lambda x: jnp.sin(x) * 2)(jnp.ones(3)).block_until_ready()\n"
        "def test_plain():\n    assert 1 + 1 == 2\n")
    report = tmp_path / "report.jsonl"
    tests_dir = os.path.dirname(os.path.abspath(__file__))
    env = dict(os.environ, ECL_JAX_COMPILE_REPORT=str(report), PYTHONPATH=tests_dir, JAX_PLATFORMS="cpu")
    env.pop("JAX_COMPILATION_CACHE_DIR", None)                 # the child makes and removes its own
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-p", "conftest",
                           "test_two.py"], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    rows = {row["test"].split("::")[-1]: row for row in compile_report.read_report(str(report))}
    assert set(rows) == {"test_compiles", "test_plain"}
    assert rows["test_compiles"]["programs"] >= 1 and rows["test_compiles"]["compile_s"] > 0
    assert rows["test_plain"]["programs"] == 0 and rows["test_plain"]["wall_s"] >= 0
    text = compile_report.format_report(list(rows.values()), top=1)
    assert text.startswith("2 tests,") and "| test_two.py | 2 |" in text
    assert compile_report.main([str(report), "--top=2"]) == 0
    (tmp_path / "bad.jsonl").write_text('{"test": "t"}\n')
    with pytest.raises(ValueError, match="bad.jsonl:1: not a compile-report row"):
        compile_report.read_report(str(tmp_path / "bad.jsonl"))


def test_stop_frames_tables_score_hand_built_frames():
    """Four 32 x 32 frames with goal category 0, each with 16 goal labels in the corner block:
    0 a good frame (in the region, a real instance, 0.8 m), 1 the labels at 1.5 m, 2 another
    object far from the labels (only the whole-view share refuses it), 3 another object beside
    them (every share margin refuses it). Counted by hand below."""
    from ecl_jax.perception.segmenter import BACKGROUND
    from ecl_jax.scenes.classes import OBJECT_CATEGORIES

    labels = np.full((4, 32, 32), BACKGROUND, np.int32)
    labels[:, :4, :4] = 0
    labels[2, 20:, 20:] = 1                         # 144 pixels, > 8 px from the goal labels
    labels[3, :8, 4:12] = 1                         # 64 pixels touching them
    truth = np.full_like(labels, BACKGROUND)
    truth[0, :4, :4] = 0
    depth = np.full((4, 32, 32), 0.5, np.float32)
    depth[0], depth[1] = 0.8, 1.5
    frames = {"labels": labels, "truth": truth, "depth": depth, "goal": np.zeros(4, np.int32),
              "distance": np.array([0.5, 3.0, 3.0, 3.0]), "action": np.array([0, 1, 2, 0]),
              "episode": np.array([5, 5, 7, 7]), "t": np.array([9, 3, 4, 12]),
              "episodes": np.array([5, 7]), "success": np.array([1.0, 0.0])}
    rows = stop_frames.rule_table(frames, region_tolerance=1.0)
    assert rows[:2] == ["| depth limit m | share margin px | good frames confirmed | other frames confirmed |",
                        "|---|---|---|---|"]
    others = {"off": 2, "4": 1, "8": 1, "whole view": 0}  # frames 2, 3 below 1.5 m; frame 1 from 1.5 m on
    want = [f"| {limit:g} | {margin} | 1 / 1 | {n + (limit >= 1.5)} / 3 |"
            for limit in (0.8, 1.0, 1.2, 1.5, 2.0) for margin, n in others.items()]
    assert rows[2:] == want
    (line,) = stop_frames.failed_stops(frames)  # episode 5 succeeded: only frame 3's STOP is listed
    assert line == (f"episode 7 step 12: {OBJECT_CATEGORIES[0]}, 16 goal labels at a median 0.50 m, 0 true goal "
                    "pixels (no real instance); the labels lie on background 16")


def test_the_package_and_a_launcher_start_without_the_warp_import_lines():
    """MuJoCo's MJX prints ``Failed to import warp: ...`` and ``Failed to import mujoco_warp:
    ...`` when it is imported without NVIDIA Warp, which ecl_jax never uses. A launcher's
    ``--help`` (which imports the package, the simulator, MJX and brax) prints neither line;
    MJX itself still loads, and knows Warp is missing."""
    repo = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=repo)
    launcher_help = ("import runpy, sys\n"
                     "sys.argv = ['eval_objectnav.py', '--help']\n"
                     "try:\n    runpy.run_path('experiments/eval_objectnav.py', run_name='__main__')\n"
                     "except SystemExit:\n    pass\n"
                     "import mujoco.mjx.warp as w\nprint('warp installed:', w.WARP_INSTALLED)\n")
    proc = subprocess.run([sys.executable, "-c", launcher_help], cwd=repo, env=env, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "--agent" in proc.stdout and "warp installed: " in proc.stdout
    assert "Failed to import" not in proc.stdout + proc.stderr


def test_bootstrap_intervals_cover_a_known_proportion_at_the_nominal_rate():
    """Seeded simulation: runs of 200 Bernoulli(0.3) episodes; the 90% interval of the SR must
    hold 0.3 in about 90% of them, and the paired interval of a known difference likewise."""
    from ecl_jax.sim.metrics import bootstrap_interval, paired_difference

    rng = np.random.default_rng(0)
    trials, n = 250, 200
    covered = paired_covered = 0
    for t in range(trials):
        a = (rng.uniform(size=n) < 0.3).astype(float)
        lo, hi = bootstrap_interval(a, confidence=0.9, resamples=500, seed=t)
        covered += lo <= 0.3 <= hi
        b = np.maximum(a, rng.uniform(size=n) < 0.2)  # b succeeds where a does, and in 20% of the rest
        _, lo, hi = paired_difference(a, b, confidence=0.9, resamples=500, seed=t)
        paired_covered += lo <= 0.7 * 0.2 <= hi
    sigma = np.sqrt(0.9 * 0.1 / trials)  # of a coverage estimate over this many runs
    assert abs(covered / trials - 0.9) < 3 * sigma + 0.02, covered / trials
    assert abs(paired_covered / trials - 0.9) < 3 * sigma + 0.02, paired_covered / trials


def _fake_run(directory, agent, success, spl, goal=None, pool="abc", total=None, length_shift=0.0):
    """An eval run of the first len(success) episodes of a set of ``total`` (default: as many)."""

    os.makedirs(directory)
    n = len(success)
    with open(os.path.join(directory, "results.json"), "w") as f:
        json.dump({"agent": agent, "segmenter": "persistent", "pool": pool}, f)
    np.savez(os.path.join(directory, "episodes.npz"), episode=np.arange(n), goal=np.zeros(n) if goal is None else goal,
             optimal_length=np.linspace(3, 9, total or n)[:n] + length_shift, success=np.asarray(success, float), spl=np.asarray(spl, float))
    return str(directory)


def test_compare_pairs_runs_on_the_same_episodes_and_refuses_others(tmp_path, capsys):
    a = _fake_run(tmp_path / "fbe_paper", "fbe_paper", [1, 0, 0, 1, 0, 0, 1, 0], [0.5, 0, 0, 0.8, 0, 0, 0.4, 0])
    b = _fake_run(tmp_path / "fbe", "fbe", [1, 1, 0, 1, 1, 0, 1, 0], [0.6, 0.5, 0, 0.8, 0.7, 0, 0.4, 0])
    assert compare.main([a, b, "--resamples=500"]) == 0
    out = capsys.readouterr().out
    assert "| fbe_paper | fbe_paper | persistent | 37.5 (" in out          # 3 of 8
    assert "| fbe | fbe_paper | +25.0 (" in out and "| 2 | 0 |" in out       # 2 episodes won, none lost
    table = compare.compare([compare.load_run(a), compare.load_run(b)], resamples=500)
    assert table["differences"][0]["SPL"][0] == pytest.approx(100 * (0.1 + 0.5 + 0.7) / 8)
    other = _fake_run(tmp_path / "other", "fbe", [1] * 8, [1] * 8, goal=np.arange(8) % 6)
    assert cli.run(compare.main, [a, other]) == 2
    assert "did not play the same episodes: goal differs" in capsys.readouterr().err
    assert cli.run(compare.main, [a, _fake_run(tmp_path / "pool", "fbe", [1] * 8, [1] * 8, pool="xyz")]) == 2
    # Shortest paths from another GPU model differ in float32's last bits: they still pair; a
    # centimetre does not.
    assert compare.main([a, _fake_run(tmp_path / "h200", "fbe", [1] * 8, [1] * 8, length_shift=7.6e-6), "--resamples=50"]) == 0
    assert cli.run(compare.main, [a, _fake_run(tmp_path / "cm", "fbe", [1] * 8, [1] * 8, length_shift=0.01)]) == 2
    assert "optimal_length differs (8 against 8 episodes)" in capsys.readouterr().err
    # --common: a run of the first 5 episodes pairs with the 8-episode runs on those 5.
    first = _fake_run(tmp_path / "first5", "explorer", [1, 1, 1, 1, 1], [1] * 5, total=8)
    assert cli.run(compare.main, [a, first]) == 2
    assert "episode differs (8 against 5 episodes)" in capsys.readouterr().err
    assert compare.main([a, first, "--common", "--resamples=500"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("5 episodes") and "| first5 | fbe_paper | +60.0 (" in out    # 2 of 5 against 5 of 5
    # A run cut off before its last batch (eval_objectnav.py's partial save) pairs the same way,
    # and its rows say so.
    cut = _fake_run(tmp_path / "cut", "ecl", [1, 1, 1, 1, 1], [1] * 5, total=8)
    (pathlib.Path(cut) / "results.json").write_text(json.dumps(
        {"agent": "ecl", "segmenter": "persistent", "pool": "abc", "partial": True, "episodes": 5, "episodes_asked": 8}))
    assert compare.main([a, cut, "--common", "--resamples=500"]) == 0
    assert "| cut (partial: 5 of 8 episodes) | fbe_paper | +60.0 (" in capsys.readouterr().out
    with pytest.raises(ValueError, match="not an eval_objectnav.py run directory"):
        compare.load_run(str(tmp_path))

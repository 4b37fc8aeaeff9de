"""ECL pretraining end to end on the real env (CPU, small): E2-CL + BA + GC learn, the run
logs, checkpoints and exports both encoders, its curves plot, and the R_V diagnostic and the
linear probe read what it saved."""

from __future__ import annotations

import json
import shutil

import jax
import numpy as np
import pytest

from ecl_jax.pretrain import (build_env, checkpoint_encoders, export_encoders, load_encoders,
                              load_metrics, plot_curves, read_encoders, summarize_runs,
                              tiny_config, train)
from ecl_jax.pretrain.report import format_summary

from conftest import most_optimizations_off


@pytest.fixture(scope="module")
def coverage_rgbd_rollout():
    """``(env, start state, [16 states])``: 3 envs of the tiny config with both optional switches
    (``ecl.coverage_reward=0.5``, ``env.rgbd``), each switch's test reading its own fields: one
    reset and one step program for the two, compiled with most XLA optimisations off."""
    from ecl_jax.rl.configs import override_config
    from ecl_jax.sim import motion

    env = build_env(override_config(tiny_config(), {"ecl.coverage_reward": 0.5, "env.rgbd": True}))
    with most_optimizations_off():
        reset, step = jax.jit(jax.vmap(env.reset)), jax.jit(jax.vmap(env.step))
        state = start = reset(jax.random.split(jax.random.key(0), 3))
        states = []
        for a in [motion.MOVE_FORWARD, motion.TURN_LEFT, motion.TURN_LEFT, motion.MOVE_FORWARD] * 4:
            state = step(state, np.full(3, a, np.int32))
            states.append(state)
    return env, start, states


def test_coverage_reward_pays_the_newly_seen_floor(coverage_rgbd_rollout):
    """The optional coverage term (not in the paper): reward = coverage_reward x the floor
    the step's frame saw first (the explored_area gain, less the start frame's), 0 by default;
    a negative weight is refused."""
    from ecl_jax.pretrain.env import ExplorationEnv

    env, start, states = coverage_rgbd_rollout
    rewards = np.stack([np.asarray(s.reward) for s in states])
    gains = np.stack([np.asarray(s.metrics["explored_area"]) for s in states])
    # The metric's first step also counts the start frame; the reward pays only the new cells.
    first_frame = np.asarray(start.info["area"])
    assert first_frame.min() > 0
    np.testing.assert_allclose(rewards[0], 0.5 * (gains[0] - first_frame), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(rewards[1:], 0.5 * gains[1:], rtol=1e-5, atol=1e-6)
    assert gains.min() >= 0 and gains[1:].sum() > 0.5
    # The defaults are the paper's reward-free exploration; a negative weight is refused.
    assert tiny_config().ecl.coverage_reward == 0.0
    with pytest.raises(ValueError, match="coverage_reward=-0.1"):
        ExplorationEnv(env.env, env.segmenter, coverage_reward=-0.1)


def test_rgbd_env_keeps_each_frames_depth_for_f_theta(coverage_rgbd_rollout):
    """``env.rgbd`` (not in the paper): every frame also carries its z-depth as uint8 over
    [0, max_depth], the rendered depth's own rounding; F_theta's input is RGB then depth."""
    from ecl_jax.pretrain.network import encoder_input

    env, _, states = coverage_rgbd_rollout
    assert env.observation_size["depth"] == env.observation_size["rgb"][:2] + (1,)
    for state in states:
        metres = np.asarray(state.pipeline_state.obs["depth"], np.float64)      # [B, H, W, 1]
        expected = np.round(np.clip(metres / env.camera.max_depth, 0, 1) * 255).astype(np.uint8)
        depth = np.asarray(state.obs["depth"])
        assert depth.dtype == np.uint8
        assert np.abs(depth.astype(int) - expected).max() <= 1       # float32 rounding at .5
        assert np.mean(depth == expected) > 0.99 and depth.std() > 5
        frames = np.asarray(encoder_input(state.obs))
        np.testing.assert_array_equal(frames[..., :3], state.obs["rgb"])
        np.testing.assert_array_equal(frames[..., 3:], depth)
    assert tiny_config().env.rgbd is False                                # RGB only by default


def test_tiny_run_learns_logs_and_exports(tmp_path, capsys):
    cfg = tiny_config()                       # 16x16, 8 envs x 16 steps, 40 updates
    env = build_env(cfg)
    result = train(cfg, str(tmp_path / "e2cl"), env)
    assert result.update == cfg.ppo.num_updates
    rows = load_metrics(str(tmp_path / "e2cl"))
    assert [r["update"] for r in rows] == list(range(1, cfg.ppo.num_updates + 1))
    last = rows[-8:]
    mean = lambda k: float(np.mean([r[k] for r in last]))
    # BA: above always guessing the most frequent action; GC: far above picking at random.
    assert mean("aux/ba_acc") > mean("aux/ba_majority") + 0.05, [r["aux/ba_acc"] for r in last]
    assert mean("aux/retrieval_top1") > 2.5 * mean("aux/retrieval_chance")
    assert rows[-1]["aux/ce"] < rows[0]["aux/ce"] and rows[-1]["aux/ecl"] < rows[0]["aux/ecl"]
    for key in ("reward/rv", "reward/ra", "loss/policy", "ppo/approx_kl", "perf/steps_per_sec",
                "aux/retrieval_top1_g2v"):
        assert all(np.isfinite(r[key]) for r in rows), key
    # Area explored per episode: positive and below the scene's navigable floor.
    ended = [r for r in rows if r["episode/count"] > 0]
    assert ended and all(0 < r["episode/explored_area"] for r in ended)
    floor = float(np.asarray(env.base.pool.navigation.navigable).sum()) * 0.05 ** 2
    assert max(r["episode/explored_area"] for r in ended) <= floor + 1e-3
    # Both encoders load by path and reproduce the trained network.
    enc = load_encoders(str(tmp_path / "e2cl" / "encoders"))
    f_theta, variables = enc["f_theta"]
    rgb = np.zeros((2, cfg.env.height, cfg.env.width, 3), np.float32)
    params = jax.device_get(result.state.params)
    np.testing.assert_allclose(f_theta.apply(variables, rgb),
                               f_theta.apply({"params": params["params"]["f_theta"]}, rgb))
    assert enc["f_phi"][0].features == tuple(cfg.model.pointnet)
    # The latest checkpoint gives the same encoders (read in memory, or exported to disk).
    update, ckpt_cfg, from_ckpt = checkpoint_encoders(str(tmp_path / "e2cl"))
    assert update == cfg.ppo.num_updates and ckpt_cfg.to_dict() == cfg.to_dict()
    assert export_encoders(str(tmp_path / "e2cl"), str(tmp_path / "exported")) == update
    exported = load_encoders(str(tmp_path / "exported"))
    for name in ("f_theta", "f_phi"):
        assert from_ckpt[name][0] == enc[name][0] == exported[name][0], name
        for other in (from_ckpt, exported):
            jax.tree.map(np.testing.assert_array_equal, other[name][1], enc[name][1])
    with pytest.raises(ValueError, match="no checkpoint"):
        checkpoint_encoders(str(tmp_path))
    # Either kind of directory reads back with the run's config.
    for path, want_update in ((tmp_path / "e2cl", update), (tmp_path / "exported", None)):
        read_update, read_cfg, read = read_encoders(path)
        assert read_update == want_update and read_cfg.to_dict() == cfg.to_dict(), path
        jax.tree.map(np.testing.assert_array_equal, read["f_theta"][1], enc["f_theta"][1])
    (tmp_path / "exported" / "config.json").unlink()
    with pytest.raises(ValueError, match="no config saved"):
        read_encoders(tmp_path / "exported")
    with pytest.raises(ValueError, match="neither an encoders directory"):
        read_encoders(tmp_path)
    # Summary and curves.
    summary = summarize_runs({"e2cl": str(tmp_path / "e2cl")}, cfg)
    json.dumps(summary)
    assert summary["runs"]["e2cl"]["frames"] == 8 * 16 * cfg.ppo.num_updates
    assert "| e2cl |" in format_summary(summary)
    plot_curves({"e2cl": str(tmp_path / "e2cl")}, str(tmp_path / "curves.png"))
    assert (tmp_path / "curves.png").stat().st_size > 10_000
    import plot_pretrain                                                  # labels may hold "="

    assert plot_pretrain.main([f"E2-CL, c = 0={tmp_path / 'e2cl'}", f"--out={tmp_path / 'cli.png'}"]) == 0
    assert (tmp_path / "cli.png").stat().st_size > 10_000
    # The R_V-by-move diagnostic reads the trained F_theta (and refuses one of another shape).
    import rv_by_action

    encoders = str(tmp_path / "e2cl" / "encoders")
    tables = {}
    # The by-move table's walk (2 envs x 64 steps) is the scripted policies' episode (2 x the
    # 64-step episode): one compiled rollout serves both.
    for name, extra in (("initial", ["--policies="]),
                        ("trained", [f"--encoders={encoders}", "--policies=walk,spin,bounce", "--episodes=2",
                                     f"--areas={tmp_path / 'walk_areas.json'}"])):
        assert rv_by_action.main(["--preset=tiny", "--frames=128", "--rollouts=64", *extra]) == 0
        out = capsys.readouterr().out.splitlines()
        row = [line for line in out if line.startswith("| 64 |")]
        tables[name] = [float(v) for v in row[0].split("|")[3:6] if v.strip() != "nan"]
        assert tables[name] and all(np.isfinite(tables[name])), row
        assert 0.0 <= float(row[0].split("|")[-2]) <= 1.0, row              # confusable share
    assert tables["initial"] != tables["trained"]
    # Scripted policies: spinning never moves forward nor collides; both see some floor and
    # score a finite R_Exp.
    rows = {line.split("|")[1].strip(): line.split("|")[2:-1]
            for line in out if line.startswith(("| walk |", "| spin |", "| bounce |"))}
    policy = {name: [float(v) for v in row[:6]] for name, row in rows.items()}
    # The last column pairs each episode with the walk's from the same start: its mean is the
    # difference of the two areas.
    assert rows["walk"][-1].strip() == "", rows
    diff, se = (float(v) for v in rows["bounce"][-1].split("±"))
    assert abs(diff - (policy["bounce"][0] - policy["walk"][0])) < 0.02 and se >= 0, rows
    area, rv, ra, r_exp, forward, collisions = policy["spin"]
    assert forward == 0.0 and collisions == 0.0 and area > 0 and np.isfinite(r_exp), policy
    assert policy["bounce"][4] > 0.2 and policy["bounce"][0] > 0, policy
    assert abs(r_exp - (rv + ra)) < 2e-3, policy
    saved = json.loads((tmp_path / "walk_areas.json").read_text())
    assert sorted(saved["area_per_episode"]) == ["bounce", "spin", "walk"]
    assert abs(np.mean(saved["area_per_episode"]["walk"]) - policy["walk"][0]) < 0.01, saved
    # The run's own pi_theta (latest checkpoint) is scored, also with no scripted policy.
    # Without a by-move table (--rollouts=) only the policies' table is printed. Paired against
    # the walk saved above (the checkpoint's config is this one: the same starts).
    walk_areas = f"--walk-areas={tmp_path / 'walk_areas.json'}"
    assert rv_by_action.main(["--preset=tiny", "--rollouts=", "--episodes=2", "--policies=", walk_areas,
                              f"--checkpoint={tmp_path / 'e2cl'}", f"--areas={tmp_path / 'learned.json'}"]) == 0
    out = capsys.readouterr().out.splitlines()
    learned = [line for line in out if line.startswith("| learned |")]
    assert not [line for line in out if line.startswith(("| walk |", "| T |", "| 64 |"))], out
    area, rv, ra, r_exp, forward, collisions = (float(v) for v in learned[0].split("|")[2:8])
    assert area > 0 and np.isfinite(r_exp) and 0 <= forward <= 1 and collisions >= 0, learned
    diff, se = (float(v) for v in learned[0].split("|")[-2].split("±"))
    assert abs(diff - (area - policy["walk"][0])) < 0.02 and se >= 0, learned
    assert list(json.loads((tmp_path / "learned.json").read_text())["area_per_episode"]) == ["learned"]
    # A saved walk pairs only with the same starts, and only a file that holds a walk.
    with pytest.raises(ValueError, match="seed=0 there, 1 here"):
        rv_by_action.main(["--preset=tiny", "--seed=1", "--rollouts=", "--policies=", walk_areas])
    with pytest.raises(ValueError, match="holding the walk"):
        rv_by_action.main(["--preset=tiny", "--rollouts=", f"--walk-areas={tmp_path / 'learned.json'}"])
    # A run trained on neither R_V nor R_A (coverage only, or the random walk) is still
    # scored on the paper's R_Exp under its F_theta.
    from ecl_jax.pretrain import make_network
    from ecl_jax.rl.configs import override_config
    from ecl_jax.rl.ppo import Transition

    # The rollouts' shape of the policies scored above (2 episodes cut into T-step chunks), whose
    # reward program these switches leave the same: it is loaded from the compilation cache.
    t = cfg.ppo.rollout_length
    b = 2 * (cfg.env.max_steps // t)
    rollout = Transition(obs={"rgb": np.zeros((t, b, cfg.env.height, cfg.env.width, 3), np.uint8),
                              "aug_seed": np.arange(t * b, dtype=np.uint32).reshape(t, b)},
                         action=np.ones((t, b), np.int32), log_prob=None, value=None, reward=None,
                         done=None, truncation=None, action_mask=None,
                         reset=np.zeros((t, b), bool), aux=None)
    for switches in ({"ecl.use_rv": False, "ecl.use_ra": False, "ecl.coverage_reward": 1.0},
                     {"ecl.explore": "random"}):
        run_cfg = override_config(cfg, switches)
        terms = rv_by_action.policy_reward_fn(run_cfg, make_network(run_cfg, (cfg.env.height, cfg.env.width)))(
            params, rollout)
        assert set(terms) == {"rv", "ra"} and all(np.isfinite(v).all() for v in terms.values())
    with pytest.raises(ValueError, match="--checkpoint"):
        rv_by_action.main(["--preset=tiny", f"--checkpoint={tmp_path}"])
    with pytest.raises(ValueError, match="--rollouts"):
        rv_by_action.main(["--preset=tiny", "--rollouts=16,0"])
    with pytest.raises(ValueError, match="--policies"):
        rv_by_action.main(["--preset=tiny", "--policies=walk,fly"])
    with pytest.raises(ValueError, match="--encoders"):
        rv_by_action.main(["--preset=tiny", "--frames=64", "--rollouts=16", f"--encoders={encoders}",
                           "--config.model.width=4"])
    # The linear probe scores the trained F_theta next to a freshly initialised one, on frames
    # of held-out test scenes.
    import probe_encoder

    result_json = tmp_path / "probe.json"
    # A run directory stands for its latest checkpoint's F_theta: here the same as the export.
    assert probe_encoder.main([f"--encoders=trained={encoders},checkpoint={tmp_path / 'e2cl'}", "--envs=4",
                               "--steps=32", "--stride=2", "--eval-scenes=2", f"--json={result_json}"]) == 0
    out = capsys.readouterr().out.splitlines()
    maps = {line.split("|")[1].strip(): float(line.split("|")[2]) for line in out
            if line.startswith(("| random init |", "| trained |", "| checkpoint |"))}
    assert set(maps) == {"random init", "trained", "checkpoint"}, out
    assert all(0 < v <= 1 for v in maps.values()) and maps["checkpoint"] == maps["trained"], out
    saved = json.loads(result_json.read_text())["results"]
    assert [r["encoder"] for r in saved] == ["random init", "trained", "checkpoint"]
    with pytest.raises(SystemExit):                                        # neither kind of directory
        probe_encoder.main([f"--encoders=trained={tmp_path}"])
    assert "neither an encoders directory" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        probe_encoder.main(["--encoders=trained"])                         # no PATH
    with pytest.raises(SystemExit):
        probe_encoder.main([f"--encoders=trained={encoders}", "--frames-policy=fly"])
    assert "--frames-policy" in capsys.readouterr().err
    other = tmp_path / "other_encoders"
    shutil.copytree(encoders, other)
    saved_cfg = json.loads((other / "config.json").read_text())
    saved_cfg["env"]["height"] *= 2
    (other / "config.json").write_text(json.dumps(saved_cfg))
    with pytest.raises(SystemExit):                                        # frames of another size
        probe_encoder.main([f"--encoders=trained={encoders},other={other}"])
    assert "different frame sizes" in capsys.readouterr().err

"""Training loop: exact resume, checkpoint checks, logs, NaN guard, multi-host start-up."""

import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ecl_jax.models import ActorCritic, FlatEncoder
from ecl_jax.rl import Trainer, default_config, maybe_initialize_distributed
from ecl_jax.rl.checkpoint import Checkpointer, export_params, keys_to_data, params_in_float32, read_latest
from ecl_jax.rl.train_loop import NonFiniteError, check_finite, run
from ecl_jax.rl.toy_envs import TMaze


def tiny_config(num_updates=4):
    """The toy run (TMaze): 4 updates, as tests/test_distributed.py's two processes and their
    one-process reference train it, whose compiled update the tests here load from the cache."""
    cfg = default_config()
    cfg.ppo.num_envs = 8
    cfg.ppo.rollout_length = 8
    cfg.ppo.num_minibatches = 2
    cfg.ppo.num_epochs = 2
    cfg.ppo.num_updates = num_updates
    cfg.ppo.lr = 1e-3
    cfg.ppo.lr_schedule = "linear"
    cfg.run.checkpoint_every = 2
    cfg.run.max_to_keep = 2
    cfg.run.progress_bar = False
    return cfg


def tiny_net(core_size=8):
    return ActorCritic(TMaze.num_actions, FlatEncoder((16,)), core_size=core_size)


def _leaves(state):
    return [np.asarray(x) for x in jax.tree.leaves(keys_to_data(state))]


def test_kill_and_resume_is_bitwise(tmp_path):
    cfg, env, net = tiny_config(), TMaze(3), tiny_net()
    full = run(cfg, tmp_path / "full", env, net)
    first = run(cfg, tmp_path / "resumed", env, net, stop_at_update=3)
    assert first.update == 3
    assert sorted(os.listdir(tmp_path / "resumed" / "checkpoints")) == ["2", "3"]
    resumed = run(cfg, tmp_path / "resumed", env, net)
    assert resumed.update == full.update == 4 and int(resumed.state.update) == 4
    a, b = _leaves(full.state), _leaves(resumed.state)
    assert len(a) == len(b)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)          # params, optimiser, RNG, env states
    assert full.metrics == resumed.metrics
    # The last k = 2 checkpoints are kept; logs continue across the restart.
    assert sorted(os.listdir(tmp_path / "resumed" / "checkpoints")) == ["3", "4"]
    rows = [json.loads(line) for line in open(tmp_path / "resumed" / "metrics.jsonl")]
    assert [r["update"] for r in rows] == [1, 2, 3, 4]
    assert rows[-1]["env_steps"] == 4 * 8 * 8 and "perf/steps_per_sec" in rows[-1]
    assert {"loss/policy", "loss/value", "loss/entropy", "reward/env", "grad_norm"} <= set(rows[0])
    assert os.listdir(tmp_path / "resumed" / "tb")
    # Tools read the latest checkpoint without a target: its step, config and params as saved.
    step, saved_cfg, saved = read_latest(tmp_path / "full" / "checkpoints")
    assert step == 4 and saved_cfg["trainer"]["ppo"]["lr"] == cfg.ppo.lr
    with pytest.raises(ValueError, match="no checkpoint in"):
        read_latest(tmp_path / "full" / "tb")
    # A params-only copy (to evaluate elsewhere) reads back the same params and config.
    assert export_params(tmp_path / "full" / "checkpoints", tmp_path / "slim") == 4
    step, slim_cfg, slim = read_latest(tmp_path / "slim")
    assert step == 4 and slim_cfg == saved_cfg and set(slim) == {"params"}
    for tree in (saved, slim):
        for x, y in zip(jax.tree.leaves(tree["params"]), jax.tree.leaves(full.state.params)):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    with pytest.raises(ValueError, match="already holds"):
        export_params(tmp_path / "full" / "checkpoints", tmp_path / "slim")
    # In half precision (a checkpoint kept in the repository): the float32 params rounded to
    # float16, widened back to float32 when the agents load them.
    assert export_params(tmp_path / "full" / "checkpoints", tmp_path / "half", dtype="float16") == 4
    _, half_cfg, half = read_latest(tmp_path / "half")
    assert half_cfg == saved_cfg
    widened = params_in_float32(half["params"])
    for x, y, z in zip(jax.tree.leaves(half["params"]), jax.tree.leaves(widened), jax.tree.leaves(full.state.params)):
        assert np.asarray(x).dtype == np.float16 and np.asarray(y).dtype == np.float32
        np.testing.assert_array_equal(np.asarray(y), np.asarray(z).astype(np.float16).astype(np.float32))
    with pytest.raises(ValueError, match="dtype='bfloat16': must be one of float32, float16"):
        export_params(tmp_path / "full" / "checkpoints", tmp_path / "bf16", dtype="bfloat16")


def test_mismatched_checkpoint_fails_loudly(tmp_path):
    # The toy run of test_kill_and_resume_is_bitwise: its compiled update is loaded from the cache.
    cfg, env = tiny_config(), TMaze(3)
    run(cfg, tmp_path, env, tiny_net())
    ckpt_dir = tmp_path / "checkpoints"
    other = tiny_config()
    other.ppo.lr = 5e-4
    with pytest.raises(ValueError, match=r"config does not match[\s\S]*ppo.lr: checkpoint=0.001"):
        run(other, tmp_path, env, tiny_net())
    # A different network: same config, another tree.
    bigger = Trainer(cfg, env, tiny_net(core_size=16))
    target = bigger.init(jax.random.key(0))
    latest = cfg.ppo.num_updates
    with pytest.raises(ValueError, match=r"state tree does not match[\s\S]*\(8, 16\)"):
        Checkpointer(ckpt_dir, cfg).restore(latest, target)
    # Extra (e.g. env) config is saved and compared too.
    with pytest.raises(ValueError, match=r"env.length: checkpoint='<missing>', config=3"):
        Checkpointer(ckpt_dir, cfg, extra_config={"env": {"length": 3}}).restore(latest, target)


def test_zero_size_arrays_round_trip(tmp_path):
    """A state holding zero-size arrays (a map without observation counts, batched too), which
    orbax will not write, restores bitwise into its template; read_latest gives None there, and
    a template wanting values at such a path is refused."""
    from ecl_jax.mapping import MapConfig, init_map2d

    cfg = tiny_config()
    m = init_map2d(MapConfig(size=16, count_observations=False))
    m = m.replace(cells=jax.random.randint(jax.random.key(1), m.cells.shape, 0, 255).astype(m.cells.dtype))
    state = {"map": m, "batched": jnp.zeros((4, 0, 0), jnp.uint8), "key": jax.random.key(3), "w": jnp.arange(5.0)}
    assert m.counts.shape == (0, 0)
    ckpt = Checkpointer(tmp_path / "checkpoints", cfg)
    ckpt.save(1, state)
    ckpt.wait()
    template = jax.tree.map(jnp.zeros_like, keys_to_data(state))
    template["key"] = jax.random.key(0)
    restored = ckpt.restore(1, template)
    assert jax.tree.structure(restored) == jax.tree.structure(state)
    for x, y in zip(_leaves(restored), _leaves(state)):
        assert x.shape == y.shape and x.dtype == y.dtype
        np.testing.assert_array_equal(x, y)
    _, _, saved = read_latest(tmp_path / "checkpoints")
    assert saved["batched"] is None and saved["map"]["counts"] is None
    np.testing.assert_array_equal(saved["map"]["cells"], m.cells)
    counted = dict(template, map=template["map"].replace(counts=jnp.zeros((16, 16), jnp.uint8)))
    with pytest.raises(ValueError, match="map/counts: missing from checkpoint"):
        ckpt.restore(1, counted)
    ckpt.close()


def test_nan_stops_run_after_last_good_checkpoint(tmp_path):
    def poisoned(params, batch):
        first = jax.tree.leaves(params)[0]
        bad = jnp.where(batch["update"] >= 3, jnp.nan, 0.0) * jnp.sum(first)
        return bad, {}

    cfg = tiny_config(num_updates=6)
    with pytest.raises(NonFiniteError) as err:
        run(cfg, tmp_path, TMaze(3), tiny_net(), aux_loss_fn=poisoned)
    msg = str(err.value)
    assert msg.startswith("update 4: non-finite")
    assert "loss/aux=nan" in msg and "grad_norm=nan" in msg
    assert "last good checkpoint: update 2" in msg
    ckpt = Checkpointer(tmp_path / "checkpoints", cfg)
    assert ckpt.all_steps() == [2]
    state = ckpt.restore(2, Trainer(cfg, TMaze(3), tiny_net()).init(jax.random.key(0)))
    assert all(np.all(np.isfinite(x)) for x in jax.tree.leaves(state.params))


def _rows(workdir):
    return [json.loads(line) for line in open(workdir / "metrics.jsonl")]


# orbax's failed read of the cut files can leave a callback for its closed event loop.
@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_workdir_stale_log_corrupt_checkpoint_finished_run_and_extension(tmp_path, capsys):
    """A new run cuts another run's stale log instead of appending to it; an unreadable latest
    checkpoint is set aside and the run goes on from the one before it; a finished run says
    so; raising num_updates passes the resume check at a constant learning rate, and is refused
    for a decaying one, as is a count below the checkpoint's."""
    import glob

    from ecl_jax.rl.train_loop import check_resume

    env, net = TMaze(3), tiny_net()
    cfg = tiny_config(num_updates=4)
    cfg.ppo.lr_schedule = "constant"
    work = tmp_path / "run"
    work.mkdir()
    stale = [{"update": u, "env_steps": u, "loss/total": -1.0} for u in range(1, 8)]   # killed before a checkpoint
    (work / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in stale) + '{"update": 8, "los')
    first = run(cfg, work, env, net)
    rows = _rows(work)
    assert [r["update"] for r in rows] == [1, 2, 3, 4] and all(r["loss/total"] != -1.0 for r in rows)
    assert "dropped 8 rows logged past update 0" in capsys.readouterr().out
    # Truncate every OCDBT data file of the latest checkpoint (tensorstore: OUT_OF_RANGE). Reads
    # go through the merged root files (state/d/), so a per-process copy alone may be cut unseen.
    for path in glob.glob(str(work / "checkpoints" / "4" / "state" / "**" / "d" / "*"), recursive=True):
        data = open(path, "rb").read()
        open(path, "wb").write(data[: len(data) // 2])
    with pytest.warns(UserWarning, match=r"checkpoints/4: its state.* cannot be read.*4\.corrupt; falling back to update 2"):
        again = run(cfg, work, env, net)
    assert again.update == 4 and sorted(os.listdir(work / "checkpoints")) == ["2", "4", "4.corrupt"]
    for x, y in zip(_leaves(first.state), _leaves(again.state)):
        np.testing.assert_array_equal(x, y)                    # updates 3 and 4 done again, bitwise
    assert [r["update"] for r in _rows(work)] == [1, 2, 3, 4]
    capsys.readouterr()
    assert run(cfg, work, env, net).update == 4
    assert "the run is finished (update 4 of ppo.num_updates=4)" in capsys.readouterr().out
    longer = tiny_config(num_updates=6)
    longer.ppo.lr_schedule = "constant"
    assert check_resume(longer, work) == 4                      # goes on from update 4 to 6
    decaying = tiny_config(num_updates=6)                       # linear: the rate spans num_updates
    with pytest.raises(ValueError, match=r"ppo.num_updates: checkpoint=4, config=6[\s\S]*cannot be extended"):
        check_resume(decaying, work)
    shorter = tiny_config(num_updates=2)
    shorter.ppo.lr_schedule = "constant"
    with pytest.raises(ValueError, match=r"trained 4 updates, more than ppo.num_updates=2"):
        run(shorter, work, env, net)


def test_check_finite():
    check_finite({"loss/policy": 1.0, "episode/return": float("nan")}, 1)   # not guarded
    with pytest.raises(NonFiniteError, match=r"update 7: non-finite reward/env=inf \(no chec"):
        check_finite({"reward/env": float("inf")}, 7)


def test_maybe_initialize_distributed(monkeypatch):
    for var in ("JAX_COORDINATOR_ADDRESS", "SLURM_NTASKS", "OMPI_COMM_WORLD_SIZE", "PMI_SIZE"):
        monkeypatch.delenv(var, raising=False)
    assert maybe_initialize_distributed() is False
    monkeypatch.setenv("JAX_COORDINATOR_ADDRESS", "localhost:1234")
    with pytest.raises(ValueError, match="JAX_NUM_PROCESSES"):
        maybe_initialize_distributed()

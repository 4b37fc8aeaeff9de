"""ECL pretraining, unit level (CPU, no rendering): windows, rewards, loss switches, encoder
checkpoints, one compile per epoch. A toy env whose frames encode their step stands in for
the renderer; tests/test_pretrain_learning.py runs the real env."""

from __future__ import annotations

import json
import pathlib
import textwrap

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import State

from ecl_jax.models import ActorCritic, FlatEncoder
from ecl_jax.pretrain import (augment, augment_batch, load_encoders, make_aux_loss_fn,
                              make_ecl_loss, make_intrinsic_reward_fn, make_network,
                              masked_ecl_loss, save_encoders, tiny_config, validate,
                              window_actions, window_index, window_valid)
from ecl_jax.pretrain.augment import AugmentConfig, color_jitter, crop_box, resized_crop, uniform_each
from ecl_jax.pretrain.config import PRESETS, explorer_config, get_preset
from ecl_jax.pretrain.env import ACTION_MASK, POINT_FEATURES, build_env, coarse_navigable_area
from ecl_jax.pretrain.network import E2CLNetwork
from ecl_jax.pretrain.objectives import gather_windows
from ecl_jax.rl import Trainer, losses
from ecl_jax.rl.configs import flatten, override_config
from ecl_jax.rl.ppo import Transition
from ecl_jax.sim import motion

SIZE, POINTS = 8, 4


class StepEnv:
    """Frames that say where they come from. ``rgb[..., 0]`` = step in the episode, ``[..., 1]``
    = the previous action + 1 (0 on an episode's first frame), ``[..., 2]`` a per-frame
    pattern; ``points[:, 0]`` = step, ``[:, 1]`` = previous action. Episodes last 3-8 steps
    and reset themselves into fresh ones (like ``AutoResetWrapper``); same observation,
    ``info`` and ``metrics`` layout as :class:`~ecl_jax.pretrain.env.ExplorationEnv`."""

    observation_size = {"rgb": (SIZE, SIZE, 3), "pose": (3,), "points": (POINTS, POINT_FEATURES),
                        "points_valid": (POINTS,), "aug_seed": ()}

    def _state(self, ps, action, done, reward_key):
        t, prev = ps["t"], ps["prev"]
        pattern = jax.random.randint(reward_key, (SIZE, SIZE), 0, 255)
        rgb = jnp.stack([jnp.full((SIZE, SIZE), t), jnp.full((SIZE, SIZE), prev + 1),
                         pattern], -1).astype(jnp.uint8)
        pts = jnp.zeros((POINTS, POINT_FEATURES)).at[:, 0].set(t).at[:, 1].set(prev)
        pts = pts.at[:, 2].set(jnp.arange(POINTS) * 0.1)
        obs = {"rgb": rgb, "pose": jnp.stack([0.25 * t, 0.0, 0.0]).astype(jnp.float32),
               "points": pts, "points_valid": jnp.ones(POINTS, bool),
               "aug_seed": jax.random.bits(reward_key, (), jnp.uint32)}
        metrics = {"explored_area": (action == motion.MOVE_FORWARD).astype(jnp.float32)}
        info = {"action_mask": jnp.asarray(ACTION_MASK), "truncation": done}
        return State(pipeline_state=ps, obs=obs, reward=jnp.zeros(()), done=done,
                     metrics=metrics, info=info)

    def _fresh(self, key):
        k_len, k_next = jax.random.split(key)
        return {"t": jnp.zeros((), jnp.int32), "prev": jnp.full((), -1, jnp.int32),
                "len": jax.random.randint(k_len, (), 3, 9), "key": k_next}

    def reset(self, rng):
        ps = self._fresh(rng)
        return self._state(ps, jnp.zeros((), jnp.int32), jnp.zeros(()), jax.random.fold_in(rng, 1))

    def step(self, state, action):
        ps = state.pipeline_state
        key, k_new, k_obs = jax.random.split(ps["key"], 3)
        t = ps["t"] + 1
        done = t >= ps["len"]
        moved = {"t": t, "prev": action.astype(jnp.int32), "len": ps["len"], "key": key}
        ps = jax.tree.map(lambda a, b: jnp.where(done, a, b), self._fresh(k_new), moved)
        return self._state(ps, action, done.astype(jnp.float32), k_obs)


def toy_config(**overrides):
    base = {"ppo.num_envs": 4, "ppo.rollout_length": 12, "ppo.num_minibatches": 1,
            "ppo.num_epochs": 1, "env.points_per_frame": POINTS, "env.height": SIZE,
            "env.width": SIZE, "ecl.rv_group_envs": 2, "model.stage_sizes": (1,),
            "model.width": 4, "model.num_groups": 2, "model.policy_hidden": (16,),
            "model.ba_hidden": (32,), "model.action_embed": (8, 8), "model.pointnet": (16, 16),
            "model.proj_hidden": 16, "model.embed_dim": 8}
    base.update(overrides)
    return override_config(tiny_config(), base)


def toy_rollout(t=12, b=4, key=0):
    """A ``Transition`` of random frames, actions and points (no env)."""
    k = jax.random.split(jax.random.key(key), 5)
    obs = {"rgb": jax.random.randint(k[0], (t, b, SIZE, SIZE, 3), 0, 256).astype(jnp.uint8),
           "pose": jax.random.normal(k[1], (t, b, 3)),
           "points": jax.random.normal(k[2], (t, b, POINTS, POINT_FEATURES)),
           "points_valid": jnp.ones((t, b, POINTS), bool),
           "aug_seed": jax.random.bits(k[3], (t, b), jnp.uint32)}
    action = jax.random.randint(k[4], (t, b), 1, 4)
    return Transition(obs=obs, action=action, log_prob=None, value=None, reward=None,
                      done=None, truncation=None, action_mask=None,
                      reset=jnp.zeros((t, b), bool), aux=None)


def init_params(net, obs, key=0):
    """The network's variables, initialised jitted: one program, not one per op of the network."""
    first = jax.tree.map(lambda x: x[0, :1], obs)
    return jax.jit(net.init)(jax.random.key(key), (), first, jnp.ones(1, bool))


# --------------------------------------------------------------------------------------------


def test_explorer_presets_are_the_results_runs_at_the_base_presets_frames():
    """``paper_explorer`` / ``small_explorer`` are the configs the RESULTS runs that out-cover
    the random walk were trained with (their saved config.json, seed apart), at the base
    preset's frames per update."""
    results = pathlib.Path(__file__).parents[1] / "docs/results/pretrain_rgbd"
    for base, saved in [("paper", "paper/rf_s1"), ("small", "rf_best_s1")]:
        cfg, base_cfg = get_preset(f"{base}_explorer"), get_preset(base)
        assert (cfg.ppo.num_envs * cfg.ppo.rollout_length
                == base_cfg.ppo.num_envs * base_cfg.ppo.rollout_length)
        assert cfg.env.rgbd and cfg.env.room_floors and cfg.ppo.num_updates == base_cfg.ppo.num_updates
        run = json.loads((results / saved / "config.json").read_text())
        mine = flatten(override_config(cfg, {"seed": 1}).to_dict())
        diff = {k: (mine[k], v) for k, v in flatten(run).items()
                if k != "run.progress_bar" and (list(mine[k]) if isinstance(mine[k], tuple) else mine[k]) != v}
        assert not diff, diff
    with pytest.raises(ValueError, match="ppo.num_envs"):
        explorer_config(override_config(get_preset("tiny"), {"ppo.rollout_length": 24}))


def test_config_validation_names_the_field():
    for preset in PRESETS:
        validate(get_preset(preset))
    with pytest.raises(ValueError, match="unknown preset 'huge'.*small"):
        get_preset("huge")
    for field, value in [("ecl.l", 16), ("ecl.explore", "curious"), ("ecl.rv_group_envs", 3),
                         ("env.area_cell", 0.12), ("model.resnet", "vgg"), ("model.dtype", "float16"),
                         ("ecl.rv_frame", "previous"), ("ecl.coverage_reward", -1.0),
                         ("env.texture_cell", -0.5), ("env.texture_contrast", 2.0), ("aug.hue", 0.7),
                         ("model.conv", "cudnn"), ("env.render_mode", "fast"), ("env.room_floors", "yes"),
                         ("env.rgbd", 1), ("ecl.alpha", float("inf")), ("ecl.tau", float("nan"))]:
        with pytest.raises(ValueError, match=field.replace(".", r"\.")):
            validate(override_config(tiny_config(), {field: value}))
    # Frames too small for F_theta's grid x grid pooling: tiny's small stem and two stages halve
    # a side once, so 3 pixels give 2 cells; the paper's ResNet-18 shrinks a side 32x.
    with pytest.raises(ValueError, match=r"env\.height=2: must be >= 3: F_theta \(resnet18, 2 stages, small stem\) "
                                         r"turns it into 1 feature cells, fewer than model\.grid=2"):
        validate(override_config(tiny_config(), {"env.height": 2}))
    validate(override_config(tiny_config(), {"env.height": 3, "env.width": 3}))
    with pytest.raises(ValueError, match=r"env\.width=32: must be >= 33: .*4 stages, small stem"):
        validate(override_config(get_preset("paper"), {"env.width": 32, "model.grid": 5}))


@pytest.mark.parametrize("stages, small", [(2, True), (4, False), (4, True)])
def test_feature_map_size_is_the_resnets(stages, small):
    from ecl_jax.models.resnet import ResNet, feature_map_size

    net = ResNet(stage_sizes=(1,) * stages, width=4, num_groups=1, small_stem=small, pool=False)
    for size in (1, 3, 17, 33, 64):
        out = jax.eval_shape(lambda x: net.init_with_output(jax.random.key(0), x)[0], jnp.zeros((1, size, size + 1, 3)))
        assert out.shape[1:3] == (feature_map_size(size, stages, small), feature_map_size(size + 1, stages, small))
    with pytest.raises(ValueError, match=r"ecl\.tau_v=-1\.0"):     # before any scene is built
        build_env(override_config(tiny_config(), {"ecl.tau_v": -1.0}))


def test_pretrain_launcher_refuses_bad_input_before_writing(tmp_path, capsys):
    """experiments/pretrain_ecl.py stops on a bad flag, preset, field or value before it
    creates the workdir (the learning test and the pretraining notebook run what it runs)."""
    import pretrain_ecl

    workdir = tmp_path / "run"
    for extra, error in ((["--config.ecl.tau_v=-1.0"], r"ecl\.tau_v=-1\.0: must be a number > 0"),
                         (["--config.ppo.num_envs=abc"], r"ppo\.num_envs='abc': must be of type int"),
                         (["--config.ecl.nope=1"], r"ecl\.nope: unknown config field"),
                         (["--preset=huge"], "unknown preset 'huge'")):
        with pytest.raises(ValueError, match=error):
            pretrain_ecl.main([f"--workdir={workdir}", "--preset=tiny", *extra])
    for extra, error in ((["--updates=3"], "unrecognised arguments: --updates=3"),
                         (["--run=walk"], "invalid choice: 'walk'")):
        with pytest.raises(SystemExit):
            pretrain_ecl.main([f"--workdir={workdir}", "--preset=tiny", *extra])
        assert error in capsys.readouterr().err
    assert not workdir.exists()


def test_refused_resume_leaves_config_json_as_it_was(tmp_path):
    """A workdir whose checkpoint has another config: pretrain_ecl.py refuses it before
    rewriting config.json, which still describes the checkpoints."""
    import pretrain_ecl

    from ecl_jax.rl.checkpoint import Checkpointer

    workdir = tmp_path / "run"
    saved = override_config(tiny_config(), {"ecl.tau_v": 0.05})
    ckpt = Checkpointer(workdir / "e2cl" / "checkpoints", saved)
    ckpt.save(20, {"params": jnp.zeros(3)})
    ckpt.close()
    (workdir / "config.json").write_text(json.dumps(saved.to_dict(), default=list))
    before = (workdir / "config.json").read_text()
    with pytest.raises(ValueError, match=r"config does not match the current config:\s+trainer\.ecl\.tau_v: "
                                         r"checkpoint=0\.05, config=0\.1"):
        pretrain_ecl.main([f"--workdir={workdir}", "--preset=tiny"])
    assert (workdir / "config.json").read_text() == before


def test_augment_identity_shapes_and_determinism():
    img = jax.random.uniform(jax.random.key(0), (12, 10, 3))
    ident = AugmentConfig(crop_scale=(1.0, 1.0), crop_ratio=(10 / 12, 10 / 12),
                          jitter_prob=0.0, gray_prob=0.0)
    np.testing.assert_allclose(augment(img, jax.random.key(1), ident), img, atol=1e-5)
    batch = (np.asarray(img)[None] * 255).astype(np.uint8).repeat(4, 0)
    keys = jax.random.split(jax.random.key(2), 4)
    out = jax.jit(augment_batch)(batch, keys)
    assert out.shape == (4, 12, 10, 3) and out.dtype == jnp.float32
    assert float(out.min()) >= 0.0 and float(out.max()) <= 1.0
    np.testing.assert_array_equal(out, jax.jit(augment_batch)(batch, keys))
    assert float(jnp.abs(out[0] - out[1]).mean()) > 1e-3     # different keys, different views


def test_augment_crops_depth_with_the_image_and_colours_rgb_only():
    """An RGB-D image (``env.rgbd``): its RGB gets exactly the RGB image's view, and its depth
    the same crop with no colour step (the crop-only view of the depth copied to 3 channels)."""
    k_img, k_depth, k_aug = jax.random.split(jax.random.key(3), 3)
    rgb = jax.random.uniform(k_img, (12, 10, 3))
    depth = jax.random.uniform(k_depth, (12, 10, 1))
    cfg = AugmentConfig(jitter_prob=1.0, gray_prob=1.0)          # every colour step taken
    crop_only = AugmentConfig(jitter_prob=0.0, gray_prob=0.0)
    for key in jax.random.split(k_aug, 3):
        view = augment(jnp.concatenate([rgb, depth], -1), key, cfg)
        assert view.shape == (12, 10, 4)
        np.testing.assert_allclose(view[..., :3], augment(rgb, key, cfg), atol=1e-6)
        cropped = augment(jnp.repeat(depth, 3, -1), key, crop_only)
        np.testing.assert_allclose(view[..., 3:], cropped[..., :1], atol=1e-6)
        assert float(jnp.abs(view[..., 3:] - depth).mean()) > 1e-3     # it was cropped


def test_rgbd_frames_reach_f_theta_the_policy_and_r_v():
    """With a depth image in the observation F_theta's first convolution reads 4 channels,
    and changing only the depth changes the policy's logits and R_V; one epoch of the full
    step runs on RGB-D frames."""
    from ecl_jax.pretrain.network import encoder_input

    cfg = toy_config(**{"ecl.rv_frame": "current"})
    net = make_network(cfg, (SIZE, SIZE))
    ro = toy_rollout()
    depth = jax.random.randint(jax.random.key(5), ro.obs["rgb"].shape[:-1] + (1,), 0, 256)
    obs = ro.obs | {"depth": depth.astype(jnp.uint8)}
    frames = encoder_input(obs)
    assert frames.shape[-1] == 4
    np.testing.assert_array_equal(frames[..., :3], obs["rgb"])
    np.testing.assert_array_equal(frames[..., 3:], obs["depth"])
    params = init_params(net, obs)
    kernels = [x for path, x in jax.tree_util.tree_flatten_with_path(params["params"]["f_theta"])[0]
               if x.ndim == 4]
    assert kernels[0].shape[2] == 4                              # the stem sees RGB-D
    other = obs | {"depth": (255 - obs["depth"]).astype(jnp.uint8)}
    # Jitted: one program each for both observations, not one per op of the network.
    logits = jax.jit(lambda o: net.apply(params, (), jax.tree.map(lambda x: x[0], o), jnp.zeros(4, bool))[1][0])
    assert float(jnp.abs(logits(obs) - logits(other)).max()) > 1e-4
    reward_fn = jax.jit(make_intrinsic_reward_fn(cfg, net, axis_name=None))
    rv = reward_fn(params, ro.replace(obs=obs))["rv"]
    assert float(jnp.abs(rv - reward_fn(params, ro.replace(obs=other))["rv"]).max()) > 1e-4

    class DepthStepEnv(StepEnv):
        def _state(self, ps, action, done, reward_key):
            state = super()._state(ps, action, done, reward_key)
            depth = jnp.full((SIZE, SIZE, 1), 10 * ps["t"], jnp.uint8)
            return state.replace(obs=state.obs | {"depth": depth})

    trainer = Trainer(cfg, DepthStepEnv(), net, aux_loss_fn=make_aux_loss_fn(cfg, net),
                      intrinsic_reward_fn=make_intrinsic_reward_fn(cfg, net))
    _, metrics = jax.jit(trainer.epoch_fn())(trainer.init(jax.random.key(0)))
    for key in ("reward/rv", "aux/ce", "aux/ecl", "loss/policy"):
        assert np.isfinite(float(metrics[key])), key


def test_augment_draws_one_scalar_per_key_of_its_documented_key_tree():
    """The batched draws are jax.random's own scalar draws, bit for bit: the random streams of
    every pretraining run do not depend on how the augmentation batches its hashes."""
    keys = jax.random.split(jax.random.key(5), 6)
    low, high = [0.0, -1.0, 0.3, 2.0, 0.0, 0.0], [1.0, 1.0, 0.9, 2.5, 1.0, 1.0]
    one_by_one = [jax.random.uniform(k, (), minval=lo, maxval=hi) for k, lo, hi in zip(keys, low, high)]
    np.testing.assert_array_equal(uniform_each(keys, low, high), np.stack(one_by_one))
    coins = jax.random.split(jax.random.key(6), 64)
    np.testing.assert_array_equal(uniform_each(coins, [0.0] * 64, [1.0] * 64) < 0.3,
                                  jax.vmap(lambda k: jax.random.bernoulli(k, 0.3))(coins))

    img = jax.random.uniform(jax.random.key(0), (12, 10, 3))
    key = jax.random.key(7)
    k_crop, k_jit, k_pj, k_pg = jax.random.split(key, 4)
    area, ratio, fy, fx = jax.random.split(k_crop, 4)
    cfg = AugmentConfig(jitter_prob=0.0, gray_prob=0.0)
    box = crop_box(
        jax.random.uniform(area, (), minval=cfg.crop_scale[0], maxval=cfg.crop_scale[1]),
        jax.random.uniform(ratio, (), minval=np.log(cfg.crop_ratio[0]), maxval=np.log(cfg.crop_ratio[1])),
        jax.random.uniform(fy, ()), jax.random.uniform(fx, ()), 12, 10)
    np.testing.assert_array_equal(augment(img, key, cfg), resized_crop(img, *box))
    cfg = AugmentConfig(crop_scale=(1.0, 1.0), crop_ratio=(10 / 12, 10 / 12), jitter_prob=1.0, gray_prob=0.0)
    kb, kc, ks, kh = jax.random.split(k_jit, 4)
    u = lambda k, r: jax.random.uniform(k, (), minval=1.0 - r, maxval=1.0 + r)
    jittered = color_jitter(
        resized_crop(img, 0.0, 0.0, 12.0, 10.0), u(kb, cfg.brightness), u(kc, cfg.contrast),
        u(ks, cfg.saturation), jax.random.uniform(kh, (), minval=-cfg.hue, maxval=cfg.hue))
    np.testing.assert_allclose(augment(img, key, cfg), jittered, atol=1e-6)


def test_windows_index_frames_and_mask_episode_ends():
    idx = window_index(6, 2, 1)
    np.testing.assert_array_equal(idx, [[0, 1, 2], [1, 2, 3], [2, 3, 4], [3, 4, 5]])
    np.testing.assert_array_equal(window_index(10, 4, 5), [[0, 1, 2, 3, 4], [5, 6, 7, 8, 9]])
    action = jnp.arange(6)[:, None] * 10                       # a_t = 10 t, one env
    np.testing.assert_array_equal(window_actions(action, idx)[:, 0], [[0, 10], [10, 20],
                                                                     [20, 30], [30, 40]])
    reset = jnp.asarray([1, 0, 0, 1, 0, 0], bool)[:, None]     # episodes open at t = 0, 3
    np.testing.assert_array_equal(window_valid(reset, idx)[:, 0], [True, False, False, True])


def test_ba_and_gc_windows_line_up_in_the_trainer():
    """Through the real trainer: frame t+1 of every valid window encodes the action taken at
    frame t; windows are valid exactly when their frames are consecutive steps of one episode;
    the points of a window come from the same frames."""
    t_len, l = 12, 4
    cfg = toy_config(**{"ppo.rollout_length": t_len})
    ba_idx, gc_idx = window_index(t_len, l, 1), window_index(t_len, l, l + 1)

    def check(params, batch):
        tr = batch["rollout"]
        prev = gather_windows(tr.obs["rgb"][:, :, 0, 0, 1].astype(jnp.int32), ba_idx)
        step = gather_windows(tr.obs["rgb"][:, :, 0, 0, 0].astype(jnp.int32), ba_idx)
        acts = window_actions(tr.action, ba_idx)
        valid = window_valid(tr.reset, ba_idx)
        consecutive = jnp.all(jnp.diff(step, axis=-1) == 1, axis=-1)
        wrong = jnp.where(valid[..., None], prev[..., 1:] != acts + 1, False)
        gc_step = gather_windows(tr.obs["points"][:, :, 0, 0].astype(jnp.int32), gc_idx)
        gc_rgb = gather_windows(tr.obs["rgb"][:, :, 0, 0, 0].astype(jnp.int32), gc_idx)
        metrics = {"label_mismatch": jnp.sum(wrong).astype(jnp.float32),
                   "valid_wrong": jnp.sum(valid != consecutive).astype(jnp.float32),
                   "valid_fraction": jnp.mean(valid.astype(jnp.float32)),
                   "gc_mismatch": jnp.sum(gc_step != gc_rgb).astype(jnp.float32)}
        return jnp.zeros(()), metrics

    net = ActorCritic(motion.NUM_ACTIONS, FlatEncoder((8,), keys=("pose",)), core_size=None)
    trainer = Trainer(cfg, StepEnv(), net, aux_loss_fn=check)
    state = trainer.init(jax.random.key(0))
    for _ in range(3):
        state, m = trainer.epoch(state)
        assert float(m["aux/label_mismatch"]) == 0.0
        assert float(m["aux/valid_wrong"]) == 0.0
        assert float(m["aux/gc_mismatch"]) == 0.0
        assert 0.1 < float(m["aux/valid_fraction"]) < 0.9        # episodes do cut windows


def test_rv_rises_with_distinct_frames_and_ra_with_distinct_actions():
    cfg = toy_config(**{"ecl.center_rewards": False})
    net = make_network(cfg, (SIZE, SIZE))
    ro = toy_rollout(t=8, b=2)                                   # one group of N = 16 frames
    params = init_params(net, ro.obs)
    colours = jax.random.randint(jax.random.key(5), (8, 2, 1, 1, 3), 0, 256)
    stripes = (jnp.arange(SIZE)[None, None, :, None, None]
               * jnp.arange(1, 17).reshape(8, 2, 1, 1, 1) * 37 + colours) % 256
    distinct = jnp.broadcast_to(stripes, ro.obs["rgb"].shape).astype(jnp.uint8)
    half = jnp.concatenate([distinct[:4], distinct[:4]])        # every frame shown twice
    same = jnp.broadcast_to(distinct[:1, :1], distinct.shape)

    def mean_rv(fn, rgb):
        return float(jnp.mean(fn(params, ro.replace(obs=dict(ro.obs, rgb=rgb)))["rv"]))

    # Without augmentation the two views coincide: hand-checkable values and a strict order.
    plain = override_config(cfg, {"aug.crop_scale": (1.0, 1.0), "aug.crop_ratio": (1.0, 1.0),
                                  "aug.jitter_prob": 0.0, "aug.gray_prob": 0.0})
    plain_fn = jax.jit(make_intrinsic_reward_fn(plain, net, axis_name=None))
    rv = {name: mean_rv(plain_fn, rgb) for name, rgb in
          [("same", same), ("half", half), ("distinct", distinct)]}
    np.testing.assert_allclose(rv["same"], -np.log(2 * 16 - 1), atol=1e-4)
    assert rv["same"] < rv["half"] < rv["distinct"], rv
    # With the default augmentations distinct frames still earn more.
    reward = jax.jit(make_intrinsic_reward_fn(cfg, net, axis_name=None))
    assert mean_rv(reward, same) + 0.2 < mean_rv(reward, distinct)
    ra_same = reward(params, ro.replace(action=jnp.ones_like(ro.action)))["ra"]
    ra_mixed = reward(params, ro.replace(action=jnp.arange(16).reshape(8, 2) % 3 + 1))["ra"]
    assert float(jnp.mean(ra_same)) == pytest.approx(-cfg.ecl.alpha, abs=1e-5)
    assert float(jnp.mean(ra_mixed)) > float(jnp.mean(ra_same)) + 0.02
    # Switches: terms vanish; with both off there is no hook at all.
    only_ra = make_intrinsic_reward_fn(override_config(cfg, {"ecl.use_rv": False}), net, None)
    assert set(only_ra(params, ro)) == {"ra"}
    assert make_intrinsic_reward_fn(override_config(cfg, {"ecl.use_rv": False,
                                                          "ecl.use_ra": False}), net) is None
    assert make_intrinsic_reward_fn(override_config(cfg, {"ecl.explore": "random"}), net) is None


def test_rv_credits_the_action_that_produced_the_frame():
    """Off-by-one check of the reward: a_t earns R_V of o_{t+1}; across an episode start, or
    past the rollout's end, it earns the rollout's mean R_V."""
    cfg = toy_config(**{"ecl.center_rewards": False, "ecl.use_ra": False, "aug.crop_scale": (1.0, 1.0),
                        "aug.crop_ratio": (1.0, 1.0), "aug.jitter_prob": 0.0, "aug.gray_prob": 0.0})
    net = make_network(cfg, (SIZE, SIZE))
    ro = toy_rollout(t=8, b=2)
    params = init_params(net, ro.obs)
    rgb = jnp.zeros_like(ro.obs["rgb"]).at[5, 0].set(ro.obs["rgb"][5, 0])   # one distinct frame
    ro = ro.replace(obs=dict(ro.obs, rgb=rgb))
    now = jax.jit(make_intrinsic_reward_fn(override_config(cfg, {"ecl.rv_frame": "current"}), net, None))
    nxt = jax.jit(make_intrinsic_reward_fn(cfg, net, None))
    r_now, r_next = np.asarray(now(params, ro)["rv"]), np.asarray(nxt(params, ro)["rv"])
    assert np.unravel_index(np.argmax(r_now), r_now.shape) == (5, 0)
    assert np.unravel_index(np.argmax(r_next), r_next.shape) == (4, 0)     # the move into o_5
    np.testing.assert_allclose(r_next[:-1], r_now[1:], rtol=1e-6)
    np.testing.assert_allclose(r_next[-1], r_now.mean(), rtol=1e-6)        # o_8 is not in the rollout
    cut = np.asarray(nxt(params, ro.replace(reset=ro.reset.at[5, 0].set(True)))["rv"])
    np.testing.assert_allclose(cut[4, 0], r_now.mean(), rtol=1e-6)         # o_5 opens a new episode
    np.testing.assert_allclose(cut[4, 1], r_next[4, 1], rtol=1e-6)


def _param_grads(cfg, net, params, ro):
    ecl = make_ecl_loss(cfg, net)

    def loss(p):
        flat = ro.obs["rgb"].reshape((-1,) + ro.obs["rgb"].shape[2:])
        f = net.apply(p, flat, method=E2CLNetwork.encode).reshape(ro.action.shape + (-1,))
        return ecl(p, ro, f)[0]

    return jax.jit(jax.grad(loss))(params)["params"]


def _norm(tree) -> float:
    return float(jnp.sqrt(sum(jnp.sum(jnp.square(x)) for x in jax.tree.leaves(tree))))


def test_each_loss_switch_removes_its_gradient():
    cfg = toy_config()
    net = make_network(cfg, (SIZE, SIZE))
    ro = toy_rollout()
    ro = ro.replace(reset=ro.reset.at[6, 1].set(True))          # one episode boundary
    params = init_params(net, ro.obs)
    ce = _param_grads(override_config(cfg, {"ecl.use_ecl": False}), net, params, ro)
    gc = _param_grads(override_config(cfg, {"ecl.use_ce": False}), net, params, ro)
    both = _param_grads(override_config(cfg, {"ecl.beta": 0.5}), net, params, ro)
    assert make_ecl_loss(override_config(cfg, {"ecl.use_ce": False, "ecl.use_ecl": False}),
                         net) is None
    for name in ("f_phi", "proj_g", "proj_v"):                  # L_ECL off: no GC gradient
        assert _norm(ce[name]) == 0.0 and _norm(gc[name]) > 0.0, name
    for name in ("ba_head", "action_embedding"):                # L_CE off: no BA gradient
        assert _norm(gc[name]) == 0.0 and _norm(ce[name]) > 0.0, name
    for name in ("policy", "value"):                            # PPO's heads: untouched
        assert _norm(ce[name]) == 0.0 and _norm(gc[name]) == 0.0
    # F_theta minimises L_CE + beta L_ECL; F_phi and the heads L_ECL (beta does not scale them).
    chex.assert_trees_all_close(both["f_theta"], jax.tree.map(lambda a, b: a + 0.5 * b,
                                                              ce["f_theta"], gc["f_theta"]),
                                atol=1e-6, rtol=1e-4)
    chex.assert_trees_all_close(both["f_phi"], gc["f_phi"], atol=1e-7, rtol=1e-5)
    beta0 = _param_grads(override_config(cfg, {"ecl.beta": 0.0, "ecl.use_ce": False}), net,
                         params, ro)
    assert _norm(beta0["f_theta"]) == 0.0 and _norm(beta0["f_phi"]) > 0.0
    fixed = _param_grads(override_config(cfg, {"ecl.use_ecl": False,
                                               "ecl.action_embedding": "random"}), net, params, ro)
    assert _norm(fixed["action_embedding"]) == 0.0 and _norm(fixed["ba_head"]) > 0.0


def test_masked_ecl_loss_matches_eq4_and_ignores_masked_rows():
    k1, k2 = jax.random.split(jax.random.key(3))
    ev, eg = (x / jnp.linalg.norm(x, axis=-1, keepdims=True)
              for x in (jax.random.normal(k1, (6, 5)), jax.random.normal(k2, (6, 5))))
    all_valid = jnp.ones(6, bool)
    np.testing.assert_allclose(masked_ecl_loss(ev, eg, all_valid, 0.1),
                               losses.ecl_loss(ev, eg, 0.1), rtol=1e-5)
    np.testing.assert_allclose(masked_ecl_loss(ev, eg, all_valid, 0.1, literal=True),
                               losses.ecl_loss(ev, eg, 0.1, literal=True), rtol=1e-5)
    valid = jnp.asarray([1, 1, 0, 1, 0, 1], bool)
    keep = np.flatnonzero(np.asarray(valid))
    np.testing.assert_allclose(masked_ecl_loss(ev, eg, valid, 0.1),
                               losses.ecl_loss(ev[keep], eg[keep], 0.1), rtol=1e-5)


GLOBAL_NEGATIVES_SCRIPT = textwrap.dedent("""
    import jax, jax.numpy as jnp, numpy as np
    from jax.sharding import PartitionSpec as P
    from ecl_jax.pretrain import masked_ecl_loss
    from ecl_jax.rl.distributed import AXIS, make_mesh
    assert jax.device_count() == 2
    kx, kg, kw = jax.random.split(jax.random.key(0), 3)
    xv, xg = jax.random.normal(kx, (8, 6)), jax.random.normal(kg, (8, 6))
    w = jax.random.normal(kw, (6, 5))
    valid = jnp.asarray([1, 1, 0, 1, 1, 1, 1, 0], bool)      # 3 valid rows on device 0, 3 on 1

    def loss(w, xv, xg, valid, axis_name=None):
        emb = lambda x: (x @ w) / jnp.linalg.norm(x @ w, axis=-1, keepdims=True)
        return masked_ecl_loss(emb(xv), emb(xg), valid, 0.1, axis_name=axis_name)

    def local(w, xv, xg, valid):                              # as the trainer does it
        value, grad = jax.value_and_grad(loss)(w, xv, xg, valid, AXIS)
        return jax.lax.pmean(value, AXIS), jax.lax.pmean(grad, AXIS)

    sharded = jax.jit(jax.shard_map(local, mesh=make_mesh(), in_specs=(P(), P(AXIS), P(AXIS), P(AXIS)),
                                    out_specs=P(), check_vma=False))
    value, grad = sharded(w, xv, xg, valid)
    ref_value, ref_grad = jax.value_and_grad(loss)(w, xv, xg, valid)
    np.testing.assert_allclose(value, ref_value, rtol=1e-5)
    np.testing.assert_allclose(grad, ref_grad, rtol=1e-4, atol=1e-6)
    per_device = loss(w, xv[:4], xg[:4], valid[:4]) + loss(w, xv[4:], xg[4:], valid[4:])
    assert abs(float(value) - float(per_device) / 2) > 1e-3   # the negatives really are shared
    print("OK")
""")


def test_ecl_negatives_come_from_every_device(run_on_two_cpu_devices):
    """L_ECL on 2 devices (candidates all-gathered) equals, in value and gradient, L_ECL of
    the whole batch on one device."""
    assert run_on_two_cpu_devices(["-c", GLOBAL_NEGATIVES_SCRIPT]).strip().endswith("OK")


def test_encoder_checkpoints_round_trip(tmp_path):
    cfg = toy_config()
    net = make_network(cfg, (SIZE, SIZE))
    ro = toy_rollout()
    params = init_params(net, ro.obs, key=7)
    save_encoders(str(tmp_path / "encoders"), net, params, cfg)
    loaded = load_encoders(str(tmp_path / "encoders"))
    f_theta, v_theta = loaded["f_theta"]
    f_phi, v_phi = loaded["f_phi"]
    rgb = ro.obs["rgb"][0].astype(jnp.float32) / 255.0
    np.testing.assert_array_equal(f_theta.apply(v_theta, rgb),
                                  net.apply(params, rgb, method=E2CLNetwork.encode))
    pts, mask = ro.obs["points"][0], ro.obs["points_valid"][0]
    raw_phi = net.apply(params, pts, mask, method=lambda m, p, k: m.f_phi(p, k))
    np.testing.assert_array_equal(f_phi.apply(v_phi, pts, mask), raw_phi)
    assert f_theta == net.f_theta and f_phi == net.f_phi
    assert (tmp_path / "encoders" / "config.json").exists()


def test_coarse_navigable_area_sums_blocks():
    nav = np.zeros((1, 7, 5), bool)
    nav[0, 1:6, 1:4] = True                                     # 15 cells of 5 cm
    area = coarse_navigable_area(nav, 5, 0.05)
    assert area.shape == (1, 2, 1)
    np.testing.assert_allclose(area.sum(), 15 * 0.05 ** 2, rtol=1e-6)
    np.testing.assert_allclose(area[0, :, 0], [12 * 0.0025, 3 * 0.0025], rtol=1e-6)


def test_full_step_compiles_once_and_logs_every_term():
    # The trainer of tests/test_distributed.py's one-process reference (its config, one device,
    # the trainer's own donation of the state): its two programs, compiled once in a run of the
    # suite, are loaded from the run's compilation cache by the other file.
    from ecl_jax.pretrain import make_trainer
    from ecl_jax.rl import make_mesh
    from two_process_worker import ecl_config

    cfg = ecl_config()
    trainer = make_trainer(cfg, StepEnv(), mesh=make_mesh(jax.devices()[:1]))
    epoch = jax.jit(trainer.epoch_fn(wrap=chex.assert_max_traces(n=1)), donate_argnums=0)
    state = trainer.init(jax.random.key(0))
    for _ in range(3):
        state, metrics = epoch(state)
    metrics = {k: float(v) for k, v in metrics.items()}
    for key in ("reward/rv", "reward/ra", "reward/offset", "aux/ce", "aux/ba_acc",
                "aux/ba_majority", "aux/forward_share", "aux/ecl", "aux/retrieval_top1", "aux/retrieval_chance",
                "episode/explored_area", "loss/policy", "ppo/approx_kl", "grad_norm"):
        assert key in metrics and np.isfinite(metrics[key]), key
    assert abs(metrics["reward/rv"] + metrics["reward/ra"] + metrics["reward/offset"]) < 1e-4
    assert 0.0 < metrics["aux/forward_share"] <= metrics["aux/ba_majority"] + 1e-6   # a share <= the largest
    # The random walk: uniform over the three moves, STOP never taken.
    walk = make_network(toy_config(**{"ecl.explore": "random"}), (SIZE, SIZE))
    obs = jax.tree.map(lambda x: x[:1], state.actor.env_state.obs)
    _, (logits, _, _) = walk.apply(init_params(walk, jax.tree.map(lambda x: x[None], obs)), (),
                                   obs, jnp.zeros(1, bool))
    probs = jax.nn.softmax(losses.mask_logits(logits, jnp.asarray(ACTION_MASK)[None]))
    np.testing.assert_allclose(probs[0], [0, 1 / 3, 1 / 3, 1 / 3], atol=1e-6)

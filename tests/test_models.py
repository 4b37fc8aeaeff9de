"""Flax modules: shapes, parameter counts, invariances, GRU resets."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ecl_jax import models

KEY = jax.random.key(0)


def _count(params):
    return sum(x.size for x in jax.tree.leaves(params))


@pytest.mark.parametrize("name, count", [("resnet10", 4_905_792), ("resnet18", 11_176_512), ("resnet50", 23_508_032)])
def test_resnet_parameter_counts_match_reference(name, count):
    # torchvision's ResNet-18/50 without the classifier have the same counts (GroupNorm has
    # the same affine parameters as BatchNorm); ResNet-10's, one basic block a stage, by hand:
    # 4,900,032 convolution weights and 5,760 norm scales and biases.
    net = models.make_resnet(name)
    params = jax.eval_shape(net.init, KEY, jnp.zeros((1, 224, 224, 3)))
    assert _count(params) == count


def test_resnet_small_forward_and_no_batch_coupling():
    # Two stages of one basic block each keep the CPU compile short.
    net = models.ResNet(stage_sizes=(1, 1), width=4, num_groups=2, small_stem=True)
    x = jax.random.uniform(KEY, (3, 8, 8, 3))
    params = jax.jit(net.init)(KEY, x)
    apply = jax.jit(net.apply)
    out = apply(params, x)
    assert out.shape == (3, 8)
    assert np.all(np.isfinite(out))
    # GroupNorm: one image's features do not depend on the rest of the batch.
    shuffled = apply(params, x[::-1])
    np.testing.assert_allclose(shuffled[::-1], out, rtol=1e-5, atol=1e-6)
    fmap = models.make_resnet("resnet50", width=4, num_groups=2, pool=False)
    shape = jax.eval_shape(lambda: fmap.init_with_output(KEY, jnp.zeros((2, 64, 64, 3)))[0])
    assert shape.shape == (2, 2, 2, 4 * 8 * 4)


def test_resnet_bfloat16_compute_matches_float32():
    """Mixed precision: same (float32) parameters, float32 output, close to float32 compute."""
    x = jax.random.uniform(KEY, (2, 16, 16, 3))
    f32 = models.make_resnet("resnet18", stage_sizes=(1, 1), width=8, num_groups=4, small_stem=True)
    bf16 = models.make_resnet("resnet18", stage_sizes=(1, 1), width=8, num_groups=4, small_stem=True,
                              dtype="bfloat16")
    params = f32.init(KEY, x)
    assert jax.tree.structure(params) == jax.tree.structure(bf16.init(KEY, x))
    assert all(p.dtype == jnp.float32 for p in jax.tree.leaves(bf16.init(KEY, x)))
    ref, out = f32.apply(params, x), bf16.apply(params, x)
    assert out.dtype == jnp.float32
    # bfloat16 keeps 8 mantissa bits: a few parts in a hundred after two residual stages.
    np.testing.assert_allclose(out, ref, rtol=0.05, atol=0.05 * float(jnp.abs(ref).mean()))
    assert not np.allclose(out, ref, rtol=0, atol=0)      # the compute really was bfloat16
    with pytest.raises(ValueError, match="float16"):
        models.make_resnet("resnet18", dtype="float16")


@pytest.mark.parametrize("kernel, strides, padding", [
    ((3, 3), (1, 1), "SAME"), ((3, 3), (2, 2), "SAME"), ((1, 1), (2, 2), "VALID"),
    ((7, 7), (2, 2), ((3, 3), (3, 3))), ((3, 2), (1, 2), ((0, 1), (2, -1)))])
def test_conv_with_explicit_grad_matches_xla_conv_and_its_gradients(kernel, strides, padding):
    """The CPU convolution against lax.conv_general_dilated: the output and both gradients, for
    strides, odd kernels, and explicit or negative pads."""
    from jax import lax

    from ecl_jax.models.conv import conv_with_explicit_grad

    k1, k2, k3 = jax.random.split(KEY, 3)
    x = jax.random.normal(k1, (2, 9, 10, 3))
    w = jax.random.normal(k2, kernel + (3, 5))
    dims = ("NHWC", "HWIO", "NHWC")

    def value_and_grads(conv):
        def f(x, w):
            y = conv(x, w, strides, padding, dimension_numbers=dims)
            return jnp.sum(y * jax.random.normal(k3, y.shape)), y
        return jax.jit(jax.value_and_grad(f, argnums=(0, 1), has_aux=True))(x, w)

    (_, want), want_grads = value_and_grads(lax.conv_general_dilated)
    (_, got), got_grads = value_and_grads(conv_with_explicit_grad)
    np.testing.assert_array_equal(got, want)                     # the forward pass is XLA's own
    for g, h in zip(got_grads, want_grads):
        assert g.shape == h.shape
        np.testing.assert_allclose(g, h, rtol=1e-5, atol=1e-4)
    # Grouped (or dilated) convolutions go to XLA's convolution unchanged.
    grouped = conv_with_explicit_grad(x, w[..., :1, :3], strides, padding, dimension_numbers=dims,
                                      feature_group_count=3)
    np.testing.assert_array_equal(grouped, lax.conv_general_dilated(
        x, w[..., :1, :3], strides, padding, dimension_numbers=dims, feature_group_count=3))


def test_resnet_gradient_in_a_loop_has_no_convolution_gradient_on_cpu():
    """Inside a scan XLA's CPU backend runs JAX's own convolution gradients in slow layouts;
    with ``conv="auto"`` the program's only convolutions are the forward ones, one per layer,
    in the layout of the fast kernel. Parameters, output and gradient steps are those of XLA's
    convolution."""
    x = jax.random.uniform(KEY, (2, 16, 16, 3))
    nets = {impl: models.ResNet(stage_sizes=(1, 1), width=4, num_groups=2, small_stem=True, conv=impl)
            for impl in ("auto", "xla")}
    params = {impl: jax.jit(net.init)(KEY, x) for impl, net in nets.items()}
    jax.tree.map(np.testing.assert_array_equal, params["auto"], params["xla"])
    layers = sum(1 for path, _ in jax.tree_util.tree_leaves_with_path(params["auto"]) if "kernel" in str(path[-1]))

    def two_steps(net):
        grad = jax.grad(lambda p: jnp.sum(net.apply(p, x) ** 2))
        step = lambda p, _: (jax.tree.map(lambda a, g: a - 1e-3 * g, p, grad(p)), None)
        return jax.jit(lambda p: jax.lax.scan(step, p, None, length=2)[0])

    convs = {}
    for impl, net in nets.items():
        hlo = two_steps(net).lower(params["auto"]).compile().as_text()
        convs[impl] = [line for line in hlo.splitlines() if " convolution(" in line]
    assert len(convs["auto"]) == layers and len(convs["xla"]) > layers, (layers, len(convs["xla"]))
    assert all("dim_labels=b01f_01io->b01f" in line for line in convs["auto"]), convs["auto"]
    stepped = {impl: two_steps(net)(params["auto"]) for impl, net in nets.items()}
    jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6), stepped["auto"], stepped["xla"])
    with pytest.raises(ValueError, match="conv='cudnn'"):
        models.ResNet(stage_sizes=(1,), width=4, conv="cudnn").init(KEY, x)


def test_objectnav_policy_passes_its_conv_form_on_and_refuses_an_unknown_one():
    from ecl_jax.models.objectnav import objectnav_policy

    assert objectnav_policy("resnet18", width=4, conv="xla").encoder.conv == "xla"
    assert objectnav_policy("resnet18", width=4).encoder.conv == "auto"
    with pytest.raises(ValueError, match="conv='cudnn'"):
        objectnav_policy(conv="cudnn")


def test_make_resnet_unknown_name():
    with pytest.raises(ValueError, match="resnet34"):
        models.make_resnet("resnet34")


def test_pointnet_permutation_invariance_and_mask():
    net = models.PointNet(features=(16, 32))
    pts = jax.random.normal(KEY, (2, 10, 3 + 6))
    params = net.init(KEY, pts)
    out = net.apply(params, pts)
    assert out.shape == (2, 32)
    perm = jax.random.permutation(jax.random.key(1), 10)
    np.testing.assert_allclose(net.apply(params, pts[:, perm]), out, rtol=1e-6)
    # Masked points do not count: padding with garbage changes nothing.
    mask = jnp.arange(12)[None, :] < 10
    padded = jnp.concatenate([pts, 1e3 * jnp.ones((2, 2, 9))], axis=1)
    np.testing.assert_allclose(net.apply(params, padded, jnp.repeat(mask, 2, 0)), out, rtol=1e-6)
    empty = net.apply(params, pts, jnp.zeros((2, 10), bool))
    np.testing.assert_array_equal(empty, 0.0)


def test_unet_encoder_four_downsamplings():
    net = models.UNetEncoder(features=(2, 2, 4, 4), num_groups=2)
    maps = jnp.zeros((1, 16, 16, 8))
    feature, skips = jax.eval_shape(
        lambda: net.init_with_output(KEY, maps, return_skips=True)[0])
    assert [s.shape for s in skips] == [(1, 16, 16, 2), (1, 8, 8, 2), (1, 4, 4, 4), (1, 2, 2, 4)]
    assert feature.shape == (1, 1 * 1 * 4)
    pooled = models.UNetEncoder(features=(2, 2, 4, 4), num_groups=2, output="mean",
                                out_features=5)
    out, _ = jax.jit(pooled.init_with_output)(KEY, jax.random.normal(KEY, (2, 16, 16, 8)))
    assert out.shape == (2, 5) and np.all(np.isfinite(out))


def test_gru_core_resets_carry():
    core = models.GRUCore(6)
    x = jax.random.normal(KEY, (2, 3))
    carry = core.initialize_carry(2)
    params = core.init(KEY, carry, x, jnp.zeros(2, bool))
    warm, _ = core.apply(params, carry, x, jnp.zeros(2, bool))
    fresh, _ = core.apply(params, carry, x, jnp.zeros(2, bool))
    # Row 0 reset: equals a step from the zero state; row 1 continues from ``warm``.
    out, y = core.apply(params, warm, x, jnp.array([True, False]))
    np.testing.assert_allclose(out[0], fresh[0], rtol=1e-6)
    cont, _ = core.apply(params, warm, x, jnp.zeros(2, bool))
    np.testing.assert_allclose(out[1], cont[1], rtol=1e-6)
    np.testing.assert_allclose(y, out)
    _, ys = models.unroll(core, params, carry, jnp.stack([x, x, x]), jnp.zeros((3, 2), bool))
    assert ys.shape == (3, 2, 6)


@pytest.mark.parametrize("core_size", [None, 8])
def test_actor_critic_protocol(core_size):
    net = models.ActorCritic(4, models.FlatEncoder((16,)), core_size=core_size,
                             head_hidden=(16,))
    obs = {"obs": jnp.ones((3, 5)), "action_mask": jnp.ones((3, 4), bool)}
    carry = net.initialize_carry(3)
    assert bool(jax.tree.leaves(carry)) == (core_size is not None)
    params = net.init(KEY, carry, obs, jnp.ones(3, bool))
    carry, (logits, value, aux) = net.apply(params, carry, obs, jnp.zeros(3, bool))
    assert logits.shape == (3, 4) and value.shape == (3,) and aux == {}
    # Small policy init: near-uniform at the start.
    assert float(jnp.max(jnp.abs(logits))) < 0.1


def test_heads():
    z = models.ProjectionHead((8, 4)).init_with_output(KEY, jnp.ones((5, 3)))[0]
    np.testing.assert_allclose(jnp.linalg.norm(z, axis=-1), 1.0, rtol=1e-5)
    emb = models.ActionEmbedding(4, (8, 6))
    e, _ = emb.init_with_output(KEY, jnp.array([0, 1, 3]))
    assert e.shape == (3, 6)
    v, _ = models.ValueHead((4,)).init_with_output(KEY, jnp.ones((2, 7, 3)))
    assert v.shape == (2, 7)
    mlp_out, _ = models.MLP((4, 2), activate_final=True).init_with_output(KEY, -jnp.ones((1, 3)))
    assert mlp_out.shape == (1, 2) and float(jnp.min(mlp_out)) >= 0.0

"""Faster ways to compute brax's vision encoders, without forking them.

Both wrap a brax ``FeedForwardNetwork``'s ``apply``; the modules and their parameters
(names, shapes, float32 storage) stay brax's, so checkpoints and exported policies are the
same files whichever is on, and the network description (``netcfg``) records which is.

- :func:`bf16_convs` (``ppo.conv_dtype=bfloat16``): the convolutions run in bfloat16.
  Changes the numerics (a deviation, docs/deviations.md).
- :func:`space_to_depth_first_conv` (``ppo.conv1_space_to_depth=true``): NatureCNN's strided
  convolutions as stride-1 convolutions on space-to-depth blocks: the first (8x8, stride 4,
  SAME, on 3 input channels, a shape GPU convolution kernels handle badly) as a 2x2
  convolution on 4x4 blocks of 48 channels, and the second (4x4, stride 2, 32 channels) as
  a 2x2 convolution on 2x2 blocks of 128 channels (the rule below picks every strided SAME
  convolution whose kernel divides by its stride; the option's name predates noticing that
  the second one qualifies too). The same function up to the order of the sums (outputs
  agree to ~1e-7 in float32; ``tests/test_training.py``).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp


def bf16_convs(net):
    """Mixed precision for brax's vision network: the pixels and the CNN kernels/biases
    enter ``apply`` as bfloat16, so XLA runs the three convolutions (the bulk of the FLOPs)
    on bf16 tensor cores; the parameters, their gradients and the optimizer state stay
    float32 (the casts are differentiable), the per-image LayerNorm reduces in float32
    (flax), and the MLP heads run in float32 because the CNN features are concatenated
    with the float32 proprioception."""
    bf16 = jnp.bfloat16

    def cast_cnn(path, leaf):
        in_cnn = any(getattr(p, "key", None) is not None and str(p.key).startswith("CNN_") for p in path)
        return leaf.astype(bf16) if in_cnn and jnp.issubdtype(leaf.dtype, jnp.floating) else leaf

    def apply(processor_params, params, obs):
        params = jax.tree_util.tree_map_with_path(cast_cnn, params)
        obs = {k: (v.astype(bf16) if k.startswith("pixels/") else v) for k, v in obs.items()}
        return net.apply(processor_params, params, obs).astype(jnp.float32)

    return dataclasses.replace(net, apply=apply)


def space_to_depth_conv(x, kernel, bias, stride: int):
    """``SAME`` convolution of ``(..., H, W, C)`` images with a ``(k, k, C, O)`` kernel and
    stride ``s`` (``k % s == 0``), computed as a ``(k/s, k/s, s*s*C, O)`` stride-1 ``VALID``
    convolution on the padded input rearranged into ``s x s`` blocks.

    Output ``[i, j] = sum_{u,v,c} xpad[s*i+u, s*j+v, c] K[u, v, c]``; with ``u = s*a + p`` the
    term reads block ``i+a``, offset ``p`` inside it, which is what the block convolution
    sums. The padding is XLA's SAME (the smaller half before), extended after so the padded
    size is a whole number of blocks; the extension is never read by a nonzero weight."""
    k, s = kernel.shape[0], stride
    if kernel.shape[1] != k or k % s:
        raise ValueError(f"space_to_depth_conv needs a square kernel divisible by the stride, got {kernel.shape[:2]} / {s}")
    h, w, c = x.shape[-3:]
    out_h, out_w = -(-h // s), -(-w // s)
    lo_h = max((out_h - 1) * s + k - h, 0) // 2
    lo_w = max((out_w - 1) * s + k - w, 0) // 2
    nb_h, nb_w = out_h + k // s - 1, out_w + k // s - 1  # blocks the output reads
    lead = x.shape[:-3]
    x = x.reshape((-1, h, w, c))
    x = jnp.pad(x, ((0, 0), (lo_h, nb_h * s - h - lo_h), (lo_w, nb_w * s - w - lo_w), (0, 0)))
    n = x.shape[0]
    x = x.reshape(n, nb_h, s, nb_w, s, c).transpose(0, 1, 3, 2, 4, 5).reshape(n, nb_h, nb_w, s * s * c)
    kb = k // s
    kern = kernel.reshape(kb, s, kb, s, c, -1).transpose(0, 2, 1, 3, 4, 5).reshape(kb, kb, s * s * c, -1)
    y = jax.lax.conv_general_dilated(x, kern.astype(x.dtype), (1, 1), "VALID", dimension_numbers=("NHWC", "HWIO", "NHWC"))
    if bias is not None:
        y = y + bias.astype(y.dtype)
    return y.reshape(lead + y.shape[1:])


def _ints(v) -> tuple:
    """flax Conv fields are an int, a sequence or None."""
    return (1,) if v is None else tuple(v) if isinstance(v, (tuple, list)) else (int(v),)


def _s2d_applies(m) -> bool:
    strides, ks = _ints(m.strides), _ints(m.kernel_size)
    return (m.padding == "SAME" and len(set(strides)) == 1 and strides[0] > 1 and len(ks) == 2 and len(set(ks)) == 1
            and ks[0] % strides[0] == 0 and m.feature_group_count == 1
            and set(_ints(m.kernel_dilation)) == {1} and set(_ints(m.input_dilation)) == {1})


def space_to_depth_first_conv(net):
    """``net`` with every strided ``SAME`` ``linen.Conv`` whose square kernel divides by its
    stride (in NatureCNN the first two of its three) computed by :func:`space_to_depth_conv`,
    intercepted at call time (``flax.linen.intercept_methods``): brax's modules and
    parameters are used as they are."""
    from flax import linen

    def interceptor(next_fun, args, kwargs, context):
        m = context.module
        if context.method_name == "__call__" and isinstance(m, linen.Conv) and _s2d_applies(m):
            kernel = m.get_variable("params", "kernel")
            bias = m.get_variable("params", "bias") if m.use_bias else None
            x = args[0]
            if m.dtype is not None or x.dtype != kernel.dtype:  # flax's promotion
                dt = m.dtype or jnp.promote_types(x.dtype, kernel.dtype)
                x, kernel = x.astype(dt), kernel.astype(dt)
                bias = None if bias is None else bias.astype(dt)
            return space_to_depth_conv(x, kernel, bias, _ints(m.strides)[0])
        return next_fun(*args, **kwargs)

    def apply(*a, **kw):
        with linen.intercept_methods(interceptor):
            return net.apply(*a, **kw)

    return dataclasses.replace(net, apply=apply)

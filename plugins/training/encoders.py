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
- :func:`fused_policy_value` (``ppo.encoder_fusion``): the policy's and the value
  function's encoders evaluated together in the loss, where both read the same images:
  one LayerNorm, the first convolution with both kernels side by side, the later ones as
  one 2-group convolution (``grouped``) or one convolution with a block-diagonal kernel
  (``block_diagonal``: twice the multiply-adds, dense kernels), so each layer is one
  kernel launch instead of two. The same function up to the order of the sums, on
  brax's parameters as they are.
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


def space_to_depth_conv(x, kernel, bias, stride: int, groups: int = 1):
    """``SAME`` convolution of ``(..., H, W, C)`` images with a ``(k, k, C, O)`` kernel and
    stride ``s`` (``k % s == 0``), computed as a ``(k/s, k/s, s*s*C, O)`` stride-1 ``VALID``
    convolution on the padded input rearranged into ``s x s`` blocks.

    Output ``[i, j] = sum_{u,v,c} xpad[s*i+u, s*j+v, c] K[u, v, c]``; with ``u = s*a + p`` the
    term reads block ``i+a``, offset ``p`` inside it, which is what the block convolution
    sums. The padding is XLA's SAME (the smaller half before), extended after so the padded
    size is a whole number of blocks; the extension is never read by a nonzero weight.

    ``groups``: a grouped convolution (``C`` = ``groups`` contiguous chunks, kernel
    ``(k, k, C / groups, O)``); each group's blocks stay contiguous channels."""
    k, s = kernel.shape[0], stride
    if kernel.shape[1] != k or k % s:
        raise ValueError(f"space_to_depth_conv needs a square kernel divisible by the stride, got {kernel.shape[:2]} / {s}")
    h, w, c = x.shape[-3:]
    if c % groups or kernel.shape[2] * groups != c:
        raise ValueError(f"space_to_depth_conv: {c} input channels, kernel {kernel.shape}, {groups} groups")
    out_h, out_w = -(-h // s), -(-w // s)
    lo_h = max((out_h - 1) * s + k - h, 0) // 2
    lo_w = max((out_w - 1) * s + k - w, 0) // 2
    nb_h, nb_w = out_h + k // s - 1, out_w + k // s - 1  # blocks the output reads
    lead = x.shape[:-3]
    x = x.reshape((-1, h, w, c))
    x = jnp.pad(x, ((0, 0), (lo_h, nb_h * s - h - lo_h), (lo_w, nb_w * s - w - lo_w), (0, 0)))
    n = x.shape[0]
    cg = c // groups
    x = (x.reshape(n, nb_h, s, nb_w, s, groups, cg).transpose(0, 1, 3, 5, 2, 4, 6)
         .reshape(n, nb_h, nb_w, groups * s * s * cg))
    kb = k // s
    kern = kernel.reshape(kb, s, kb, s, cg, -1).transpose(0, 2, 1, 3, 4, 5).reshape(kb, kb, s * s * cg, -1)
    y = jax.lax.conv_general_dilated(x, kern.astype(x.dtype), (1, 1), "VALID", dimension_numbers=("NHWC", "HWIO", "NHWC"),
                                     feature_group_count=groups)
    if bias is not None:
        y = y + bias.astype(y.dtype)
    return y.reshape(lead + y.shape[1:])


def _ints(v) -> tuple:
    """flax Conv fields are an int, a sequence or None."""
    return (1,) if v is None else tuple(v) if isinstance(v, (tuple, list)) else (int(v),)


def _s2d_fits(kernel: int, stride: int) -> bool:
    """A square SAME convolution :func:`space_to_depth_conv` computes: strided, kernel divisible by the stride."""
    return stride > 1 and kernel % stride == 0


def _s2d_applies(m) -> bool:
    strides, ks = _ints(m.strides), _ints(m.kernel_size)
    return (m.padding == "SAME" and len(set(strides)) == 1 and len(ks) == 2 and len(set(ks)) == 1
            and _s2d_fits(ks[0], strides[0]) and m.feature_group_count == 1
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


# -- both encoders in one pass ----------------------------------------------------------

#: NatureCNN as brax's make_ppo_networks_vision builds it (its defaults; make_networks passes none)
CNN_STRIDES = (4, 2, 1)
CNN_KERNELS = (8, 4, 3)
FUSIONS = ("none", "grouped", "block_diagonal")


def _block_diagonal(kernels):
    """``(k, k, C_g, O_g)`` kernels -> one ``(k, k, G*C_g, G*O_g)`` kernel, zeros off the blocks."""
    k0 = kernels[0]
    g, cg, og = len(kernels), k0.shape[2], k0.shape[3]
    full = jnp.zeros(k0.shape[:2] + (g * cg, g * og), k0.dtype)
    for i, kern in enumerate(kernels):
        full = full.at[:, :, i * cg:(i + 1) * cg, i * og:(i + 1) * og].set(kern)
    return full


def _conv(x, kernel, bias, stride, s2d, groups):
    if s2d and _s2d_fits(kernel.shape[0], stride):
        return space_to_depth_conv(x, kernel, bias, stride, groups)
    y = jax.lax.conv_general_dilated(x, kernel, (stride, stride), "SAME", dimension_numbers=("NHWC", "HWIO", "NHWC"),
                                     feature_group_count=groups)
    return y + bias


def fused_policy_value(netcfg, fusion: str):
    """``(normalizer_params, policy_params, value_params, obs) -> (policy_out, value_out)``:
    what ``policy_network.apply`` and ``value_network.apply`` of :func:`ppo.make_networks`
    return for ``netcfg``, computed with both encoders fused layer by layer (``fusion``:
    ``grouped`` or ``block_diagonal``, see the module docstring), honouring the
    description's ``conv_dtype`` and ``conv1_space_to_depth``.

    Written out in jax.numpy from brax's parameter trees (``CNN_0/Conv_i``,
    ``MLP_0/hidden_i``) and the order of brax's ``VisionMLP``: per-channel image
    LayerNorm (flax's, parameter-free, so one for both), the convolutions with ReLU,
    the spatial mean, the concatenation with the normalized ``_prop``, the MLP.
    ``tests/test_training.py`` checks outputs and gradients against brax's networks, and
    the trainer's loss against brax's ``compute_ppo_loss`` on the unfused networks."""
    from flax import linen
    from brax.training import networks as brax_networks
    from brax.training.acme import running_statistics

    if fusion not in FUSIONS[1:]:
        raise ValueError(f"encoder fusion must be one of {FUSIONS[1:]}, got {fusion!r}")
    if not netcfg.get("normalise_channels", True):
        raise ValueError("fused_policy_value follows brax's normalise_channels=True networks")
    state_key = netcfg.get("policy_obs_key")
    if state_key != netcfg.get("value_obs_key"):
        raise ValueError("fused_policy_value needs the policy and value networks to read the same state key")
    normalize = (running_statistics.normalize if netcfg.get("normalize_observations", True) else (lambda x, y: x))
    bf16 = netcfg.get("conv_dtype", "float32") == "bfloat16"
    s2d = bool(netcfg.get("conv1_space_to_depth", False))
    layernorm = linen.LayerNorm(use_bias=False, use_scale=False, reduction_axes=(-1, -2))

    def image_norm(v):
        return jnp.stack([layernorm.apply({}, v[..., c]) for c in range(v.shape[-1])], axis=-1)

    def encoders(pixels, cnns):
        """Both (or G) encoders on the same ``(N, H, W, C)`` pixels -> per-encoder features."""
        hidden = pixels
        g = len(cnns)
        for i, stride in enumerate(CNN_STRIDES):
            kernels = [c[f"Conv_{i}"]["kernel"] for c in cnns]
            bias = jnp.concatenate([c[f"Conv_{i}"]["bias"] for c in cnns])
            if kernels[0].shape[0] != CNN_KERNELS[i]:
                raise ValueError(f"fused_policy_value: Conv_{i} kernel {kernels[0].shape}, expected NatureCNN's")
            if bf16:
                kernels, bias = [k.astype(jnp.bfloat16) for k in kernels], bias.astype(jnp.bfloat16)
            if i == 0:  # both read the same images: kernels side by side
                kernel, groups = jnp.concatenate(kernels, axis=-1), 1
            elif fusion == "grouped":
                kernel, groups = jnp.concatenate(kernels, axis=-1), g
            else:
                kernel, groups = _block_diagonal(kernels), 1
            hidden = linen.relu(_conv(hidden, kernel, bias, stride, s2d, groups))
        feats = jnp.mean(hidden, axis=(-3, -2))
        return jnp.split(feats, g, axis=-1)

    def mlp(params, x):
        n = len(params)
        for i in range(n):
            layer = params[f"hidden_{i}"]
            x = jnp.dot(x, layer["kernel"]) + layer["bias"]
            if i < n - 1:
                x = linen.relu(x)
        return x

    def apply(normalizer_params, policy_params, value_params, obs):
        nets = (policy_params["params"], value_params["params"])
        # brax's VisionMLP runs one CNN per pixel view, CNN_0, CNN_1, ..., over its pixel dict
        # after a jax.tree.map, which orders a dict's keys: sorted, whatever the obs order
        pixel_keys = sorted(k for k in obs if k.startswith("pixels/"))
        lead = obs[pixel_keys[0]].shape[:-3]
        parts = [[], []]
        for i, key in enumerate(pixel_keys):
            pix = obs[key].reshape((-1,) + obs[key].shape[-3:])
            if bf16:
                pix = pix.astype(jnp.bfloat16)
            for j, f in enumerate(encoders(image_norm(pix), [net[f"CNN_{i}"] for net in nets])):
                parts[j].append(f.reshape(lead + f.shape[-1:]))
        if state_key:  # both networks read the same normalized state
            state = normalize(obs[state_key], brax_networks.normalizer_select(normalizer_params, state_key))
            parts = [p + [state] for p in parts]
        outs = []
        for j in range(2):
            out = mlp(nets[j]["MLP_0"], jnp.concatenate(parts[j], axis=-1))
            outs.append(out.astype(jnp.float32) if bf16 else out)
        return outs[0], jnp.squeeze(outs[1], axis=-1)

    return apply

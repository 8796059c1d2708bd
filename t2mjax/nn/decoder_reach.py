"""Which body tokens each decoded frame depends on: the VQ decoder's receptive field, read off its layers.

Axis letters: F body frames (frames_per_token per token), N tokens.

The decoder (t2mjax/vq.py, Decoder) is not causal: frame f depends on tokens first_F[f] .. last_F[f]. Streaming
(t2mjax/runtime/streaming.py) emits a frame once every token up to last_F[f] exists; docs/STREAMING.md has the numbers
for the released decoder.
"""

import numpy as np


def decoder_layers(cfg):
    """The decoder's index-mapping layers in forward order: ("conv", kernel, dilation, padding) at stride 1,
    ("residual", dilation) for x + conv2(act(conv1(act(x)))) with a k = 3 conv1 and a k = 1 conv2, ("upsample", 2)."""
    layers = [("conv", 3, 1, 1)]  # model_0
    for _ in range(cfg.down_t):
        layers += [("residual", dilation) for dilation in cfg.dilations]
        layers += [("upsample", 2), ("conv", 3, 1, 1)]
    return tuple(layers + [("conv", 3, 1, 1), ("conv", 3, 1, 1)])  # model_{2+down_t}, model_{4+down_t}


def _inputs_of(layer, lo_F, hi_F):
    """The input index range [lo, hi] that output indices [lo, hi] of `layer` read (padding reads included)."""
    kind = layer[0]
    if kind == "conv":
        _, kernel, dilation, padding = layer
        return lo_F - padding, hi_F - padding + dilation * (kernel - 1)
    if kind == "residual":
        dilation = layer[1]
        return lo_F - dilation, hi_F + dilation  # the identity path is inside the dilated conv's span
    if kind == "upsample":
        return lo_F // layer[1], hi_F // layer[1]  # nearest: output i repeats input i // factor
    raise ValueError(f"layer: unknown kind {kind!r}")


def token_span(cfg, num_frames):
    """(first_F, last_F) int arrays [num_frames]: the first and last token index frame f reads (before any clipping
    to the clip: indices below 0 or past the end are the decoder's zero padding)."""
    lo_F = hi_F = np.arange(num_frames, dtype=np.int64)
    for layer in reversed(decoder_layers(cfg)):
        lo_F, hi_F = _inputs_of(layer, lo_F, hi_F)
    return lo_F, hi_F


def reach(cfg):
    """(left, right) in tokens: frame f of token i = f // frames_per_token reads tokens i - left .. i + right at most."""
    per_token = cfg.frames_per_token
    first_F, last_F = token_span(cfg, 4 * per_token * 64)
    token_F = np.arange(first_F.size) // per_token
    return int(np.max(token_F - first_F)), int(np.max(last_F - token_F))


def final_frames(last_F, tokens):
    """How many leading frames are final once `tokens` tokens exist (more may follow): last_F[f] < tokens."""
    return int(np.searchsorted(last_F, tokens, side="left"))

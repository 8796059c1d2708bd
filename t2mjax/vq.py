"""T2M-GPT's VQ-VAE (HumanVQVAE / VQVAE_251): a 1-D conv encoder, a quantizer and a conv decoder.

Axis letters: B batch, T frames (T = 4 N with down_t = 2), N tokens, C feature width (input_width: 263, or 310
for the released body), W conv width, D code width (code_dim), V codes (nb_code).

Everything works on [B, T, C]; torch's Conv1d runs on [B, C, T], which only the converter has to know.
Variables mirror the torch state dict (T2M_GPT_SPEC.md 1.2, 1.5): torch `encoder.model.2.1.model.0.conv1` is
`params/encoder/model_2/layers_1/model_0/conv1`. The ema_reset codebook is a buffer in torch and lives in the
non-gradient collection 'vq_stats' (with `code_sum` and `code_count` while training; vq_quantizer.py).
`decode_padded` decodes clips of many lengths at one bucketed token count, masking every activation past each
clip's end to zero before the next convolution: exactly torch's zero padding at a clip's true end, so padded
decoding equals unpadded decoding of each clip (to float reassociation, ~1e-6).
The convolutions are t2mjax/nn/conv1d.py's Conv1D: nn.Conv's parameters, run as matmuls (faster to train).
"""

import dataclasses
import math
from typing import NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from t2mjax.core import buckets
from t2mjax.nn import vq_quantizer
from t2mjax.nn.conv1d import Conv1D
from t2mjax.core import shapes
from t2mjax.core.config import DictConfig
from t2mjax.nn.vq_quantizer import QUANTIZERS

ACTIVATIONS = {
    "relu": nn.relu,
    "silu": nn.silu,
    "gelu": lambda x: nn.gelu(x, approximate=False),  # torch nn.GELU() is the exact erf form
}


@dataclasses.dataclass(frozen=True)
class VQConfig(DictConfig):
    """Sizes of one VQ-VAE. Defaults are the released T2M-GPT tokenizer's (README command, spec table 1.1)."""

    input_width: int = 263
    nb_code: int = 512
    code_dim: int = 512  # also the encoder output width (output_emb_width): the quantizer needs them equal
    width: int = 512
    depth: int = 3
    down_t: int = 2
    stride_t: int = 2
    dilation_growth_rate: int = 3
    activation: str = "relu"  # the residual blocks' activation; the encoder/decoder ReLUs are fixed
    quantizer: str = "ema_reset"
    mu: float = 0.99  # EMA decay of ema_reset

    def __post_init__(self):
        for name in ("input_width", "nb_code", "code_dim", "width", "depth", "down_t", "dilation_growth_rate"):
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < 1:
                raise ValueError(f"VQConfig.{name}: must be an integer >= 1, got {value!r}")
        if self.stride_t != 2:
            # The decoder always upsamples x2 per block (nn.Upsample(scale_factor=2)), so another stride would
            # not give back the input length.
            raise ValueError(f"VQConfig.stride_t: only 2 is supported (the decoder upsamples x2), got {self.stride_t!r}")
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"VQConfig.activation: must be one of {sorted(ACTIVATIONS)}, got {self.activation!r}")
        if self.quantizer not in QUANTIZERS:
            raise ValueError(f"VQConfig.quantizer: must be one of {QUANTIZERS}, got {self.quantizer!r}")
        if not 0.0 < float(self.mu) < 1.0:
            raise ValueError(f"VQConfig.mu: must be in (0, 1), got {self.mu!r}")

    @property
    def frames_per_token(self):
        return self.stride_t**self.down_t

    @property
    def dilations(self):
        """Per residual block, in forward order: growth**d reversed, i.e. 9, 3, 1 for the released model."""
        return tuple(self.dilation_growth_rate**d for d in range(self.depth))[::-1]

    @classmethod
    def from_state_dict(cls, state, **unstored):
        """Every size from a torch state dict's shapes ({key: array}, keys as in `KEY_PREFIXES`).

        Dilation growth, activation and mu are not visible in the weights; pass them in `unstored` when they are
        not T2M-GPT's defaults. A `quantizer.codebook` buffer means ema_reset (the 'ema' and 'reset' variants
        store the same key and decode identically); `quantizer.embedding.weight` means orig.
        """
        state = strip_prefixes(state)

        def shape(key):
            if key not in state:
                raise ValueError(f"state dict: missing {key!r}, needed to infer the VQ config")
            return tuple(np.shape(state[key]))

        width, input_width, _ = shape("encoder.model.0.weight")
        down_t = 0
        while f"encoder.model.{2 + down_t}.0.weight" in state:
            down_t += 1
        if down_t == 0:
            raise ValueError("state dict: no encoder down block 'encoder.model.2.0.weight'; not a T2M-GPT VQ-VAE")
        kernel_t = shape("encoder.model.2.0.weight")[2]
        depth = 0
        while f"encoder.model.2.1.model.{depth}.conv1.weight" in state:
            depth += 1
        code_dim = shape(f"encoder.model.{2 + down_t}.weight")[0]
        output_width = shape(f"decoder.model.{4 + down_t}.weight")[0]
        if output_width != input_width:
            raise ValueError(
                f"state dict: decoder output width {output_width} differs from encoder input width {input_width}"
            )
        has_codebook = "quantizer.codebook" in state
        has_embedding = "quantizer.embedding.weight" in state
        if has_codebook == has_embedding:
            raise ValueError(
                "state dict: expected exactly one of 'quantizer.codebook' (ema_reset) and "
                f"'quantizer.embedding.weight' (orig), found {'both' if has_codebook else 'neither'}"
            )
        table_key = "quantizer.codebook" if has_codebook else "quantizer.embedding.weight"
        nb_code, table_dim = shape(table_key)
        if table_dim != code_dim:
            raise ValueError(f"state dict: {table_key} has width {table_dim}, the encoder outputs {code_dim}")
        if kernel_t % 2:
            raise ValueError(f"state dict: down-conv kernel {kernel_t} is odd; T2M-GPT uses 2 * stride_t")
        sizes = dict(
            input_width=input_width, nb_code=nb_code, code_dim=code_dim, width=width, depth=depth,
            down_t=down_t, stride_t=kernel_t // 2, quantizer="ema_reset" if has_codebook else "orig",
        )
        overlap = sorted(set(unstored) & set(sizes))
        if overlap:
            raise ValueError(f"VQConfig.from_state_dict: {overlap} are read from the shapes and cannot be overridden")
        return cls(**sizes, **unstored)


KEY_PREFIXES = ("vqvae.", "", "module.vqvae.", "module.")  # HumanVQVAE, VQVAE_251, and DataParallel of each


def key_prefix(state):
    """The prefix in front of the VQ-VAE keys, found by the encoder's first conv: `vqvae.` for HumanVQVAE."""
    for prefix in KEY_PREFIXES:
        if f"{prefix}encoder.model.0.weight" in state:
            return prefix
    sample = ", ".join(sorted(state)[:5])
    raise ValueError(
        "state dict: no 'encoder.model.0.weight' under any of the prefixes "
        f"{[p for p in KEY_PREFIXES if p]} or none; not a T2M-GPT VQ-VAE (keys start: {sample})"
    )


def strip_prefixes(state):
    """The keys under `key_prefix`, without it (keys outside that prefix are dropped: use this to read sizes)."""
    prefix = key_prefix(state)
    return {key[len(prefix):]: value for key, value in state.items() if key.startswith(prefix)}


# Modules. torch's default init (U(+-1/sqrt(fan_in)) for weight and bias) so that training from scratch starts
# where the original does.


def _conv(features, in_features, kernel, name, stride=1, padding=0, dilation=1):
    bound = 1.0 / math.sqrt(in_features * kernel)
    return Conv1D(
        features,
        kernel,
        stride=stride,
        padding=padding,  # explicit on both sides: 'SAME' would pad the k=4, s=2 convs asymmetrically
        dilation=dilation,
        kernel_init=nn.initializers.variance_scaling(1.0 / 3.0, "fan_in", "uniform"),
        bias_init=lambda key, shape, dtype=jnp.float32: jax.random.uniform(key, shape, dtype, -bound, bound),
        name=name,
    )


def _mask(x_BTW, valid_BT):
    return x_BTW if valid_BT is None else x_BTW * valid_BT[..., None].astype(x_BTW.dtype)


class ResConv1DBlock(nn.Module):
    """Pre-activation residual block: x + conv2(act(conv1(act(x)))), conv1 dilated with padding = dilation."""

    width: int
    dilation: int
    activation: str

    @nn.compact
    def __call__(self, x_BTW, valid_BT=None):
        act = ACTIVATIONS[self.activation]
        # act(0) = 0 for every activation offered, so a masked input stays masked into conv1.
        h = _conv(self.width, self.width, 3, "conv1", padding=self.dilation, dilation=self.dilation)(act(x_BTW))
        h = _conv(self.width, self.width, 1, "conv2")(act(h))  # k = 1: padded frames cannot leak here
        return _mask(x_BTW + h, valid_BT)


class Resnet1D(nn.Module):
    cfg: "VQConfig"

    @nn.compact
    def __call__(self, x_BTW, valid_BT=None):
        for index, dilation in enumerate(self.cfg.dilations):
            x_BTW = ResConv1DBlock(self.cfg.width, dilation, self.cfg.activation, name=f"model_{index}")(x_BTW, valid_BT)
        return x_BTW


class DownBlock(nn.Module):
    cfg: "VQConfig"

    @nn.compact
    def __call__(self, x_BTW):
        stride = self.cfg.stride_t
        x_BTW = _conv(self.cfg.width, self.cfg.width, 2 * stride, "layers_0", stride=stride, padding=stride // 2)(x_BTW)
        return Resnet1D(self.cfg, name="layers_1")(x_BTW)


class UpBlock(nn.Module):
    cfg: "VQConfig"

    @nn.compact
    def __call__(self, x_BTW, valid_BT=None):
        x_BTW = Resnet1D(self.cfg, name="layers_0")(x_BTW, valid_BT)
        x_BTW = jnp.repeat(x_BTW, 2, axis=1)  # nn.Upsample(scale_factor=2, mode='nearest'), torch index 1
        valid_BT = None if valid_BT is None else jnp.repeat(valid_BT, 2, axis=1)
        x_BTW = _conv(self.cfg.width, self.cfg.width, 3, "layers_2", padding=1)(x_BTW)
        return _mask(x_BTW, valid_BT), valid_BT


class Encoder(nn.Module):
    cfg: "VQConfig"

    @nn.compact
    def __call__(self, x_BTC):
        cfg = self.cfg
        h = nn.relu(_conv(cfg.width, cfg.input_width, 3, "model_0", padding=1)(x_BTC))
        for index in range(cfg.down_t):
            h = DownBlock(cfg, name=f"model_{2 + index}")(h)
        return _conv(cfg.code_dim, cfg.width, 3, f"model_{2 + cfg.down_t}", padding=1)(h)


class Decoder(nn.Module):
    cfg: "VQConfig"

    @nn.compact
    def __call__(self, z_BND, valid_BN=None):
        """[B, N, D] codes -> [B, 2**down_t N, C]; with `valid_BN`, frames past each row's end come out zero."""
        cfg = self.cfg
        h = _mask(nn.relu(_conv(cfg.width, cfg.code_dim, 3, "model_0", padding=1)(_mask(z_BND, valid_BN))), valid_BN)
        valid = valid_BN
        for index in range(cfg.down_t):
            h, valid = UpBlock(cfg, name=f"model_{2 + index}")(h, valid)
        h = _mask(nn.relu(_conv(cfg.width, cfg.width, 3, f"model_{2 + cfg.down_t}", padding=1)(h)), valid)
        out = _conv(cfg.input_width, cfg.width, 3, f"model_{4 + cfg.down_t}", padding=1)(h)
        return _mask(out, valid)


# Public functions: variables in, arrays out. `cfg` is static (hashable) under jit.


def init(key, cfg):
    """Fresh variables. The ema_reset codebook starts at zero, as torch's buffer does: training replaces it from
    the first batch (`ema_init`), a converted checkpoint brings its own."""
    enc_key, dec_key, table_key = jax.random.split(key, 3)
    params = {
        "encoder": Encoder(cfg).init(enc_key, jnp.zeros((1, cfg.frames_per_token, cfg.input_width)))["params"],
        "decoder": Decoder(cfg).init(dec_key, jnp.zeros((1, 1, cfg.code_dim)))["params"],
    }
    if cfg.quantizer == "orig":
        bound = 1.0 / cfg.nb_code
        params["quantizer"] = {
            "embedding": jax.random.uniform(table_key, (cfg.nb_code, cfg.code_dim), jnp.float32, -bound, bound)
        }
        return {"params": params}
    return {"params": params, "vq_stats": {"codebook": jnp.zeros((cfg.nb_code, cfg.code_dim), jnp.float32)}}


def abstract(cfg):
    """ShapeDtypeStructs of `init`'s tree: what converters and loaders validate against."""
    return shapes.init_shapes(init, cfg)


def inference_variables(variables):
    """Only what decoding and encoding read (drops the training-time EMA sums and counts)."""
    out = {"params": variables["params"]}
    if "vq_stats" in variables:
        out["vq_stats"] = {"codebook": variables["vq_stats"]["codebook"]}
    return out


def codebook(variables, cfg):
    """[K, D]: the ema_reset buffer or the orig embedding table."""
    if cfg.quantizer == "orig":
        return variables["params"]["quantizer"]["embedding"]
    return variables["vq_stats"]["codebook"]








def encode_latents(variables, cfg, x_BTC):
    """Encoder output before quantization [B, T // 4, D]."""
    return Encoder(cfg).apply({"params": variables["params"]["encoder"]}, x_BTC)


def encode(variables, cfg, x_BTC):
    """Motion [B, T, C] (normalised features) -> token ids [B, T // 4] (the strided convs floor, like torch)."""
    z_BND = encode_latents(variables, cfg, x_BTC)
    batch, tokens, _ = z_BND.shape
    ids = vq_quantizer.nearest_code(z_BND.reshape(batch * tokens, -1), codebook(variables, cfg), cfg.quantizer)
    return ids.reshape(batch, tokens)


def decode(variables, cfg, ids_BN):
    """Token ids [B, N] (codes in [0, nb_code)) -> normalised features [B, 4 N, C]. Compiles once per N."""
    z_BND = vq_quantizer.lookup(codebook(variables, cfg), ids_BN)
    return Decoder(cfg).apply({"params": variables["params"]["decoder"]}, z_BND)


def decode_padded(variables, cfg, ids_BN, lengths_B):
    """Clips of different token counts in one padded batch: ids [B, N] with row b valid up to lengths_B[b].

    Returns [B, 4 N, C]; row b's first 4 lengths_B[b] frames equal `decode` of its first lengths_B[b] ids and
    the rest are zero (a row of length 0 is all zero). Ids past a row's length are ignored (any value).
    """
    valid_BN = jnp.arange(ids_BN.shape[1])[None, :] < lengths_B[:, None]
    z_BND = vq_quantizer.lookup(codebook(variables, cfg), jnp.where(valid_BN, ids_BN, 0))
    return Decoder(cfg).apply({"params": variables["params"]["decoder"]}, z_BND, valid_BN)


def pad_token_rows(rows, max_tokens=None):
    """Id sequences of any lengths -> (ids [B, Nmax] int32, lengths [B] int32) for `decode_padded`.

    Nmax is `max_tokens` if given, else the token bucket of the longest row (t2mjax.core.buckets). Padding ids are 0 (ignored); an empty
    row is allowed and decodes to no frames.
    """
    if len(rows) == 0:
        raise ValueError("rows: need at least one row")
    lengths = np.array([len(row) for row in rows], np.int32)
    width = buckets.token_bucket(int(lengths.max())) if max_tokens is None else max_tokens
    if lengths.max() > width:
        raise ValueError(f"max_tokens: {width} is shorter than the longest row ({lengths.max()} tokens)")
    ids = np.zeros((len(rows), width), np.int32)
    for index, row in enumerate(rows):
        ids[index, : len(row)] = np.asarray(row, np.int32)
    return ids, lengths


class VQOutput(NamedTuple):
    features_BTC: jax.Array  # reconstruction [B, 4 (T // 4), C]
    commit_loss: jax.Array  # scalar; see vq_quantizer.commitment_loss
    perplexity: jax.Array  # scalar, of this batch's code histogram
    ids_BN: jax.Array
    latents_BND: jax.Array  # encoder output, what the EMA update consumes


def forward(variables, cfg, x_BTC):
    """Encode, quantize with a straight-through gradient, decode (HumanVQVAE.forward). No state changes."""
    z_BND = encode_latents(variables, cfg, x_BTC)
    batch, tokens, width = z_BND.shape
    z_ND = z_BND.reshape(batch * tokens, width)
    table_KD = codebook(variables, cfg)
    if cfg.quantizer == "ema_reset":
        table_KD = jax.lax.stop_gradient(table_KD)
    ids_N = vq_quantizer.nearest_code(z_ND, table_KD, cfg.quantizer)
    quantized_ND = vq_quantizer.lookup(table_KD, ids_N)
    loss = vq_quantizer.commitment_loss(z_ND, quantized_ND, cfg.quantizer)
    ppl = vq_quantizer.perplexity(vq_quantizer.code_counts(ids_N, cfg.nb_code), cfg.quantizer)
    passed_BND = vq_quantizer.straight_through(z_ND, quantized_ND).reshape(batch, tokens, width)
    features = Decoder(cfg).apply({"params": variables["params"]["decoder"]}, passed_BND)
    return VQOutput(features, loss, ppl, ids_N.reshape(batch, tokens), z_BND)


def ema_init(variables, cfg, x_BTC, key):
    """Training state from a first batch, as torch's first training forward does: returns `variables` with
    vq_stats = {codebook, code_sum, code_count}. `key` draws the tiling noise when the batch has fewer than
    nb_code latent vectors. (Resuming from a converted checkpoint instead: `ema_resume`.)"""
    if cfg.quantizer != "ema_reset":
        raise ValueError(f"quantizer: ema_init is for ema_reset, this config uses {cfg.quantizer!r}")
    z_BND = encode_latents(variables, cfg, x_BTC)
    stats = vq_quantizer.ema_init(z_BND.reshape(-1, cfg.code_dim), cfg.nb_code, key)
    return {**variables, "vq_stats": stats}


def ema_resume(variables, cfg):
    """Training state around a trained codebook: sums = codebook, counts = 1 (the state right after an init).

    torch does not save its EMA statistics and re-initialises the codebook from the first batch on resume;
    use `ema_init` for that behaviour.
    """
    if cfg.quantizer != "ema_reset":
        raise ValueError(f"quantizer: ema_resume is for ema_reset, this config uses {cfg.quantizer!r}")
    table = variables["vq_stats"]["codebook"]
    stats = {"codebook": table, "code_sum": table, "code_count": jnp.ones((cfg.nb_code,), table.dtype)}
    return {**variables, "vq_stats": stats}


def forward_train(variables, cfg, x_BTC, key):
    """A training-mode forward: (VQOutput, new variables). ema_reset also steps its EMA / code reset on this
    batch (after quantizing with the old codebook, as torch does); `key` draws the reset noise. orig has no
    state, so its variables come back unchanged and `key` is unused.
    """
    out = forward(variables, cfg, x_BTC)
    if cfg.quantizer == "orig":
        return out, variables
    if set(variables["vq_stats"]) != {"codebook", "code_sum", "code_count"}:
        raise ValueError("variables: vq_stats needs code_sum and code_count to train; build them with ema_init or ema_resume")
    stats = vq_quantizer.ema_update(
        variables["vq_stats"], out.latents_BND.reshape(-1, cfg.code_dim), out.ids_BN.reshape(-1), cfg.mu, key
    )
    return out, {**variables, "vq_stats": stats}

"""t2mjax.vq against the PyTorch reference written from T2M_GPT_SPEC.md section 1 (tests/reference/vq.py)."""

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import torch

from convert.vq import convert_state_dict
from t2mjax.core import buckets
from t2mjax import vq
from tests.conftest import SHARED
from tests.reference.vq import ReferenceVQVAE

pytestmark = pytest.mark.torch

SPEC = SHARED / "docs" / "T2M_GPT_SPEC.md"
TOKEN_COUNTS = (1, 16, 49, 50, 150)
BATCHES = (1, 8)
DECODE_ATOL = 1e-4  # the bound on decoded features, normalised units
TINY = dict(nb_code=64, code_dim=32, width=32)


def _reference(seed, **sizes):
    torch.manual_seed(seed)
    ref = ReferenceVQVAE(**sizes).eval()
    if sizes.get("quantizer", "ema_reset") == "ema_reset":
        # The buffer starts at zero; give it codes spread like the encoder's output so ids are diverse.
        with torch.no_grad():
            width = ref.vqvae.encoder.model[0].in_channels
            latents = ref(torch.randn(2, 64, width))[4]
            flat = latents.reshape(-1, latents.shape[-1])
            table = flat.mean(0) + flat.std(0) * torch.randn(ref.vqvae.quantizer.nb_code, flat.shape[1])
            ref.vqvae.quantizer.codebook.copy_(table)
    return ref


def _pair(seed, **sizes):
    ref = _reference(seed, **sizes)
    variables, cfg = convert_state_dict({k: v.numpy() for k, v in ref.state_dict().items()})
    return ref, variables, cfg


@pytest.fixture(scope="module")
def tiny_263():
    return _pair(0, input_width=263, **TINY)


@pytest.fixture(scope="module")
def full_310():
    return _pair(2, input_width=310)  # the released body's sizes: 19.6 M parameters


def _spec_listing():
    """(key, shape) rows of the spec's 67-key table (section 1.5) and its 310-d replacements (section 1.6)."""
    text = SPEC.read_text()
    table = text[text.index("### 1.5 Full VQ state_dict"): text.index("### 1.6")]
    rows = [(k, tuple(int(n) for n in s.split(",") if n.strip())) for k, s in re.findall(r"\| `([^`]+)` \| \(([\d, ]+)\)", table)]
    section = text[text.index("### 1.6"): text.index("### 1.7")]
    changed = {k: tuple(int(n) for n in s.split(",") if n.strip()) for k, s in re.findall(r"`([^`]+)`:.*→ \*\*\(([\d, ]+)\)\*\*", section)}
    return rows, changed


def test_reference_state_dict_is_the_spec_listing():
    rows, changed = _spec_listing()
    assert len(rows) == 67 and len(changed) == 3
    for width, expected in ((263, rows), (310, [(k, changed.get(k, s)) for k, s in rows])):
        state = ReferenceVQVAE(input_width=width).state_dict()
        assert [(k, tuple(v.shape)) for k, v in state.items()] == expected
        assert all(v.dtype == torch.float32 for v in state.values())


@pytest.mark.parametrize("width, params", [(263, 19_436_807), (310, 19_581_238)])  # spec 1.5 and 1.6
def test_released_sizes_have_the_spec_parameter_count(width, params):
    tree = vq.abstract(vq.VQConfig(input_width=width))
    assert sum(int(np.prod(leaf.shape)) for leaf in jax.tree_util.tree_leaves(tree["params"])) == params
    assert tree["vq_stats"]["codebook"].shape == (512, 512)


@pytest.mark.parametrize(
    "sizes",
    [
        dict(input_width=263),
        dict(input_width=310, nb_code=48, code_dim=24, width=40, depth=2, down_t=3),
        dict(input_width=251, nb_code=16, code_dim=8, width=16, depth=4, down_t=1, quantizer="orig"),
    ],
)
def test_config_from_state_dict_reads_every_size(sizes):
    state = {k: v.numpy() for k, v in ReferenceVQVAE(**sizes).state_dict().items()}
    assert vq.VQConfig.from_state_dict(state) == vq.VQConfig(**sizes)
    assert vq.VQConfig.from_state_dict({"module." + k: v for k, v in state.items()}) == vq.VQConfig(**sizes)


def test_config_validates_and_round_trips():
    cfg = vq.VQConfig(input_width=310, quantizer="orig", mu=0.9)
    assert vq.VQConfig.from_dict(cfg.to_dict()) == cfg
    assert cfg.dilations == (9, 3, 1) and cfg.frames_per_token == 4
    for bad, field in [
        (dict(quantizer="ema"), "quantizer"),
        (dict(stride_t=3), "stride_t"),
        (dict(width=0), "width"),
        (dict(mu=1.0), "mu"),
        (dict(activation="tanh"), "activation"),
    ]:
        with pytest.raises(ValueError, match=field):
            vq.VQConfig(**bad)
    with pytest.raises(ValueError, match="unknown fields"):
        vq.VQConfig.from_dict({**cfg.to_dict(), "beta": 1.0})


def _check_decode_grid(ref, variables, cfg, seed):
    rng = np.random.default_rng(seed)
    decode = jax.jit(vq.decode, static_argnums=1)
    for tokens in TOKEN_COUNTS:
        for batch in BATCHES:
            ids = rng.integers(0, cfg.nb_code, size=(batch, tokens))
            want = ref.decode(torch.from_numpy(ids)).numpy()
            got = np.asarray(decode(variables, cfg, jnp.asarray(ids, jnp.int32)))
            assert got.shape == (batch, 4 * tokens, cfg.input_width)
            np.testing.assert_allclose(got, want, atol=DECODE_ATOL, rtol=0, err_msg=f"N={tokens} B={batch}")


@pytest.mark.slow
def test_decode_parity_tiny_263(tiny_263):
    _check_decode_grid(*tiny_263, seed=10)


@pytest.mark.slow
def test_decode_parity_full_size_310(full_310):
    _check_decode_grid(*full_310, seed=11)


@pytest.mark.slow
@pytest.mark.parametrize("pair", ["tiny_263", "full_310"])
def test_encode_ids_identical(pair, request):
    ref, variables, cfg = request.getfixturevalue(pair)
    rng = np.random.default_rng(12)
    cases = ((1, 64), (8, 196)) if pair == "full_310" else ((1, 64), (8, 196), (3, 203))  # 203 frames floor to 50
    for batch, frames in cases:
        x = rng.standard_normal((batch, frames, cfg.input_width)).astype(np.float32)
        want = ref.encode(torch.from_numpy(x)).numpy()
        got = np.asarray(vq.encode(variables, cfg, jnp.asarray(x)))
        assert got.shape == (batch, frames // 4)
        np.testing.assert_array_equal(got, want)
        assert len(np.unique(want)) > min(8, want.size // 2)  # a collapsed id map would prove little


@pytest.mark.slow
@pytest.mark.parametrize("quantizer", ["ema_reset", "orig"])
def test_forward_matches_reference_values_and_gradients(quantizer):
    ref, variables, cfg = _pair(3, input_width=263, quantizer=quantizer, **TINY)
    x = np.random.default_rng(13).standard_normal((4, 64, 263)).astype(np.float32)

    out, commit, ppl, ids, _ = ref(torch.from_numpy(x))
    (out.square().mean() + 0.02 * commit).backward()

    def loss(params):
        result = vq.forward({**variables, "params": params}, cfg, jnp.asarray(x))
        return jnp.mean(result.features_BTC**2) + 0.02 * result.commit_loss, result

    grads, result = jax.jit(jax.grad(loss, has_aux=True))(variables["params"])
    np.testing.assert_array_equal(np.asarray(result.ids_BN), ids.numpy())
    np.testing.assert_allclose(np.asarray(result.features_BTC), out.detach().numpy(), atol=1e-5, rtol=0)
    np.testing.assert_allclose(float(result.commit_loss), commit.item(), rtol=1e-5)
    np.testing.assert_allclose(float(result.perplexity), ppl.item(), rtol=1e-5)
    # Straight-through: the reconstruction's gradient reaches the encoder's first conv.
    torch_grads = {
        ("encoder", "model_0"): ref.vqvae.encoder.model[0].weight.grad,
        ("decoder", "model_0"): ref.vqvae.decoder.model[0].weight.grad,
    }
    for (part, layer), want in torch_grads.items():
        got = np.asarray(grads[part][layer]["kernel"]).transpose(2, 1, 0)
        scale = np.abs(want.numpy()).max()
        assert scale > 0
        np.testing.assert_allclose(got, want.numpy(), atol=1e-4 * scale, rtol=0)
    if quantizer == "orig":
        want = ref.vqvae.quantizer.embedding.weight.grad.numpy()
        np.testing.assert_allclose(np.asarray(grads["quantizer"]["embedding"]), want, atol=1e-4 * np.abs(want).max())


def _train_reference(ref):
    ref.train()
    ref.vqvae.quantizer.init = False  # as after construction: the first training forward initialises
    ref.vqvae.quantizer.generator = torch.Generator().manual_seed(0)
    return ref


def _assert_stats(stats, quantizer, atol=1e-5):
    np.testing.assert_allclose(np.asarray(stats["code_count"]), quantizer.code_count.numpy(), atol=atol, rtol=0)
    np.testing.assert_allclose(np.asarray(stats["code_sum"]), quantizer.code_sum.numpy(), atol=atol, rtol=0)


@pytest.mark.slow
def test_ema_update_matches_reference_when_batch_has_enough_vectors():
    ref, variables, cfg = _pair(4, input_width=263, **TINY)
    ref = _train_reference(ref)
    rng = np.random.default_rng(14)
    train_step = jax.jit(vq.forward_train, static_argnums=1)
    state = None
    for step in range(3):  # 8 x 16 = 128 latent vectors >= 64 codes: init and resets are deterministic
        x = rng.standard_normal((8, 64, 263)).astype(np.float32)
        out, commit, ppl, ids, _ = ref(torch.from_numpy(x))
        if state is None:  # torch's first training forward initialises from this batch, then updates
            state = vq.ema_init(variables, cfg, jnp.asarray(x), jax.random.key(0))
        result, state = train_step(state, cfg, jnp.asarray(x), jax.random.key(step))
        np.testing.assert_array_equal(np.asarray(result.ids_BN), ids.numpy())
        np.testing.assert_allclose(float(result.perplexity), ppl.item(), rtol=1e-5)
        np.testing.assert_allclose(float(result.commit_loss), commit.item(), rtol=1e-5)
        np.testing.assert_allclose(np.asarray(result.features_BTC), out.detach().numpy(), atol=1e-5, rtol=0)
        _assert_stats(state["vq_stats"], ref.vqvae.quantizer)
        np.testing.assert_allclose(np.asarray(state["vq_stats"]["codebook"]), ref.vqvae.quantizer.codebook.numpy(), atol=1e-5, rtol=0)
    used = ref.vqvae.quantizer.code_count.numpy() >= 1.0
    assert 0 < used.sum() < cfg.nb_code  # both the EMA mean and the reset branch were exercised


@pytest.mark.slow
def test_ema_update_with_tiling_noise_matches_in_its_deterministic_parts():
    ref, variables, cfg = _pair(5, input_width=263, **TINY)
    ref = _train_reference(ref)
    rng = np.random.default_rng(15)
    noise_std = 0.01 / np.sqrt(cfg.code_dim)
    first = rng.standard_normal((1, 64, 263)).astype(np.float32)  # 16 latent vectors < 64 codes: tiled + noise

    # The first training forward's init: the tiled batch plus noise of the spec's scale; sums = codebook, counts 1.
    ref(torch.from_numpy(first))
    init = vq.ema_init(variables, cfg, jnp.asarray(first), jax.random.key(1))["vq_stats"]
    latents = np.asarray(vq.encode_latents(variables, cfg, jnp.asarray(first))).reshape(-1, cfg.code_dim)
    tiled = np.tile(latents, (cfg.nb_code // len(latents), 1))
    noise = np.asarray(init["codebook"]) - tiled
    assert 0.8 * noise_std < noise.std() < 1.2 * noise_std and abs(noise.mean()) < 0.1 * noise_std
    np.testing.assert_array_equal(np.asarray(init["code_sum"]), np.asarray(init["codebook"]))
    np.testing.assert_array_equal(np.asarray(init["code_count"]), np.ones(cfg.nb_code, np.float32))

    # A training step from the same state in both: everything but the reset rows' noise is deterministic.
    quantizer = ref.vqvae.quantizer
    start = {"codebook": quantizer.codebook.numpy().copy(), "code_sum": quantizer.code_sum.numpy().copy(),
             "code_count": quantizer.code_count.numpy().copy()}
    second = rng.standard_normal((1, 64, 263)).astype(np.float32)
    out, commit, ppl, ids, z = ref(torch.from_numpy(second))
    state = {**variables, "vq_stats": {k: jnp.asarray(v) for k, v in start.items()}}
    result, state = vq.forward_train(state, cfg, jnp.asarray(second), jax.random.key(2))
    stats = state["vq_stats"]
    np.testing.assert_array_equal(np.asarray(result.ids_BN), ids.numpy())
    np.testing.assert_allclose(np.asarray(result.features_BTC), out.detach().numpy(), atol=1e-5, rtol=0)
    np.testing.assert_allclose(float(result.perplexity), ppl.item(), rtol=1e-5)
    np.testing.assert_allclose(float(result.commit_loss), commit.item(), rtol=1e-5)
    _assert_stats(stats, quantizer)
    used = quantizer.code_count.numpy() >= 1.0
    np.testing.assert_array_equal(np.asarray(stats["code_count"]) >= 1.0, used)
    assert 0 < used.sum() < cfg.nb_code
    np.testing.assert_allclose(np.asarray(stats["codebook"])[used], quantizer.codebook.numpy()[used], atol=1e-5, rtol=0)
    batch_tiled = np.tile(z.detach().numpy().reshape(-1, cfg.code_dim), (cfg.nb_code // 16, 1))
    for name, table in (("jax", np.asarray(stats["codebook"])), ("torch", quantizer.codebook.numpy())):
        reset_noise = table[~used] - batch_tiled[~used]
        assert np.abs(reset_noise).max() < 6 * noise_std, name  # a reset row is its batch vector plus small noise
        assert reset_noise.std() > 0.5 * noise_std, name


@pytest.mark.slow  # counts compilations
def test_decode_padded_compiles_once_per_bucket_and_equals_unpadded(tiny_263):
    ref, variables, cfg = tiny_263
    rng = np.random.default_rng(16)
    padded = jax.jit(vq.decode_padded, static_argnums=1)
    unpadded = jax.jit(vq.decode, static_argnums=1)
    bucket = buckets.token_bucket(9)
    assert bucket == 16 and buckets.token_bucket(16) == 16 and buckets.token_bucket(50) == 64
    for tokens in range(1, bucket + 1):
        rows = [rng.integers(0, cfg.nb_code, size=tokens), rng.integers(0, cfg.nb_code, size=bucket + 1 - tokens)]
        ids, lengths = vq.pad_token_rows(rows)
        ids[0, tokens:] = cfg.nb_code + 7  # ids past a row's end are ignored, whatever they hold
        out = np.asarray(padded(variables, cfg, jnp.asarray(ids), jnp.asarray(lengths)))
        assert out.shape == (2, 4 * bucket, cfg.input_width)
        for row, length in zip(range(2), lengths):
            assert not out[row, 4 * length:].any()
        if tokens in (1, 7, 16):  # each unpadded length is a compilation of its own: check a few
            for row, length in zip(range(2), lengths):
                want = np.asarray(unpadded(variables, cfg, jnp.asarray(rows[row][None], jnp.int32)))[0]
                np.testing.assert_allclose(out[row, : 4 * length], want, atol=1e-5, rtol=0)
            want = ref.decode(torch.from_numpy(rows[0][None])).numpy()[0]  # and the reference, as unpadded
            np.testing.assert_allclose(out[0, : 4 * tokens], want, atol=DECODE_ATOL, rtol=0)
    assert padded._cache_size() == 1  # 16 token counts, one compilation
    ids, lengths = vq.pad_token_rows([rng.integers(0, cfg.nb_code, size=bucket + 1)])
    padded(variables, cfg, jnp.asarray(ids), jnp.asarray(lengths))
    assert ids.shape[1] == 32 and padded._cache_size() == 2  # the next bucket is a new shape


@pytest.mark.slow
def test_decode_padded_empty_rows_and_padding_rows(tiny_263):
    _, variables, cfg = tiny_263
    ids = jnp.zeros((2, 16), jnp.int32)
    out = np.asarray(vq.decode_padded(variables, cfg, ids, jnp.array([0, 4])))
    assert not out[0].any() and out[1, :16].any() and not out[1, 16:].any()  # an empty row has no frames
    with pytest.raises(ValueError, match="max_tokens"):
        vq.pad_token_rows([[1, 2, 3]], max_tokens=2)


@pytest.mark.slow
def test_jit_equals_eager(tiny_263):
    _, variables, cfg = tiny_263
    x = jnp.asarray(np.random.default_rng(17).standard_normal((2, 24, 263)), jnp.float32)
    with jax.disable_jit():
        ids_eager = vq.encode(variables, cfg, x)
        out_eager = vq.decode(variables, cfg, ids_eager)
    ids_jit = jax.jit(vq.encode, static_argnums=1)(variables, cfg, x)
    np.testing.assert_array_equal(np.asarray(ids_jit), np.asarray(ids_eager))
    np.testing.assert_allclose(np.asarray(jax.jit(vq.decode, static_argnums=1)(variables, cfg, ids_jit)),
                               np.asarray(out_eager), atol=1e-5, rtol=0)

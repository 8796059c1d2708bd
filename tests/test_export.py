"""convert/export_vq.py and convert/export_gpt.py: JAX trees back to T2M-GPT's PyTorch checkpoints."""

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import torch

from convert import export_gpt, export_vq
from convert import gpt as convert_gpt
from convert import vq as convert_vq
from t2mjax.persistence import components
from t2mjax import gpt, vq
from t2mjax.testing.configs import tiny_gpt
from tests.conftest import SHARED
from tests.numpy_init import random_variables
from tests.reference import gpt as reference_gpt
from tests.reference.vq import ReferenceVQVAE

pytestmark = pytest.mark.torch

SPEC = (SHARED / "docs" / "T2M_GPT_SPEC.md").read_text()
VQ_TINY = dict(input_width=310, nb_code=32, code_dim=16, width=24, depth=2)


def _shape(text):
    return tuple(int(n) for n in text.split(",") if n.strip())


def _spec_vq_keys(input_width):
    """(key, shape) in the order of the spec's 67-key table (1.5), with 1.6's three 310-d shapes."""
    table = SPEC[SPEC.index("### 1.5 Full VQ state_dict"): SPEC.index("### 1.6")]
    rows = [(key, _shape(shape)) for key, shape in re.findall(r"^\| `(vqvae\.[^`]+)` \| \(([\d, ]+)\)", table, re.M)]
    if input_width == 310:
        section = SPEC[SPEC.index("### 1.6"): SPEC.index("### 1.7")]
        found = re.findall(r"`(vqvae\.[^`]+)`: .*→ \*\*\(([\d, ]+)\)\*\*", section)
        changed = {key: _shape(shape) for key, shape in found}
        assert len(changed) == 3
        rows = [(key, changed.get(key, shape)) for key, shape in rows]
    return rows


def _spec_seed_gpt_keys():
    """(key, shape) of the literal Appendix A listing (seed GPT, 144 keys, in state_dict order)."""
    listing = SPEC[SPEC.index("## Appendix A"):]
    listing = listing[listing.index("```text"): listing.index("```", listing.index("```text") + 3)]
    return [(key, _shape(shape)) for key, shape in re.findall(r"^(trans_\S+)\s+\(([\d, ]+)\)$", listing, re.M)]


def _zeros(abstract):
    return jax.tree_util.tree_map(lambda leaf: np.zeros(leaf.shape, leaf.dtype), abstract)


def _random_vq(cfg, seed=0):
    return random_variables(vq.abstract(cfg), seed, std=0.1)


def _random_gpt(cfg, seed=0):
    return random_variables(gpt.abstract(cfg), seed)


def _assert_bitwise(a, b):
    jax.tree_util.tree_map(np.testing.assert_array_equal, a, b)
    assert jax.tree_util.tree_structure(a) == jax.tree_util.tree_structure(b)


@pytest.mark.parametrize("input_width", [263, 310])
def test_vq_keys_are_the_spec_table(input_width):
    cfg = vq.VQConfig(input_width=input_width)  # the released sizes
    state = export_vq.state_dict(_zeros(vq.abstract(cfg)), cfg)
    expected = _spec_vq_keys(input_width)
    assert len(expected) == 67
    assert [(key, value.shape) for key, value in state.items()] == expected
    assert all(value.dtype == np.float32 for value in state.values())


@pytest.mark.slow
def test_gpt_keys_are_the_spec_listing():
    state = export_gpt.state_dict(_zeros(gpt.abstract(gpt.SEED_CONFIG)), gpt.SEED_CONFIG)
    expected = _spec_seed_gpt_keys()
    assert len(expected) == 144
    assert [(key, value.shape) for key, value in state.items()] == expected
    # The released model's layout: the same pattern with blocks 0..8 in both halves, 8 + 17 * 18 = 314 keys
    # (spec 2.3); a narrow width keeps the test small, the shapes at 512 are checked above.
    nine = gpt.GPTConfig(embed_dim=64, num_layers=9, n_head=16)
    released = export_gpt.state_dict(_zeros(gpt.abstract(nine)), nine)
    assert len(released) == 314

    block = [key.split(".blocks.0.")[1] for key, _ in expected if key.startswith("trans_base.blocks.0.")]
    top = [key for key, _ in expected if ".blocks." not in key]  # 4 before the base blocks, pos_embed.embed, 3 after
    assert len(block) == 17 and top[4] == "trans_base.pos_embed.embed"
    want = (top[:4] + [f"trans_base.blocks.{i}.{suffix}" for i in range(9) for suffix in block] + [top[4]]
            + [f"trans_head.blocks.{i}.{suffix}" for i in range(9) for suffix in block] + top[5:])
    assert list(released) == want


@pytest.mark.slow  # exports PyTorch files
@pytest.mark.parametrize("quantizer", ["ema_reset", "orig"])
def test_vq_round_trip_through_torch_is_the_identity(tmp_path, quantizer):
    cfg = vq.VQConfig(**VQ_TINY, quantizer=quantizer)
    variables = _random_vq(cfg)
    path = export_vq.save(tmp_path / "vqvae.pth", variables, cfg)
    saved = torch.load(path, map_location="cpu", weights_only=True)
    assert list(saved) == ["net"]
    model = ReferenceVQVAE(**VQ_TINY, quantizer=quantizer)
    model.load_state_dict(saved["net"], strict=True)
    back, back_cfg = convert_vq.convert_state_dict({k: v.numpy() for k, v in model.state_dict().items()})
    assert back_cfg == cfg
    _assert_bitwise(back, variables)
    ids = np.random.default_rng(0).integers(0, cfg.nb_code, (2, 12))
    decoded = jax.jit(vq.decode, static_argnums=1)(variables, cfg, jnp.asarray(ids, jnp.int32))
    np.testing.assert_allclose(np.asarray(decoded), model.decode(torch.from_numpy(ids)).numpy(), atol=1e-4, rtol=0)
    with pytest.raises(FileExistsError, match="--force"):
        export_vq.save(path, variables, cfg)


@pytest.mark.slow  # exports PyTorch files
def test_gpt_export_loads_strictly_gives_the_same_logits_and_converts_back(tmp_path):
    cfg = tiny_gpt()
    variables = _random_gpt(cfg)
    table = np.random.default_rng(1).normal(0, 0.02, (cfg.block_size, cfg.embed_dim)).astype(np.float32)
    path = export_gpt.save(tmp_path / "net_last.pth", variables, cfg, pos_embedding=table)
    saved = torch.load(path, map_location="cpu", weights_only=True)
    assert list(saved) == ["trans"]
    model = reference_gpt.from_config(cfg)
    model.load_state_dict(saved["trans"], strict=True)
    np.testing.assert_array_equal(saved["trans"]["trans_base.pos_embedding.weight"].numpy(), table)
    np.testing.assert_array_equal(saved["trans"]["trans_head.blocks.1.attn.mask"].numpy(),
                                  np.tril(np.ones((cfg.block_size, cfg.block_size)))[None, None])
    np.testing.assert_allclose(saved["trans"]["trans_base.pos_embed.embed"].numpy(),
                               reference_gpt.PositionEmbedding(cfg.block_size, cfg.embed_dim).embed.detach().numpy(),
                               atol=1e-6, rtol=0)

    rng = np.random.default_rng(2)
    cond = rng.standard_normal((3, cfg.clip_dim)).astype(np.float32)
    ids = rng.integers(0, cfg.pad_id + 1, (3, cfg.max_context))  # codes, END and PAD as inputs
    with torch.no_grad():
        torch_logits = model(torch.from_numpy(ids), torch.from_numpy(cond)).numpy()
    np.testing.assert_allclose(np.asarray(gpt.logits(variables, cfg, jnp.asarray(cond), jnp.asarray(ids, jnp.int32))),
                               torch_logits, atol=1e-4, rtol=0)

    state = {k: v.numpy() for k, v in model.state_dict().items()}
    back, back_cfg, _ = convert_gpt.convert_state_dict(state, n_head=cfg.n_head)
    assert back_cfg == cfg
    _assert_bitwise(back, variables)


@pytest.mark.slow  # exports PyTorch files
def test_cli_exports_components_and_copies_the_unused_table(tmp_path, capsys):
    cfg = tiny_gpt()
    variables = _random_gpt(cfg, seed=3)
    components.save(tmp_path / "gpt", "gpt", variables, cfg)
    original = reference_gpt.randomize_(reference_gpt.from_config(cfg), 4)
    torch.save({"trans": original.state_dict()}, tmp_path / "original.pth")
    out = tmp_path / "exported.pth"
    assert export_gpt.main([str(tmp_path / "gpt"), str(out), "--like", str(tmp_path / "original.pth")]) == 0
    assert f"({8 + 17 * 2 * cfg.num_layers} keys)" in capsys.readouterr().out
    exported = torch.load(out, weights_only=True)["trans"]
    assert len(exported) == 8 + 17 * 2 * cfg.num_layers
    np.testing.assert_array_equal(exported["trans_base.pos_embedding.weight"].numpy(),
                                  original.state_dict()["trans_base.pos_embedding.weight"].numpy())
    assert export_gpt.main([str(tmp_path / "gpt"), str(out)]) == 1
    assert "already exists" in capsys.readouterr().err

    vq_cfg = vq.VQConfig(**VQ_TINY)
    components.save(tmp_path / "vq", "vq", _random_vq(vq_cfg), vq_cfg)
    assert export_vq.main([str(tmp_path / "vq"), str(tmp_path / "vqvae.pth")]) == 0
    ReferenceVQVAE(**VQ_TINY).load_state_dict(torch.load(tmp_path / "vqvae.pth", weights_only=True)["net"], strict=True)
    assert export_vq.main([str(tmp_path / "gpt"), str(tmp_path / "wrong.pth")]) == 1
    assert "expected 'vq'" in capsys.readouterr().err


def test_export_refuses_a_tree_of_another_config():
    cfg = tiny_gpt()
    with pytest.raises(ValueError, match="GPT export: the parameter tree does not match its config"):
        export_gpt.state_dict(_random_gpt(cfg), tiny_gpt(embed_dim=16))
    with pytest.raises(ValueError, match=r"pos_embedding: expected shape \(12, 32\)"):
        export_gpt.state_dict(_random_gpt(cfg), cfg, pos_embedding=np.zeros((51, 32)))

"""convert/gpt.py on state dicts built by the reference module with the real key layout."""


import json

import jax
import numpy as np
import pytest
import torch

from convert import gpt as convert_gpt
from t2mjax.persistence import checkpoint, components
from t2mjax import gpt
from t2mjax.testing.configs import tiny_gpt
from tests.reference import gpt as reference

pytestmark = pytest.mark.torch

CFG = tiny_gpt()


def state_of(cfg, seed=0):
    return reference.state_dict_numpy(reference.randomize_(reference.from_config(cfg), seed))


@pytest.fixture(scope="module")
def tiny_state():
    return state_of(CFG)


def test_seed_layout_has_144_keys_and_converts():
    state = state_of(gpt.SEED_CONFIG)
    assert len(state) == 144
    params, cfg, report = convert_gpt.convert_state_dict(state, n_head=8)
    assert cfg == gpt.SEED_CONFIG
    assert report["ignored_all_zero"] == []
    leaves = jax.tree_util.tree_leaves(params)
    # Everything but the masks, the sinusoid and the unused learned position table is a parameter; each
    # block's 6 query / key / value tensors become the 2 of its fused qkv.
    skipped = 8 + 2  # 8 masks, the sinusoid, the learned table
    fused_away = 8 * (6 - 2)
    assert sum(1 for key in state if not key.endswith("attn.mask")) - 2 - fused_away == len(leaves)
    assert len(leaves) == 144 - skipped - fused_away
    assert sum(leaf.size for leaf in leaves) == 26_060_800 - 2 * 51 * 512  # spec's count less the two tables


@pytest.mark.slow
def test_released_layout_has_314_keys_and_nine_layers_per_half():
    cfg = gpt.GPTConfig(num_vq=16, embed_dim=32, clip_dim=24, block_size=51, num_layers=9, n_head=4, fc_rate=4)
    state = state_of(cfg)
    assert len(state) == 314
    params, inferred, _ = convert_gpt.convert_state_dict(state, n_head=4)
    assert inferred == cfg
    checkpoint.check_tree_matches(params, gpt.abstract(cfg), "9 per half")


def test_mapping_transposes_linears_and_keeps_embeddings(tiny_state):
    params = convert_gpt.convert_state_dict(tiny_state, n_head=4)[0]["params"]
    qkv = params["trans_head"]["blocks_1"]["attn"]["qkv"]
    width = qkv["kernel"].shape[0]
    for index, name in enumerate(("query", "key", "value")):  # fused column blocks, in q, k, v order
        columns = slice(index * width, (index + 1) * width)
        np.testing.assert_array_equal(qkv["kernel"][:, columns], tiny_state[f"trans_head.blocks.1.attn.{name}.weight"].T)
        np.testing.assert_array_equal(qkv["bias"][columns], tiny_state[f"trans_head.blocks.1.attn.{name}.bias"])
    np.testing.assert_array_equal(params["trans_base"]["blocks_0"]["mlp"]["2"]["bias"], tiny_state["trans_base.blocks.0.mlp.2.bias"])
    np.testing.assert_array_equal(params["trans_base"]["tok_emb"]["embedding"], tiny_state["trans_base.tok_emb.weight"])
    np.testing.assert_array_equal(params["trans_head"]["ln_f"]["scale"], tiny_state["trans_head.ln_f.weight"])
    assert "bias" not in params["trans_head"]["head"]


@pytest.mark.slow
def test_cli_round_trip(tmp_path, tiny_state):
    source = tmp_path / "net_last.pth"
    torch.save({"trans": {key: torch.from_numpy(value) for key, value in tiny_state.items()}}, source)
    out = tmp_path / "gpt"
    assert convert_gpt.main([str(source), str(out), "--heads", "4"]) == 0
    loaded = components.load(str(out), "gpt")
    params, cfg = loaded.variables, loaded.config
    assert cfg == CFG
    expected, _, _ = convert_gpt.convert_state_dict(tiny_state, n_head=4)
    jax.tree_util.tree_map(np.testing.assert_array_equal, params, expected)
    assert loaded.meta["conversion"]["n_head_from"] == "--heads"
    assert loaded.meta["conversion"]["num_keys"] == len(tiny_state)
    assert convert_gpt.main([str(source), str(out), "--heads", "4"]) == 1  # exists: refused, with --force named
    assert convert_gpt.main([str(source), str(out), "--heads", "4", "--force"]) == 0


def test_heads_from_config_file_or_default(tmp_path, tiny_state):
    config = tmp_path / "gpt.json"
    config.write_text(json.dumps({"config": CFG.to_dict()}))
    assert convert_gpt.heads_from(None, str(config)) == (4, str(config))
    heads, source = convert_gpt.heads_from(None, None)
    assert heads == 8 and "default" in source
    with pytest.raises(ValueError, match="not both"):
        convert_gpt.heads_from(4, str(config))
    with pytest.raises(ValueError, match="n_head"):
        convert_gpt.convert_state_dict(tiny_state, n_head=5)  # 32 is not divisible by 5


def test_all_zero_extras_are_accepted_and_reported(tiny_state):
    state = dict(tiny_state, **{"trans_base.constraint_emb.weight": np.zeros((32, 6), np.float32)})
    _, _, report = convert_gpt.convert_state_dict(state, n_head=4)
    assert report["ignored_all_zero"] == ["trans_base.constraint_emb.weight (32, 6)"]


def test_unknown_nonzero_and_missing_keys_fail_listing_them(tiny_state):
    state = dict(tiny_state, **{"trans_base.constraint_emb.weight": np.ones((32, 6), np.float32)})
    del state["trans_head.blocks.1.mlp.2.bias"]
    with pytest.raises(ValueError) as error:
        convert_gpt.convert_state_dict(state, n_head=4)
    message = str(error.value)
    assert "missing keys (1): trans_head.blocks.1.mlp.2.bias" in message
    assert "unexpected keys (1): trans_base.constraint_emb.weight" in message


def test_recomputable_tables_are_verified(tiny_state):
    state = dict(tiny_state)
    state["trans_base.pos_embed.embed"] = tiny_state["trans_base.pos_embed.embed"] + 1e-3
    with pytest.raises(ValueError, match="pos_embed.embed differs from the recomputed table"):
        convert_gpt.convert_state_dict(state, n_head=4)
    state = dict(tiny_state)
    state["trans_head.blocks.0.attn.mask"] = np.ones_like(tiny_state["trans_head.blocks.0.attn.mask"])
    with pytest.raises(ValueError, match="trans_head.blocks.0.attn.mask differs"):
        convert_gpt.convert_state_dict(state, n_head=4)


def test_halves_of_different_depth_fail(tiny_state):
    state = {key: value for key, value in tiny_state.items() if not key.startswith("trans_head.blocks.1.")}
    with pytest.raises(ValueError, match="trans_base has 2 blocks but trans_head has 1"):
        convert_gpt.convert_state_dict(state, n_head=4)

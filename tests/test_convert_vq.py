"""convert/vq.py: .pth -> orbax tree + config.json, restored and compared against the PyTorch reference."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import torch

from convert import torch_io
from convert import vq as convert_vq
from t2mjax.persistence import checkpoint, components
from t2mjax import vq
from tests.reference.vq import ReferenceVQVAE

pytestmark = pytest.mark.torch

TINY = dict(input_width=310, nb_code=32, code_dim=16, width=24)


def _reference(seed, **sizes):
    torch.manual_seed(seed)
    ref = ReferenceVQVAE(**sizes).eval()
    if sizes.get("quantizer", "ema_reset") == "ema_reset":
        with torch.no_grad():
            ref.vqvae.quantizer.codebook.normal_(0.0, 0.05)
    return ref


def _numpy_state(ref):
    return {k: v.numpy() for k, v in ref.state_dict().items()}


def _check_outputs(ref, variables, cfg, seed=0):
    rng = np.random.default_rng(seed)
    ids = rng.integers(0, cfg.nb_code, size=(2, 50))
    np.testing.assert_allclose(
        np.asarray(vq.decode(variables, cfg, jnp.asarray(ids, jnp.int32))),
        ref.decode(torch.from_numpy(ids)).numpy(), atol=1e-4, rtol=0,
    )
    x = rng.standard_normal((2, 64, cfg.input_width)).astype(np.float32)
    np.testing.assert_array_equal(np.asarray(vq.encode(variables, cfg, jnp.asarray(x))), ref.encode(torch.from_numpy(x)).numpy())


@pytest.mark.parametrize("sizes", [TINY, {**TINY, "quantizer": "orig", "down_t": 3}, dict(input_width=310)],
                         ids=["tiny-ema_reset", "tiny-orig", "released-310"])
@pytest.mark.slow
def test_round_trip_through_the_cli(tmp_path, sizes, capsys):
    ref = _reference(0, **sizes)
    path = tmp_path / "my_vq.pth"
    torch.save({"net": ref.state_dict()}, path)
    out_dir = tmp_path / "vq"
    assert convert_vq.main([str(path), str(out_dir)]) == 0
    assert "not the published vqvae.pth" in capsys.readouterr().out

    loaded = components.load(out_dir, "vq")  # restore_tree checks the stored tree against the config's shapes first
    variables, cfg = loaded.variables, loaded.config
    assert cfg == vq.VQConfig(**sizes)
    checkpoint.check_tree_matches(variables, vq.abstract(cfg), "restored")
    assert loaded.meta["source"] == {"file": "my_vq.pth", "md5": torch_io.md5sum(path), "published": False}
    _check_outputs(ref, variables, cfg)


@pytest.mark.slow
def test_wrappers_and_prefixes_give_the_same_tree():
    ref = _reference(1, **TINY)
    state = _numpy_state(ref)
    bare_core = {k[len("vqvae."):]: v for k, v in state.items()}  # VQVAE_251 saved without HumanVQVAE
    reference_tree, cfg = convert_vq.convert_state_dict(state)
    for variant in ({"module." + k: v for k, v in state.items()}, bare_core):
        tree, variant_cfg = convert_vq.convert_state_dict(variant)
        assert variant_cfg == cfg
        jax.tree_util.tree_map(np.testing.assert_array_equal, tree, reference_tree)
    _check_outputs(ref, reference_tree, cfg)


@pytest.mark.slow
def test_bare_and_module_prefixed_files(tmp_path):
    ref = _reference(2, **TINY)
    want, want_cfg = convert_vq.convert_state_dict(_numpy_state(ref))
    for name, saved in [("bare.pth", ref.state_dict()),
                        ("dp.pth", {"net": {"module." + k: v for k, v in ref.state_dict().items()}})]:
        torch.save(saved, tmp_path / name)
        convert_vq.convert_file(str(tmp_path / name), str(tmp_path / f"{name}.out"))
        loaded = components.load(tmp_path / f"{name}.out")
        variables, cfg = loaded.variables, loaded.config
        assert cfg == want_cfg
        jax.tree_util.tree_map(np.testing.assert_array_equal, variables, want)


def test_wrong_layout_lists_missing_and_unexpected_keys():
    state = _numpy_state(_reference(3, **TINY))
    del state["vqvae.decoder.model.2.0.model.1.conv2.bias"]
    state["vqvae.decoder.model.2.0.model.1.norm1.weight"] = np.ones(24, np.float32)
    state["vqvae.extra_head.weight"] = np.ones((3, 3), np.float32)
    with pytest.raises(ValueError) as error:
        convert_vq.convert_state_dict(state, what="bad.pth")
    message = str(error.value)
    assert "bad.pth" in message
    assert "missing keys (1): vqvae.decoder.model.2.0.model.1.conv2.bias" in message  # named as in the file
    assert "unexpected keys (2): vqvae.decoder.model.2.0.model.1.norm1.weight, vqvae.extra_head.weight" in message


def test_wrong_shapes_and_foreign_checkpoints_fail_clearly():
    state = _numpy_state(_reference(4, **TINY))
    bad = dict(state, **{"vqvae.decoder.model.2.2.weight": np.zeros((24, 24, 5), np.float32)})
    with pytest.raises(ValueError, match=r"\['decoder'\]\['model_2'\]\['layers_2'\]\['kernel'\]: got \(\(5, 24, 24\)"):
        convert_vq.convert_state_dict(bad)
    both = dict(state, **{"vqvae.quantizer.embedding.weight": np.zeros((32, 16), np.float32)})
    with pytest.raises(ValueError, match="exactly one of 'quantizer.codebook'.*found both"):
        convert_vq.convert_state_dict(both)
    gpt_like = {"trans_base.tok_emb.weight": np.zeros((514, 8), np.float32)}
    with pytest.raises(ValueError, match="no 'encoder.model.0.weight'.*not a T2M-GPT VQ-VAE.*trans_base.tok_emb.weight"):
        convert_vq.convert_state_dict(gpt_like)
    with pytest.raises(ValueError, match="cannot be overridden"):
        convert_vq.convert_state_dict(state, width=12)


@pytest.mark.slow
def test_md5_rules_and_overwrite(tmp_path, capsys):
    ref = _reference(5, **TINY)
    published_name = tmp_path / "vqvae.pth"
    torch.save({"net": ref.state_dict()}, published_name)
    out_dir = tmp_path / "out"

    assert convert_vq.main([str(published_name), str(out_dir)]) == 1  # named like the release, is not it
    err = capsys.readouterr().err
    assert "md5 is" in err and torch_io.KNOWN_MD5["vqvae.pth"] in err and "--no-md5-check" in err
    assert not out_dir.exists()  # nothing written on failure

    assert convert_vq.main([str(published_name), str(out_dir), "--no-md5-check"]) == 0
    assert components.load(out_dir).meta["source"]["published"] is False

    assert convert_vq.main([str(published_name), str(out_dir), "--no-md5-check"]) == 1
    assert "already exists (pass --force" in capsys.readouterr().err
    actual = torch_io.md5sum(published_name)
    assert convert_vq.main([str(published_name), str(out_dir), "--md5", actual, "--force"]) == 0
    assert convert_vq.main([str(published_name), str(tmp_path / "x"), "--md5", "0" * 32]) == 1
    assert "--md5 asked for" in capsys.readouterr().err
    assert convert_vq.main([str(tmp_path / "missing.pth"), str(tmp_path / "y")]) == 1
    assert "checkpoint file not found" in capsys.readouterr().err
    variables = components.load(out_dir).variables
    jax.tree_util.tree_map(np.testing.assert_array_equal, variables, convert_vq.convert_state_dict(_numpy_state(ref))[0])


@pytest.mark.slow
def test_restore_rejects_a_tree_from_another_config(tmp_path):
    ref = _reference(6, **TINY)
    torch.save({"net": ref.state_dict()}, tmp_path / "a.pth")
    convert_vq.convert_file(str(tmp_path / "a.pth"), str(tmp_path / "out"))
    meta_path = tmp_path / "out" / components.DESCRIPTION
    meta = json.loads(meta_path.read_text())
    meta["config"]["width"] = 32
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="shape/dtype"):
        components.load(tmp_path / "out")

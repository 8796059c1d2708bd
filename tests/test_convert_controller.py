"""Converter: the PyTorch reference's state dict -> orbax tree; rollout parity with the reference's Python loop."""

import os

import jax
import numpy as np
import pytest
import torch

from convert import controller as convert_controller
from t2mjax.persistence import components
from t2mjax import controller as ctrl
from t2mjax.testing.configs import tiny_controller
from tests.reference.controller import ReferenceController

pytestmark = pytest.mark.torch


def _save(module, path):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    torch.save(module.state_dict(), path)
    return path


def _case(cfg, batch, K, T, seed):
    rng = np.random.default_rng(seed)
    caption = rng.normal(size=(batch, cfg.caption_dim)).astype(np.float32)
    waypoints = np.zeros((batch, K, 3), np.float32)
    mask = np.zeros((batch, K), bool)
    for b, count in enumerate([K, 4, 1][:batch]):
        frames = np.concatenate([[0], np.sort(rng.choice(np.arange(1, T), count - 1, replace=False))])
        waypoints[b, :count, 0] = frames
        # A walk-like path: targets a few metres apart, so the pursuit prior and the GRU both matter.
        waypoints[b, :count, 1:] = np.cumsum(rng.normal(size=(count, 2)), axis=0)
        mask[b, :count] = True
    order = rng.permutation(K)  # rows in any order
    return caption, waypoints[:, order], mask[:, order]


@pytest.mark.slow
def test_full_size_rollout_matches_the_reference_loop_after_conversion(tmp_path):
    cfg = ctrl.ControllerConfig()
    torch.manual_seed(0)
    reference = ReferenceController(**cfg.to_dict()).eval()
    path = _save(reference, str(tmp_path / "ctrl.pth"))
    assert convert_controller.main([path, str(tmp_path / "out")]) == 0
    loaded = components.load(str(tmp_path / "out"), "controller")
    assert loaded.config == cfg
    T = 200
    caption, waypoints, mask = _case(cfg, batch=3, K=8, T=T, seed=0)
    out = jax.jit(ctrl.rollout, static_argnames=("cfg", "num_steps"))(loaded.variables, cfg, caption, waypoints, mask, T)
    P, head, delta = out.P[:, :T], out.head[:, :T], out.delta[:, :T]
    P_ref, head_ref, delta_ref = reference(torch.tensor(caption), torch.tensor(waypoints), torch.tensor(mask), T)
    np.testing.assert_allclose(np.asarray(P), P_ref.numpy(), atol=1e-4, rtol=0)
    np.testing.assert_allclose(np.asarray(head), head_ref.numpy(), atol=1e-4, rtol=0)
    # delta is wrapped: compare on the circle.
    delta_diff = np.angle(np.exp(1j * (np.asarray(delta) - delta_ref.numpy())))
    np.testing.assert_allclose(delta_diff, 0.0, atol=1e-4)
    assert np.abs(np.diff(P_ref.numpy(), axis=1)).max() > 1e-3  # the reference actually moves


def test_config_is_inferred_from_shapes(tmp_path):
    cfg = tiny_controller(num_next=3, memory_dim=6, hidden_dim=20)
    reference = ReferenceController(**cfg.to_dict())
    state = {k: v.numpy() for k, v in reference.state_dict().items()}
    convert_controller.params_from_state_dict(state)
    inferred = convert_controller.infer_config(state, max_frames=cfg.max_frames, max_waypoints=cfg.max_waypoints)
    assert inferred == cfg


def test_wrong_layout_lists_missing_and_unexpected_keys(tmp_path):
    state = ReferenceController(**tiny_controller().to_dict()).state_dict()
    state["rnn.weight_ih_l0"] = state.pop("gru.weight_ih")
    path = str(tmp_path / "other.pth")
    torch.save(state, path)
    with pytest.raises(ValueError) as error:
        convert_controller.convert(path, str(tmp_path / "out"))
    assert "missing keys (1): gru.weight_ih" in str(error.value)
    assert "unexpected keys (1): rnn.weight_ih_l0" in str(error.value)
    assert not (tmp_path / "out").exists()


def test_inconsistent_shapes_fail(tmp_path):
    state = ReferenceController(**tiny_controller().to_dict()).state_dict()
    state["gru.weight_ih"] = torch.zeros(state["gru.weight_ih"].shape[0], state["gru.weight_ih"].shape[1] + 1)
    path = str(tmp_path / "bad.pth")
    torch.save(state, path)
    with pytest.raises(ValueError, match="gru"):
        convert_controller.convert(path, str(tmp_path / "out"), max_frames=64, max_waypoints=16)


def test_refuses_to_overwrite_without_force(tmp_path):
    path = _save(ReferenceController(**tiny_controller().to_dict()), str(tmp_path / "tiny.pth"))
    out = str(tmp_path / "out")
    convert_controller.convert(path, out, max_frames=64)
    with pytest.raises(FileExistsError, match="--force"):
        convert_controller.convert(path, out, max_frames=64)
    cfg, _ = convert_controller.convert(path, out, force=True, max_frames=32)
    assert components.load(out).config.max_frames == 32 == cfg.max_frames


def test_published_name_is_md5_checked(tmp_path):
    path = _save(ReferenceController(**tiny_controller().to_dict()),
                 str(tmp_path / "ctrl_head_v18" / "ctrl_best.pth"))
    with pytest.raises(ValueError, match="md5"):
        convert_controller.convert(path, str(tmp_path / "out"))

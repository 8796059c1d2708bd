"""Tiny configs of every component, in one place: same structure as the released ones, small enough for tests."""

from t2mjax.text.clip import CLIPTextConfig
from t2mjax.controller import ControllerConfig
from t2mjax.gpt import GPTConfig
from t2mjax.text.minilm import MiniLMConfig
from t2mjax.vq import VQConfig


def tiny_clip(**overrides):
    values = dict(vocab_size=300, context_length=16, width=64, heads=4, layers=2, embed_dim=32)
    return CLIPTextConfig(**{**values, **overrides})


def tiny_minilm(**overrides):
    """all-MiniLM-L6-v2's vocabulary (so its real tokenizer fits), everything else small."""
    values = dict(width=32, heads=4, layers=2, intermediate=64, max_positions=64, max_seq_length=64)
    return MiniLMConfig(**{**values, **overrides})


def tiny_vq(**overrides):
    values = dict(input_width=310, nb_code=64, code_dim=32, width=32, depth=2)
    return VQConfig(**{**values, **overrides})


def tiny_gpt(**overrides):
    values = dict(num_vq=16, embed_dim=32, clip_dim=24, block_size=12, num_layers=2, n_head=4, fc_rate=2)
    return GPTConfig(**{**values, **overrides})


def tiny_controller(**overrides):
    values = dict(caption_dim=16, hidden_dim=24, caption_embed_dim=8, state_embed_dim=8, next_embed_dim=12,
                  memory_dim=8, memory_out_dim=8, head_hidden_dim=16, max_frames=64, max_waypoints=16)
    return ControllerConfig(**{**values, **overrides})

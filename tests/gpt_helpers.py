"""The body GPT's test helpers: a reference model with random weights and its JAX twin, reference logits."""

import numpy as np
import torch

from convert.gpt import convert_state_dict
from tests.reference import gpt as reference


def build(cfg, seed=0, weight_std=0.02):
    model = reference.randomize_(reference.from_config(cfg), seed, weight_std)
    params, inferred, _ = convert_state_dict(reference.state_dict_numpy(model), cfg.n_head)
    assert inferred == cfg
    return model, params


def reference_logits(model, cond, ids):
    with torch.no_grad():
        return model(torch.from_numpy(np.asarray(ids, np.int64)), torch.from_numpy(cond)).numpy()


def random_inputs(cfg, batch, length, seed, highest=None):
    rng = np.random.default_rng(seed)
    cond = rng.normal(size=(batch, cfg.clip_dim)).astype(np.float32)
    ids = rng.integers(0, (cfg.pad_id if highest is None else highest) + 1, size=(batch, length))
    return cond, ids.astype(np.int32)

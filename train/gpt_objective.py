"""The body GPT's training objective: T2M-GPT's teacher forcing (T2M_GPT_SPEC.md 3.2-3.3) and a windowed mode.

Axes: B batch, M tokens per stored row, S sequence positions (block_size: the condition at 0, then
block_size - 1 input tokens), N input tokens (S - 1), V output classes (codes + END), C caption feature.

A batch is {'ids' [B, M] codes (past a row's 'length' [B] anything, so t2mjax.data's TokenRow rows serve as
they are), 'cond' [B, C], optional 'has_end' [B] (False: a crop, no END follows)}. Every random choice of a
step is drawn up front into a plan (`draw_plan`: the window offset / context / length, the pkeep corruption,
the caption drop), so that a test can hand the same choices to a reference; `plan_loss` is deterministic.
The loss is the mean over rows of the mean cross-entropy over positions context .. END. docs/TRAINING.md
has the rules of each mode and why the windowed one matches the sliding-window sampler.
"""

import dataclasses
import math

import jax
import jax.numpy as jnp

from t2mjax import gpt


@dataclasses.dataclass(frozen=True)
class GPTObjective:
    pkeep: float = 0.5  # the released model: --pkeep 0.5 (tau = 0.5); -1 draws pkeep ~ U(0, 1) per batch
    edge_drop_prob: float = 0.0  # dataset_TM_train's 1/3 head/tail drop, for raw rows (TokenRow already does it)
    windowed: bool = False
    window: int = 25  # most context tokens a windowed row is given (the sampler's window, SamplerOptions)
    fresh_start_prob: float = 0.25  # windowed: share of rows cut at their start with no context
    caption_drop_prob: float = 0.0

    def __post_init__(self):
        if not isinstance(self.pkeep, (int, float)) or not (self.pkeep == -1 or 0.0 <= self.pkeep <= 1.0):
            raise ValueError(f"GPTObjective.pkeep: must be in [0, 1] or -1 (drawn per batch), got {self.pkeep!r}")
        for name in ("edge_drop_prob", "fresh_start_prob", "caption_drop_prob"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value) or not 0.0 <= value <= 1.0:
                raise ValueError(f"GPTObjective.{name}: must be a probability in [0, 1], got {value!r}")
        if not isinstance(self.windowed, bool):
            raise ValueError(f"GPTObjective.windowed: must be a bool, got {self.windowed!r}")
        if isinstance(self.window, bool) or not isinstance(self.window, int) or self.window < 1:
            raise ValueError(f"GPTObjective.window: must be an int >= 1, got {self.window!r}")

    def check_model(self, cfg):
        if self.windowed and self.window >= cfg.max_context:
            raise ValueError(f"GPTObjective.window: {self.window} must be < block_size - 1 = {cfg.max_context}, "
                             "so that a windowed row has tokens left to predict (as the sampler requires)")


def check_batch(batch, cfg):
    """Shapes and dtypes (values are not read: a batch may be a sharded array spanning processes)."""
    missing = sorted({"ids", "length", "cond"} - set(batch))
    if missing:
        raise ValueError(f"batch: missing {missing}; expected ids [B, M], length [B], cond [B, C] (has_end [B])")
    ids, length, cond = batch["ids"], batch["length"], batch["cond"]
    if ids.ndim != 2 or not jnp.issubdtype(ids.dtype, jnp.integer):
        raise ValueError(f"batch['ids']: expected integer ids [B, M], got {ids.dtype} {tuple(ids.shape)}")
    if length.shape != ids.shape[:1] or not jnp.issubdtype(length.dtype, jnp.integer):
        raise ValueError(f"batch['length']: expected integers [B] = [{ids.shape[0]}], got {length.dtype} "
                         f"{tuple(length.shape)}")
    if "has_end" in batch and batch["has_end"].shape != ids.shape[:1]:
        raise ValueError(f"batch['has_end']: expected [B] = [{ids.shape[0]}], got {tuple(batch['has_end'].shape)}")
    if cond.shape != (ids.shape[0], cfg.clip_dim):
        raise ValueError(f"batch['cond']: expected [B, clip_dim] = [{ids.shape[0]}, {cfg.clip_dim}], got "
                         f"{tuple(cond.shape)}")


def _uniform_int(key, low_B, high_B):
    """One integer per row, uniform in [low, high] (inclusive; high >= low)."""
    u_B = jax.random.uniform(key, low_B.shape)
    return jnp.minimum(low_B + jnp.floor(u_B * (high_B - low_B + 1)).astype(jnp.int32), high_B)


def draw_window(key, length_B, objective, max_tokens):
    """(offset_B, context_B, length_B) of a training batch; lengths are clipped to the stored row width."""
    length_B = jnp.clip(length_B.astype(jnp.int32), 0, max_tokens)
    zeros_B = jnp.zeros_like(length_B)
    first, second, third = jax.random.split(key, 3)
    if not objective.windowed:
        if objective.edge_drop_prob == 0:  # static: no draw compiled (XLA:CPU compiles threefry slowly)
            return zeros_B, zeros_B, length_B
        dropped_B = jax.random.bernoulli(first, objective.edge_drop_prob, length_B.shape) & (length_B >= 2)
        at_head_B = jax.random.bernoulli(second, 0.5, length_B.shape)
        offset_B = jnp.where(dropped_B & at_head_B, 1, 0).astype(jnp.int32)
        return offset_B, zeros_B, length_B - jnp.where(dropped_B & ~at_head_B, 1, 0).astype(jnp.int32)
    fresh_B = jax.random.bernoulli(first, objective.fresh_start_prob, length_B.shape)
    context_B = jnp.minimum(_uniform_int(second, jnp.ones_like(length_B), jnp.full_like(length_B, objective.window)),
                            jnp.maximum(length_B - 1, 0))
    offset_B = jnp.maximum(_uniform_int(third, zeros_B, length_B - context_B - 1), 0)  # >= 1 code left to predict
    return jnp.where(fresh_B, 0, offset_B), jnp.where(fresh_B, 0, context_B), length_B


def draw_plan(key, batch, cfg, objective, training=True):
    """Every random choice of one step (see the module docstring). training=False is the held-out plan: the
    published objective's full rows, or windows drawn from `key`, with no corruption and no caption drop."""
    check_batch(batch, cfg)
    objective.check_model(cfg)
    batch_size, stored = batch["ids"].shape
    window_key, keep_key, random_key, pkeep_key, drop_key = jax.random.split(key, 5)
    if training or objective.windowed:
        offset_B, context_B, length_B = draw_window(window_key, batch["length"], objective, stored)
    else:  # held-out rows of the published objective: whole, nothing dropped
        length_B = jnp.clip(batch["length"].astype(jnp.int32), 0, stored)
        offset_B = context_B = jnp.zeros_like(length_B)
    shape = (batch_size, cfg.max_context)
    keep_BN, drop_B = jnp.ones(shape, bool), jnp.zeros((batch_size,), bool)
    if training and objective.pkeep != 1:
        pkeep = jax.random.uniform(pkeep_key) if objective.pkeep == -1 else objective.pkeep
        keep_BN = jax.random.bernoulli(keep_key, pkeep, shape)
    if training and objective.caption_drop_prob > 0:
        drop_B = jax.random.bernoulli(drop_key, objective.caption_drop_prob, (batch_size,))
    random_BN = (jax.random.randint(random_key, shape, 0, cfg.num_vq, jnp.int32) if training and objective.pkeep != 1
                 else jnp.zeros(shape, jnp.int32))  # unused where every token is kept
    has_end_B = batch["has_end"].astype(bool) if "has_end" in batch else jnp.ones((batch_size,), bool)
    return {"offset": offset_B, "context": context_B, "length": length_B, "has_end": has_end_B, "keep": keep_BN,
            "random": random_BN, "drop_caption": drop_B}


def build_sequences(ids_BM, length_B, offset_B, context_B, has_end_B, cfg):
    """(target_BS, weight_BS): the window's targets (codes, END at the row's end if it has one, PAD after) and
    the loss mask (positions context .. the END position, or .. the last code of a row without END)."""
    batch, stored = ids_BM.shape
    positions_S = jnp.arange(cfg.block_size)
    index_BS = offset_B[:, None] + positions_S[None, :]
    padded_BM = jnp.concatenate([ids_BM.astype(jnp.int32), jnp.full((batch, cfg.block_size), cfg.pad_id, jnp.int32)],
                                axis=1)
    codes_BS = jnp.take_along_axis(padded_BM, jnp.minimum(index_BS, stored + cfg.block_size - 1), axis=1)
    end_B1, has_end_B1 = length_B[:, None], has_end_B[:, None]
    at_end_BS = (index_BS == end_B1) & has_end_B1
    target_BS = jnp.where(index_BS < end_B1, codes_BS, jnp.where(at_end_BS, cfg.end_id, cfg.pad_id))
    weight_BS = (positions_S[None, :] >= context_B[:, None]) & ((index_BS < end_B1) | at_end_BS)
    return target_BS, weight_BS


def model_inputs(target_BS, keep_BN, random_BN):
    """Teacher forcing: the inputs are the targets shifted by one (position 0 is the condition), corrupted."""
    return jnp.where(keep_BN, target_BS[:, :-1], random_BN)


def token_loss(logits_BSV, target_BS, weight_BS):
    """(loss, correct, positions): mean over rows of the per-row mean CE, argmax hits, loss positions."""
    safe_BS = jnp.where(weight_BS, target_BS, 0)  # PAD is not a class of the head
    logp_BSV = jax.nn.log_softmax(logits_BSV.astype(jnp.float32), axis=-1)
    nll_BS = -jnp.take_along_axis(logp_BSV, safe_BS[..., None], axis=-1)[..., 0]
    weight = weight_BS.astype(jnp.float32)
    per_row_B = jnp.sum(nll_BS * weight, axis=1) / jnp.maximum(jnp.sum(weight, axis=1), 1.0)
    hits = jnp.sum((jnp.argmax(logits_BSV, axis=-1) == target_BS) & weight_BS)
    return jnp.mean(per_row_B), hits, jnp.sum(weight_BS)


def plan_loss(params, cfg, batch, plan):
    """(loss, metrics) of the batch under a drawn plan."""
    target_BS, weight_BS = build_sequences(batch["ids"], plan["length"], plan["offset"], plan["context"],
                                           plan["has_end"], cfg)
    inputs_BN = model_inputs(target_BS, plan["keep"], plan["random"])
    cond_BC = jnp.where(plan["drop_caption"][:, None], 0.0, batch["cond"].astype(jnp.float32))
    logits_BSV = gpt.logits({"params": params}, cfg, cond_BC, inputs_BN)
    loss, hits, positions = token_loss(logits_BSV, target_BS, weight_BS)
    accuracy = hits / jnp.maximum(positions, 1)
    return loss, {"loss": loss, "token_accuracy": accuracy, "positions": positions}


def gpt_loss(params, cfg, objective, batch, key):
    """One training forward: draw the plan from `key`, then plan_loss."""
    return plan_loss(params, cfg, batch, draw_plan(key, batch, cfg, objective, training=True))

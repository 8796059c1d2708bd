"""One jitted training step for the VQ-VAE and for the body GPT: (state, batch, key) -> (state, metrics).

The state is a dict pytree that orbax saves as it is: {'params', 'opt_state', 'step'} plus, for the
ema_reset VQ, 'vq_stats' (codebook, code_sum, code_count). Batches are dicts of arrays named as
t2mjax.data's loaders name them: VQ {'features' [B, T, C] normalised}, GPT {'ids' [B, M], 'length' [B],
'cond' [B, C], optional 'has_end' [B]}; other keys of a loader batch are ignored. The same jitted
function serves one device, several, or several processes: shard the batch (train/parallel.py) and jit's
sharding propagation reduces the gradients and the EMA statistics over the global batch. Given the mesh,
the step also pins its outputs replicated over it, so the state keeps one layout from step to step (left
free, XLA keeps the EMA sums sharded along the codebook: correct, but the next call compiles again).
"""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import optax

from t2mjax import gpt, vq
from train import gpt_objective, parallel, vq_eval, vq_objective
from train.optim import GPT_OPTIM, VQ_OPTIM, OptimConfig, learning_rate, make_optimizer


def _nested_from_dict(cls, values, nested):
    values = dict(values)
    for name, inner in nested.items():
        if name in values:
            fields = dict(values[name])
            for key, value in fields.items():
                if isinstance(value, list):
                    fields[key] = tuple(value)  # JSON turns the tuple fields into lists
            values[name] = inner(**fields)
    return cls(**values)


@dataclasses.dataclass(frozen=True)
class VQTrainConfig:
    objective: vq_objective.VQObjective
    optim: OptimConfig = VQ_OPTIM

    def to_dict(self):
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values):
        return _nested_from_dict(cls, values, {"objective": vq_objective.VQObjective, "optim": OptimConfig})


@dataclasses.dataclass(frozen=True)
class GPTTrainConfig:
    objective: gpt_objective.GPTObjective = gpt_objective.GPTObjective()
    optim: OptimConfig = GPT_OPTIM

    def to_dict(self):
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values):
        return _nested_from_dict(cls, values, {"objective": gpt_objective.GPTObjective, "optim": OptimConfig})


def init_vq_state(key, cfg, tcfg, first_motion_BTC=None, variables=None):
    """A VQ training state. Fresh weights from `key` unless `variables` (e.g. a converted checkpoint) is given.

    ema_reset: with `first_motion_BTC` the codebook is drawn from that batch, as torch's first training
    forward does (pass the same batch to the first step to match torch exactly); without it, `variables`'
    trained codebook is kept (sums = codebook, counts = 1: vq.ema_resume).
    """
    if first_motion_BTC is not None:
        first_motion_BTC = jnp.asarray(first_motion_BTC, jnp.float32)
        vq_objective.check_motion(first_motion_BTC, cfg)
    elif cfg.quantizer == "ema_reset" and variables is None:
        raise ValueError("first_motion_BTC: a fresh ema_reset VQ draws its codebook from a first batch; pass one "
                         "(or variables= a trained VQ)")
    variables = None if variables is None else vq.inference_variables(variables)
    return _init_vq_state(key, cfg, tcfg, first_motion_BTC, variables)


@functools.partial(jax.jit, static_argnums=(1, 2))  # one compiled init instead of hundreds of eager ops
def _init_vq_state(key, cfg, tcfg, first_motion_BTC, variables):
    if variables is None:
        init_key, key = jax.random.split(key)
        variables = vq.init(init_key, cfg)
    if cfg.quantizer == "ema_reset":
        if first_motion_BTC is not None:
            variables = vq.ema_init(variables, cfg, first_motion_BTC, key)  # key: only for a batch of < K latents
        else:
            variables = vq.ema_resume(variables, cfg)
    params = variables["params"]
    state = {"params": params, "opt_state": make_optimizer(tcfg.optim).init(params), "step": jnp.int32(0)}
    if "vq_stats" in variables:
        state["vq_stats"] = variables["vq_stats"]
    return state


def init_gpt_state(key, cfg, tcfg, params=None):
    """A GPT training state: fresh weights from `key` (the original's init), or `params` to finetune."""
    return _init_gpt_state(key, cfg, tcfg, params)


@functools.partial(jax.jit, static_argnums=(1, 2))
def _init_gpt_state(key, cfg, tcfg, params):
    params = gpt.init(key, cfg)["params"] if params is None else params
    return {"params": params, "opt_state": make_optimizer(tcfg.optim).init(params), "step": jnp.int32(0)}


VQ_BATCH_KEYS = ("features",)
GPT_BATCH_KEYS = ("ids", "length", "has_end", "cond")


def _jit(train_step, mesh, batch_keys):
    """jit, and pass only the batch's model inputs (a loader batch also carries captions, clip ids, ...)."""
    jitted = jax.jit(train_step, out_shardings=None if mesh is None else parallel.replicated(mesh))

    @functools.wraps(train_step)
    def call(state, batch, key):
        return jitted(state, {name: batch[name] for name in batch_keys if name in batch}, key)

    return call


def _apply(optimizer, state, grads):
    updates, opt_state = optimizer.update(grads, state["opt_state"], state["params"])
    return optax.apply_updates(state["params"], updates), opt_state


@functools.lru_cache(maxsize=8)  # configs are hashable: one compiled step per (model, training) config
def make_vq_train_step(cfg, tcfg, mesh=None):
    """jit((state, {'features'}, key) -> (state, metrics)); `key` draws the code-reset noise."""
    optimizer = make_optimizer(tcfg.optim)

    def loss_fn(params, vq_stats, x_BTC, key):
        return vq_objective.vq_loss(params, vq_stats, cfg, tcfg.objective, x_BTC, key)

    def train_step(state, batch, key):
        x_BTC = batch["features"].astype(jnp.float32)
        (loss, (terms, vq_stats)), grads = jax.value_and_grad(loss_fn, has_aux=True)(
            state["params"], state.get("vq_stats"), x_BTC, key)
        params, opt_state = _apply(optimizer, state, grads)
        new_state = {"params": params, "opt_state": opt_state, "step": state["step"] + 1}
        if vq_stats is not None:
            new_state["vq_stats"] = vq_stats
        metrics = {"loss": loss, **terms, "grad_norm": optax.tree.norm(grads),
                   "lr": learning_rate(tcfg.optim, state["step"])}
        return new_state, metrics

    return _jit(train_step, mesh, VQ_BATCH_KEYS)


def make_vq_eval_step(cfg, tcfg, layout=None):
    """jit((state, {'features'}) -> metrics): held-out recon terms, perplexity, MPJPE in cm given a BodyLayout."""
    evaluate = vq_eval.make_eval_step(cfg, tcfg.objective, layout)

    def eval_step(state, batch):
        variables = {"params": state["params"]}
        if "vq_stats" in state:
            variables["vq_stats"] = {"codebook": state["vq_stats"]["codebook"]}
        return evaluate(variables, batch["features"].astype(jnp.float32))

    return eval_step


@functools.lru_cache(maxsize=8)
def make_gpt_train_step(cfg, tcfg, mesh=None):
    """jit((state, {'ids', 'length', 'cond'[, 'has_end']}, key) -> (state, metrics)); `key` draws the step's plan."""
    optimizer = make_optimizer(tcfg.optim)
    tcfg.objective.check_model(cfg)

    def loss_fn(params, batch, key):
        return gpt_objective.gpt_loss(params, cfg, tcfg.objective, batch, key)

    def train_step(state, batch, key):
        (loss, metrics), grads = jax.value_and_grad(loss_fn, has_aux=True)(state["params"], batch, key)
        params, opt_state = _apply(optimizer, state, grads)
        metrics = {**metrics, "grad_norm": optax.tree.norm(grads), "lr": learning_rate(tcfg.optim, state["step"])}
        return {"params": params, "opt_state": opt_state, "step": state["step"] + 1}, metrics

    return _jit(train_step, mesh, GPT_BATCH_KEYS)


@functools.lru_cache(maxsize=8)
def make_gpt_eval_step(cfg, tcfg):
    """jit((state, batch, key) -> {loss, token_accuracy, positions}): teacher-forced, uncorrupted; `key`
    draws the windows of a windowed objective (pass a fixed key for a fixed held-out set)."""

    @jax.jit
    def evaluate(params, batch, key):
        plan = gpt_objective.draw_plan(key, batch, cfg, tcfg.objective, training=False)
        return gpt_objective.plan_loss(params, cfg, batch, plan)[1]

    def eval_step(state, batch, key):
        return evaluate(state["params"], {name: batch[name] for name in GPT_BATCH_KEYS if name in batch}, key)

    return eval_step

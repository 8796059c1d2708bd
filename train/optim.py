"""T2M-GPT's optimiser recipe in optax: AdamW, an optional linear warm-up, the MultiStepLR decay, clipping.

The schedule reproduces what train_vq.py / train_t2m_trans.py do with torch (T2M_GPT_SPEC.md 6.1, 6.2):
the warm-up loop runs warm_up_iter - 1 updates at lr * (it + 1) / (warm_up_iter + 1) for it = 1, 2, ...,
then the main loop steps MultiStepLR once per update, so main update m (0-based) runs at the last warm-up
rate times gamma ** (number of milestones <= m). MultiStepLR scales the optimiser's current rate, which the
warm-up left at lr * warm_up_iter / (warm_up_iter + 1): the main phase never returns to lr itself.
"""

import dataclasses
import math
from typing import Optional

import jax.numpy as jnp
import optax


@dataclasses.dataclass(frozen=True)
class OptimConfig:
    lr: float
    b1: float
    b2: float
    weight_decay: float
    eps: float = 1e-8  # torch's AdamW default
    warm_up_iter: int = 0  # as the option: warm_up_iter - 1 warm-up updates (none for 0 or 1)
    milestones: tuple = ()  # in main-loop updates, after the warm-up
    gamma: float = 0.05
    grad_clip: Optional[float] = None  # global-norm clipping; None = off, as in the original scripts

    def __post_init__(self):
        for name in ("lr", "eps", "gamma"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
                raise ValueError(f"OptimConfig.{name}: must be a finite number > 0, got {value!r}")
        for name in ("b1", "b2"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not 0 <= value < 1:
                raise ValueError(f"OptimConfig.{name}: must be in [0, 1), got {value!r}")
        if not isinstance(self.weight_decay, (int, float)) or not self.weight_decay >= 0:
            raise ValueError(f"OptimConfig.weight_decay: must be >= 0, got {self.weight_decay!r}")
        if isinstance(self.warm_up_iter, bool) or not isinstance(self.warm_up_iter, int) or self.warm_up_iter < 0:
            raise ValueError(f"OptimConfig.warm_up_iter: must be an int >= 0, got {self.warm_up_iter!r}")
        if not isinstance(self.milestones, tuple) or any(
                isinstance(m, bool) or not isinstance(m, int) or m < 1 for m in self.milestones):
            raise ValueError(f"OptimConfig.milestones: must be a tuple of ints >= 1, got {self.milestones!r}")
        if list(self.milestones) != sorted(self.milestones):
            raise ValueError(f"OptimConfig.milestones: must be ascending, got {self.milestones!r}")
        if self.grad_clip is not None and (not isinstance(self.grad_clip, (int, float)) or not self.grad_clip > 0):
            raise ValueError(f"OptimConfig.grad_clip: must be None or > 0, got {self.grad_clip!r}")

    @property
    def warm_up_updates(self):
        return max(self.warm_up_iter - 1, 0)


# The released recipes (README commands; betas and decay from the scripts' optimiser calls).
VQ_OPTIM = OptimConfig(lr=2e-4, b1=0.9, b2=0.99, weight_decay=0.0, warm_up_iter=1000, milestones=(200_000,))
GPT_OPTIM = OptimConfig(lr=1e-4, b1=0.5, b2=0.9, weight_decay=1e-6, milestones=(150_000,))


def learning_rate(ocfg, count):
    """The rate of update number `count` (0-based, may be traced), as the torch loops set it."""
    count = jnp.asarray(count)
    warm = ocfg.warm_up_updates
    base = ocfg.lr * ocfg.warm_up_iter / (ocfg.warm_up_iter + 1) if warm else ocfg.lr
    main = count - warm
    decays = sum((main >= milestone).astype(jnp.int32) for milestone in ocfg.milestones) if ocfg.milestones else 0
    main_lr = base * jnp.power(ocfg.gamma, decays)
    warm_lr = ocfg.lr * (count + 2) / (ocfg.warm_up_iter + 1)
    return jnp.where(count < warm, warm_lr, main_lr).astype(jnp.float32)


def make_optimizer(ocfg):
    """optax chain: clip_by_global_norm (when grad_clip is set), then AdamW on the schedule above.

    optax's AdamW and torch's agree: decoupled decay scaled by the rate, bias-corrected moments, eps outside
    the square root.
    """
    adamw = optax.adamw(lambda count: learning_rate(ocfg, count), b1=ocfg.b1, b2=ocfg.b2, eps=ocfg.eps,
                        weight_decay=ocfg.weight_decay)
    if ocfg.grad_clip is None:
        return adamw
    return optax.chain(optax.clip_by_global_norm(ocfg.grad_clip), adamw)

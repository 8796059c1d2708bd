"""The controller trainer's settings (TrainConfig) and its model size presets.

TrainConfig holds what defines a run besides the controller's own config: batch and window, the waypoint-mode
mix, the share of real paths, every loss weight (the body-aware ones 0, i.e. off, by default), the optimiser.
It is stored in the run's config.json; a resumed run must have the same one.
"""

import dataclasses
import math

from t2mjax import controller as ctrl
from t2mjax.testing.configs import tiny_controller
from train import waypoints

# Model sizes. "small" is the shipped controller's (bench/results/controller.md compares it with "released").
SIZES = {
    "small": dict(hidden_dim=128, caption_embed_dim=64, state_embed_dim=32, next_embed_dim=64, memory_dim=16,
                  memory_out_dim=32, head_hidden_dim=64),
    "released": {},  # ControllerConfig's defaults (512-wide GRU)
    "tiny": None,  # t2mjax.testing's tiny controller (tests, smoke runs)
}
BODY_TERMS = ("warp_rate", "body_skate", "facing_gap")


def controller_config(size, caption_dim, pursuit_prior=True, max_frames=300, free_pace=False):
    """The ControllerConfig of a size preset with the caption width of the run's features."""
    if size not in SIZES:
        raise ValueError(f"size: {size!r} is not one of {list(SIZES)}")
    if size == "tiny":
        return tiny_controller(caption_dim=caption_dim, pursuit_prior=pursuit_prior, max_frames=max_frames,
                               max_waypoints=max_frames, free_pace=free_pace)
    return ctrl.ControllerConfig(caption_dim=caption_dim, pursuit_prior=pursuit_prior, max_frames=max_frames,
                                 free_pace=free_pace, **SIZES[size])


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    batch_size: int = 32
    window: int = 120  # frames of every training row (procedural paths and real windows alike)
    real_share: float = 0.5  # share of a batch's rows that are real paths (with a dataset)
    free_share: float = 0.0  # share of the real rows given only their start: the caption alone sets the pace
    mode_probabilities: tuple = (0.25, 0.2, 0.25, 0.15, 0.15)  # waypoints.MODES order
    real_stride: int = 5  # frames between the body windows a procedural row may borrow
    lr: float = 2e-3
    lr_final: float = 1e-4
    decay_steps: int = 0  # cosine from lr to lr_final over this many steps (0: over --steps; constant without)
    grad_clip: float = 1.0
    moving_speed: float = 0.3  # m/s
    arrive_radius: float = 0.15  # m
    weight_path: float = 1.0
    weight_waypoint: float = 2.0
    weight_smooth: float = 0.01
    weight_arrive: float = 0.2
    weight_travel: float = 0.5
    weight_still: float = 0.2
    weight_warp_rate: float = 0.0  # body-aware terms (train/body_losses.py): off unless given
    weight_body_skate: float = 0.0
    weight_facing_gap: float = 0.0
    num_eval_paths: int = 128

    def __post_init__(self):
        object.__setattr__(self, "mode_probabilities", tuple(float(p) for p in self.mode_probabilities))
        for name in ("batch_size", "window", "real_stride", "num_eval_paths"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"TrainConfig.{name}: must be an integer >= 1, got {value!r}")
        if self.window < 4:
            raise ValueError(f"TrainConfig.window: must be >= 4 frames (the smoothness term's third difference), "
                             f"got {self.window}")
        if isinstance(self.decay_steps, bool) or not isinstance(self.decay_steps, int) or self.decay_steps < 0:
            raise ValueError(f"TrainConfig.decay_steps: must be an integer >= 0, got {self.decay_steps!r}")
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if field.type is float and (isinstance(value, bool) or not isinstance(value, (int, float))
                                        or not math.isfinite(value) or value < 0):
                raise ValueError(f"TrainConfig.{field.name}: must be a finite number >= 0, got {value!r}")
        if self.lr <= 0:
            raise ValueError(f"TrainConfig.lr: must be > 0, got {self.lr}")
        for name in ("real_share", "free_share"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"TrainConfig.{name}: must be in [0, 1], got {getattr(self, name)}")
        if len(self.mode_probabilities) != len(waypoints.MODES) or sum(self.mode_probabilities) <= 0:
            raise ValueError(f"TrainConfig.mode_probabilities: need {len(waypoints.MODES)} weights >= 0 summing > 0 "
                             f"({waypoints.MODES}), got {self.mode_probabilities}")

    @property
    def body_aware(self):
        """Whether any body-aware term is on (the batches then carry bodies and the step recomposes them)."""
        return any(getattr(self, f"weight_{name}") > 0 for name in BODY_TERMS)

    def to_dict(self):
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values):
        return cls(**dict(values))

"""The root path smoother: pelvis ground path (x, z) -> the smoothed root x, z of the 369 features.

Axis letters: T frames. Functions take leading batch axes [..., T, 2]; T is static (shapes set the schedule).

The problem (the one Kimodo's smoother poses; nv-tlabs/kimodo kimodo/motion_rep/smooth_root.py, read for
what it computes): find the path s minimising the summed squared accelerations |s[t-1] - 2 s[t] + s[t+1]|^2
subject to |s[t] - p[t]| <= 0.06 m at every frame, p the pelvis (x, z); inside that tube nothing pulls s
towards p. The published solver runs over-relaxed ADMM (500 iterations, relaxation 1.8, step
0.25 * sqrt(max diag of D2^T D2)) coarse to fine: on every 2^L-th frame first, then doubling the resolution
with the previous level, linearly interpolated, as the initial guess, starting from the mean of the path.
500 iterations do not reach the optimum: the published schedule differs from the exact optimum by up to
3.5 cm (mean 7 mm) on the 8 shared clips, so matching the published smoother means running that schedule,
not solving the problem exactly.

t2mjax runs the same schedule (same levels, step sizes, relaxation, iteration count and interpolation) in
JAX: each ADMM iteration is one fixed [N, N] matrix product (the inverse of D2^T D2 + rho I, built in numpy
from the static shape) plus the projection onto the tube, inside lax.fori_loop, so the smoother is
jittable, batched over leading axes and differentiable (the projection is piecewise smooth). The final
iterate is projected onto the tube, so the root is always within `margin` of the pelvis.

How close (bench/root_smoother.py; 8 shared clips, all frames):
- float32 t2mjax against the same schedule in float64: max 0.15 mm;
- distance root to pelvis: max 0.0600 m (the margin), mean 4.14 cm;
- against the published smoothed-root targets in the shared constraints.json files, mean / max over the
  constrained frames: 05_root_path 11.60 / 22.77 cm, 06_root_waypoints 4.11 / 6.84 cm,
  07_mixed_constraints 1.65 / 2.40 cm. Those targets are the inputs the clips were generated under (smoothed
  roots of the motions they were authored from), not the smoother applied to the generated clip, so the
  figure is dominated by how far the generator strayed from its constraints: the raw pelvis is 10.56, 4.00
  and 2.83 cm from them on average (on 06 exactly 4.00 cm at each waypoint, a post-processing clamp), and
  no smoother setting closes that gap: the exact optimum scores 11.57, 4.11, 1.53 cm mean (4.01 cm max on 07);
  a closed-form quadratic smoother (min |s - p|^2 + lambda |D2 s|^2, clamped to the tube; lambda 100 to
  10000) 10.3-10.5, 3.7-4.5, 1.95-2.5 cm mean, but it is 6.3-7.8 cm (max) away from the published schedule,
  so it was not used.
"""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

MARGIN = 0.06  # m, the published tube radius around the pelvis path
ADMM_ITERATIONS = 500  # per resolution level, as published
OVER_RELAXATION = 1.8
_COARSEST_LEVEL_OFFSET = 4  # the coarsest level samples every 2^(floor(log2 T) - 4)-th frame
_MIN_LEVEL_FRAMES = 3  # an acceleration needs three frames


def second_difference_matrix(num_frames):
    """D2 [T-2, T] with rows (..., 1, -2, 1, ...): the discrete acceleration of a path (T >= 3)."""
    rows = np.arange(num_frames - 2)
    d2 = np.zeros((num_frames - 2, num_frames), np.float64)
    d2[rows, rows] = 1.0
    d2[rows, rows + 1] = -2.0
    d2[rows, rows + 2] = 1.0
    return d2


def _project_to_tube(points, centres, radius):
    """Nearest point of the disc |q - centre| <= radius, per frame."""
    offset = points - centres
    # The +tiny keeps the gradient of the norm finite at offset = 0.
    length = jnp.sqrt(jnp.sum(offset * offset, axis=-1, keepdims=True) + 1e-12)
    return centres + offset * jnp.minimum(1.0, radius / length)


@functools.lru_cache(maxsize=64)
def _x_update_matrix(num_frames):
    """rho (D2^T D2 + rho I)^-1 [N, N] with the published step rho = 0.25 sqrt(max diag D2^T D2)."""
    d2 = second_difference_matrix(num_frames)
    gram = d2.T @ d2
    step = 0.25 * math.sqrt(np.max(np.diag(gram)))
    matrix = np.linalg.inv(gram + step * np.eye(num_frames)) * step
    matrix.setflags(write=False)
    return matrix


def _admm_at_level(pelvis, initial, margin, iterations, over_relaxation):
    """ADMM on one resolution level: z = project(x + u); u += a (x - z); x = rho (G + rho I)^-1 (z - u)."""
    x_update = jnp.asarray(_x_update_matrix(pelvis.shape[-2]), pelvis.dtype)

    def iteration(_, state):
        x, u = state
        z = _project_to_tube(x + u, pelvis, margin)
        u = u + over_relaxation * (x - z)
        x = jnp.einsum("ts,...sc->...tc", x_update, z - u)
        return x, u

    x, _ = jax.lax.fori_loop(0, iterations, iteration, (initial, jnp.zeros_like(initial)))
    return x


def level_strides(num_frames):
    """The coarse-to-fine frame strides, e.g. (16, 8, 4, 2, 1) for T = 300; levels with < 3 frames dropped."""
    coarsest = max(int(math.floor(math.log2(num_frames))) - _COARSEST_LEVEL_OFFSET, 1)
    strides = [2 ** level for level in range(coarsest, -1, -1)]
    return tuple(s for s in strides if len(range(0, num_frames, s)) >= _MIN_LEVEL_FRAMES)


def _refine(path, coarse, stride):
    """Write a level's solution at every stride-th frame and fill the frames halfway between by linear
    interpolation (the last one, if past the end of the coarse samples, by linear extrapolation)."""
    path = path.at[..., ::stride, :].set(coarse)
    half = stride // 2
    if half == 0:
        return path
    between = (coarse[..., :-1, :] + coarse[..., 1:, :]) / 2
    if len(range(half, path.shape[-2], stride)) == coarse.shape[-2]:
        beyond = coarse[..., -1:, :] + (coarse[..., -1:, :] - coarse[..., -2:-1, :]) / 2
        between = jnp.concatenate([between, beyond], axis=-2)
    return path.at[..., half::stride, :].set(between)


def smooth_root_xz(pelvis_xz, margin=MARGIN, iterations=None, over_relaxation=OVER_RELAXATION):
    """Smoothed root ground path [..., T, 2] from the pelvis path [..., T, 2] (x, z), within `margin` of it.

    See the module docstring for the problem and the schedule. `margin`, `iterations` and `over_relaxation`
    are static Python numbers; iterations=None means ADMM_ITERATIONS (read at call time).
    T < 3 returns the pelvis path (nothing to smooth).
    """
    iterations = ADMM_ITERATIONS if iterations is None else iterations
    pelvis_xz = jnp.asarray(pelvis_xz)
    if pelvis_xz.ndim < 2 or pelvis_xz.shape[-1] != 2:
        raise ValueError(f"pelvis_xz: expected shape [..., T, 2], got {pelvis_xz.shape}")
    if not margin > 0:
        raise ValueError(f"margin: must be > 0 m, got {margin}")
    if iterations < 1:
        raise ValueError(f"iterations: must be >= 1, got {iterations}")
    num_frames = pelvis_xz.shape[-2]
    if num_frames < _MIN_LEVEL_FRAMES:
        return pelvis_xz
    path = jnp.broadcast_to(jnp.mean(pelvis_xz, axis=-2, keepdims=True), pelvis_xz.shape)
    for stride in level_strides(num_frames):
        coarse = _admm_at_level(pelvis_xz[..., ::stride, :], path[..., ::stride, :], margin, iterations,
                                over_relaxation)
        path = _refine(path, coarse, stride)
    # ADMM's primal iterate may sit a hair outside the tube; the margin is a promise, so project.
    return _project_to_tube(path, pelvis_xz, margin)

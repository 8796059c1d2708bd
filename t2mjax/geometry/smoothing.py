"""The root path smoother: pelvis ground path (x, z) -> the smoothed root x, z of the 369 features.

Axis letters: T frames. Functions take leading batch axes [..., T, 2]; T is static (shapes set the schedule).

It computes the schedule of Kimodo's encoder (nv-tlabs/kimodo kimodo/motion_rep/smooth_root.py, read for
what it computes): coarse-to-fine over-relaxed ADMM for min |D2 s|^2 s.t. |s - p| <= 6 cm, each level
followed by linear interpolation to the next, including the pass after the finest level that averages
every frame with the next one (so the root can leave the 6 cm tube). The schedule, in words, and how close
this float32 version is to a float64 run of it: docs/SMOOTHING.md. Each ADMM iteration is one fixed [N, N]
banded matrix product plus a projection inside lax.fori_loop: jittable, batched over leading axes, differentiable.
"""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from t2mjax.core import numerics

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
    # The floor keeps the gradient of the norm finite at offset = 0.
    length = numerics.smooth_norm(offset, 1e-6, keepdims=True)
    return centres + offset * jnp.minimum(1.0, radius / length)


# rho (G + rho I)^-1 is dense, but its entries fall off about 0.53x per frame away from the diagonal (and away
# from the ends): what lies past 32 frames sums to under 1e-9 per row, far below float32 rounding (6e-8). So the
# x-update is kept as its 2W + 1 central diagonals and costs O(N) per iteration and to build, not O(N^2), O(N^3).
X_UPDATE_HALF_WIDTH = 32
X_UPDATE_BAND = 2 * X_UPDATE_HALF_WIDTH + 1
_BAND_SOLVE_FRAMES = 4 * X_UPDATE_HALF_WIDTH + 1  # rows within 2W of an end come from an exact solve this size


def _x_update_matrix(num_frames):
    """rho (D2^T D2 + rho I)^-1 [N, N] with the published step rho = 0.25 sqrt(max diag D2^T D2)."""
    d2 = second_difference_matrix(num_frames)
    gram = d2.T @ d2
    step = 0.25 * math.sqrt(np.max(np.diag(gram)))
    return np.linalg.inv(gram + step * np.eye(num_frames)) * step


@functools.lru_cache(maxsize=256)  # a dataset build meets every level size of its clip lengths
def _x_update_band(num_frames):
    """_x_update_matrix as diagonals [N, 2W+1]: band[i, k] = M[i, i + k - W], 0 where that column is off the matrix.

    Rows within 2W of either end are those of the exact (4W+1)-frame matrix (the far end is > 2W away, so it
    cannot reach them); rows between repeat its middle row, the matrix being Toeplitz there."""
    half = X_UPDATE_HALF_WIDTH
    size = min(num_frames, _BAND_SOLVE_FRAMES)
    exact = _x_update_matrix(size)
    offsets = np.arange(-half, half + 1)
    band = np.zeros((num_frames, X_UPDATE_BAND))

    def copy_rows(exact_rows, band_rows):
        columns = exact_rows[:, None] + offsets
        inside = (columns >= 0) & (columns < size)
        band[band_rows] = np.where(inside, exact[exact_rows[:, None], np.clip(columns, 0, size - 1)], 0.0)

    if num_frames == size:
        copy_rows(np.arange(size), np.arange(size))
    else:
        head, tail = np.arange(2 * half), np.arange(size - 2 * half, size)
        copy_rows(head, head)
        copy_rows(tail, tail + num_frames - size)
        middle = np.arange(2 * half, num_frames - 2 * half)
        copy_rows(np.full(middle.size, 2 * half), middle)
    band.setflags(write=False)
    return band


def _band_matmul(band, values):
    """M @ values for M given by its diagonals: band [..., N, 2W+1], values [..., N, 2] -> [..., N, 2]."""
    half = (band.shape[-1] - 1) // 2
    num_frames = values.shape[-2]
    padded = jnp.pad(values, [(0, 0)] * (values.ndim - 2) + [(half, half), (0, 0)])
    return sum(band[..., k, None] * padded[..., k:k + num_frames, :] for k in range(band.shape[-1]))


def _admm_at_level(pelvis, initial, x_update, margin, iterations, over_relaxation):
    """ADMM on one resolution level: z = project(x + u); u += a (x - z); x = rho (G + rho I)^-1 (z - u).

    x_update is the band [N, 2W+1] of _x_update_band, or [..., N, 2W+1] with one per row (padded rows:
    smooth_root_xz_padded)."""
    x_update = jnp.asarray(x_update, pelvis.dtype)

    def iteration(_, state):
        x, u = state
        z = _project_to_tube(x + u, pelvis, margin)
        u = u + over_relaxation * (x - z)
        x = _band_matmul(x_update, z - u)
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
    interpolation (the last one, if past the end of the coarse samples, by linear extrapolation); at
    stride 1 that is the final pass over every frame."""
    half = stride // 2
    if half == 0:
        return _final_pass(coarse)
    path = path.at[..., ::stride, :].set(coarse)
    between = (coarse[..., :-1, :] + coarse[..., 1:, :]) / 2
    if len(range(half, path.shape[-2], stride)) == coarse.shape[-2]:
        beyond = coarse[..., -1:, :] + (coarse[..., -1:, :] - coarse[..., -2:-1, :]) / 2
        between = jnp.concatenate([between, beyond], axis=-2)
    return path.at[..., half::stride, :].set(between)


def _final_pass(path):
    """Kimodo's interpolation step run once more at stride 1 (half-stride 0), in place as its numpy does:
    the last frame is first extrapolated by half a step, then every frame t < T-1 becomes the mean of
    itself and frame t+1, so frame T-2 averages with the already extrapolated last frame."""
    last = path[..., -1:, :] + (path[..., -1:, :] - path[..., -2:-1, :]) / 2
    following = jnp.concatenate([path[..., 1:-1, :], last], axis=-2)
    return jnp.concatenate([(path[..., :-1, :] + following) / 2, last], axis=-2)


def smooth_root_xz(pelvis_xz, margin=MARGIN, iterations=None, over_relaxation=OVER_RELAXATION):
    """Smoothed root ground path [..., T, 2] from the pelvis path [..., T, 2] (x, z).

    The schedule is in docs/SMOOTHING.md. `margin`, `iterations` and `over_relaxation` are static Python
    numbers; iterations=None means ADMM_ITERATIONS (read at call time). The ADMM levels keep the path
    within `margin` of the pelvis; the final averaging pass can move it up to about margin + half a
    frame's pelvis step away (twice the margin at the last frame). T < 3 returns the pelvis path.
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
    # The schedule commutes with translation; centring keeps float32 rounding to the clip's extent.
    centre = jnp.mean(pelvis_xz, axis=-2, keepdims=True)
    pelvis_xz = pelvis_xz - centre
    path = jnp.zeros_like(pelvis_xz)  # the schedule starts from the mean of the path
    for stride in level_strides(num_frames):
        level_pelvis = pelvis_xz[..., ::stride, :]
        coarse = _admm_at_level(level_pelvis, path[..., ::stride, :], _x_update_band(level_pelvis.shape[-2]),
                                margin, iterations, over_relaxation)
        path = _refine(path, coarse, stride)
    return path + centre


# Padded batches: clips of different lengths in one fixed shape, so a dataset build compiles once per
# padded shape instead of once per clip length.

def padded_level_matrices(lengths, padded_frames):
    """(strides, bands) for smooth_root_xz_padded: per level, [B, N_pad, 2W+1] with each row's own x-update
    band (_x_update_band) in its first N rows and zeros elsewhere, so padded frames never couple in.

    `lengths` [B] (concrete ints) must all have the same level_strides (e.g. all T in [2^k, 2^(k+1)), T >= 5).
    """
    lengths = np.asarray(lengths)
    if lengths.ndim != 1 or lengths.size == 0 or not np.issubdtype(lengths.dtype, np.integer):
        raise ValueError(f"lengths: expected a non-empty 1-D integer array, got {lengths!r}")
    if lengths.min() < _MIN_LEVEL_FRAMES or lengths.max() > padded_frames:
        raise ValueError(f"lengths: must lie in [{_MIN_LEVEL_FRAMES}, padded_frames = {padded_frames}], got "
                         f"[{lengths.min()}, {lengths.max()}]")
    strides = level_strides(int(lengths[0]))
    mismatched = [int(n) for n in lengths if level_strides(int(n)) != strides]
    if mismatched:
        raise ValueError(f"lengths: all rows need the level strides {strides} of length {lengths[0]}; "
                         f"{mismatched[:5]} differ (group clips by smoothing.level_strides)")
    matrices = []
    for stride in strides:
        padded_count = len(range(0, padded_frames, stride))
        matrix = np.zeros((lengths.size, padded_count, X_UPDATE_BAND))
        for row, length in enumerate(lengths):
            count = len(range(0, int(length), stride))
            matrix[row, :count] = _x_update_band(count)
        matrices.append(matrix)
    return strides, tuple(matrices)


def _take_frame(path, index):
    """path[b, index[b]] as [B, 1, 2]."""
    return jnp.take_along_axis(path, index[:, None, None], axis=1)


def _refine_padded(path, coarse, stride, lengths):
    """_refine with each row's own length: the extrapolated frame sits at the row's last coarse sample."""
    frame = jnp.arange(path.shape[1])
    if stride == 1:
        last = _take_frame(coarse, lengths - 1)
        last = last + (last - _take_frame(coarse, lengths - 2)) / 2
        following = jnp.concatenate([coarse[:, 1:], coarse[:, -1:]], axis=1)
        following = jnp.where((frame == lengths[:, None] - 2)[..., None], last, following)
        return jnp.where((frame == lengths[:, None] - 1)[..., None], last, (coarse + following) / 2)
    path = path.at[:, ::stride].set(coarse)
    half = stride // 2
    between = (coarse[:, :-1] + coarse[:, 1:]) / 2
    slots = len(range(half, path.shape[1], stride))
    if slots > between.shape[1]:
        between = jnp.concatenate([between, coarse[:, -1:]], axis=1)
    count = (lengths + stride - 1) // stride  # coarse samples of each row
    last = _take_frame(coarse, count - 1)
    beyond = last + (last - _take_frame(coarse, count - 2)) / 2
    extrapolate = (half + (count[:, None] - 1) * stride < lengths[:, None]) & (jnp.arange(slots) == count[:, None] - 1)
    return path.at[:, half::stride].set(jnp.where(extrapolate[..., None], beyond, between))


def smooth_root_xz_padded(pelvis_xz, lengths, strides, matrices, margin=MARGIN, iterations=None,
                          over_relaxation=OVER_RELAXATION):
    """smooth_root_xz of each row's first lengths[b] frames, for rows padded to one length [B, T_pad, 2].

    `strides` and `matrices` come from padded_level_matrices(lengths, T_pad) (numpy, outside jit);
    `lengths` [B] may be traced. Frames at or past a row's length come back as 0.
    """
    iterations = ADMM_ITERATIONS if iterations is None else iterations
    pelvis_xz = jnp.asarray(pelvis_xz)
    if pelvis_xz.ndim != 3 or pelvis_xz.shape[-1] != 2:
        raise ValueError(f"pelvis_xz: expected shape [B, T_pad, 2], got {pelvis_xz.shape}")
    lengths = jnp.asarray(lengths, jnp.int32)
    valid = (jnp.arange(pelvis_xz.shape[1]) < lengths[:, None])[..., None]
    centre = jnp.sum(jnp.where(valid, pelvis_xz, 0.0), axis=1, keepdims=True) / lengths[:, None, None]
    pelvis_xz = jnp.where(valid, pelvis_xz - centre, 0.0)
    path = jnp.zeros_like(pelvis_xz)
    for stride, x_update in zip(strides, matrices):
        coarse = _admm_at_level(pelvis_xz[:, ::stride], path[:, ::stride], x_update, margin, iterations,
                                over_relaxation)
        path = _refine_padded(path, coarse, stride, lengths)
    return jnp.where(valid, path + centre, 0.0)

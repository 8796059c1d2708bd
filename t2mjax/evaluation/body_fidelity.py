"""Body fidelity by the trained evaluator (t2mjax/nn/motion_evaluator.py): accuracy, FID, diversity, multimodality.

Axis letters: N motions, E embedding.

A motion (a case's delivered clip, valid frames only, or a ground-truth clip) is cut into the evaluator's
windows (labels.windows); its embedding and its logits are the means over its windows. Definitions (MDM,
Tevet et al. 2023, section on action-to-motion, after Action2Motion):

- accuracy: share of motions whose argmax content (style) logit is the label of the clip the case came from;
- FID: Frechet distance between Gaussians fitted to two embedding sets (generated vs held-out ground truth);
- diversity: mean distance between the embeddings of S_d = 200 random pairs of different motions;
- multimodality: per action (here the content x style cell the caption names), mean distance between S_l = 20
  random pairs of different motions of that action, then the mean over the actions with two motions or more.
"""

import functools
import pathlib

import jax
import numpy as np

from t2mjax.persistence import components
from t2mjax.nn import motion_evaluator
from t2mjax.evaluation import labels as labels_io

DEFAULT_EVALUATOR = "motion-evaluator"  # under t2mjax/weights/
DIVERSITY_PAIRS = 200
MULTIMODALITY_PAIRS = 20
CHUNK = 256  # windows per jitted call


def default_path():
    return pathlib.Path(__file__).resolve().parents[1] / "weights" / DEFAULT_EVALUATOR


def load(directory=None):
    return components.load(directory or default_path(), kind="motion_evaluator")


@functools.partial(jax.jit, static_argnames=("cfg",))
def _apply(variables, cfg, windows_BW369):
    return motion_evaluator.apply(variables, cfg, windows_BW369)


def embed(evaluator, motions):
    """(embeddings [N, E], content logits [N, C], style logits [N, S]) of motions (a list of [T_i, 369])."""
    cfg = evaluator.config
    cut = [labels_io.windows(m, cfg.window) for m in motions]
    owner = np.concatenate([np.full(len(w), i) for i, w in enumerate(cut)])
    stacked = np.concatenate(cut)
    outputs = [[], [], []]
    for start in range(0, len(stacked), CHUNK):
        part = stacked[start:start + CHUNK]
        padded = np.concatenate([part, np.repeat(part[-1:], CHUNK - len(part), 0)])  # one compiled shape
        for store, value in zip(outputs, jax.device_get(_apply(evaluator.variables, cfg, padded))):
            store.append(np.asarray(value[:len(part)], np.float64))
    counts = np.bincount(owner, minlength=len(motions))[:, None]
    return tuple(np.stack([np.bincount(owner, weights=column, minlength=len(motions)) for column in value.T], -1)
                 / counts for value in (np.concatenate(o) for o in outputs))


def accuracy(logits, names, label_names):
    """Share of rows whose argmax over `names` is their label (label_names: one per row)."""
    index = {name: i for i, name in enumerate(names)}
    unknown = sorted(set(label_names) - set(index))
    if unknown:
        raise ValueError(f"labels {unknown} are not among the evaluator's classes {list(names)}")
    return float(np.mean(np.argmax(logits, -1) == np.array([index[n] for n in label_names])))


def fid(a_NE, b_ME):
    """Frechet distance between Gaussians fitted to two embedding sets (each at least 2 rows)."""
    mu_a, mu_b = a_NE.mean(0), b_ME.mean(0)
    cov_a, cov_b = np.cov(a_NE, rowvar=False), np.cov(b_ME, rowvar=False)
    # tr sqrt(cov_a cov_b) = tr sqrt(S cov_b S) with S = sqrt(cov_a): a symmetric PSD root, stable for the
    # rank-deficient covariances of small sets (a general matrix square root is not).
    values, vectors = np.linalg.eigh(cov_a)
    root_a = (vectors * np.sqrt(np.clip(values, 0.0, None))) @ vectors.T
    cross = np.sqrt(np.clip(np.linalg.eigvalsh(root_a @ cov_b @ root_a), 0.0, None)).sum()
    return float(np.sum((mu_a - mu_b) ** 2) + np.trace(cov_a) + np.trace(cov_b) - 2.0 * cross)


def _pair_distance(rng, embeddings, pairs):
    """Mean distance over `pairs` random pairs of two different rows."""
    first = rng.integers(0, len(embeddings), pairs)
    second = (first + rng.integers(1, len(embeddings), pairs)) % len(embeddings)
    return float(np.mean(np.linalg.norm(embeddings[first] - embeddings[second], axis=-1)))


def diversity(embeddings, seed=0, pairs=DIVERSITY_PAIRS):
    return _pair_distance(np.random.default_rng(seed), embeddings, pairs) if len(embeddings) >= 2 else float("nan")


def multimodality(embeddings, label_names, seed=0, pairs=MULTIMODALITY_PAIRS):
    rng = np.random.default_rng(seed)
    label_names = np.asarray(label_names)
    groups = [embeddings[label_names == name] for name in sorted(set(label_names.tolist()))]
    values = [_pair_distance(rng, group, pairs) for group in groups if len(group) >= 2]
    return float(np.mean(values)) if values else float("nan")

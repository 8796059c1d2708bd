"""The body GPT's data: a trained VQ and its stats, the dataset tokenised once, fixed evaluation rows.

Axis letters: R rows, M tokens per row, T frames, A active dims.
A VQ trained by train/vq.py keeps its stats beside it (RUN/stats) and records their digest and its root
mode; the GPT's tokens must come from exactly that normalisation, so other stats are refused.
"""

import os

import jax
import numpy as np

from t2mjax.persistence import assemble, components
from t2mjax import vq
from t2mjax.data import loader, records
from train import vq_features


def vq_stats_dir(vq_dir, dataset, stats_dir=None):
    """The stats folder to tokenise with: `stats_dir`, else the VQ run's stats/, else the dataset's bones_stats."""
    if stats_dir is not None:
        return stats_dir
    beside = os.path.join(os.path.dirname(os.path.abspath(vq_dir)), "stats")
    return beside if os.path.isdir(beside) else os.path.join(dataset.directory, "bones_stats")


def load_vq(vq_dir, dataset, stats_dir=None):
    """(VQ component, stats, root mode or None, stats folder) checked against what the VQ recorded."""
    component = components.load(vq_dir, kind="vq")
    folder = vq_stats_dir(vq_dir, dataset, stats_dir)
    stats = (assemble.read_stats(folder) if dataset.kind == records.SOMA369 else dataset.stats())
    recorded = component.meta.get("stats_digest")
    if recorded is not None and recorded != assemble.stats_digest(stats):
        raise ValueError(f"stats: {folder} are not the stats the VQ in {vq_dir} was trained with (pass --stats "
                         "with its run's stats/ folder)")
    if component.config.input_width != len(stats["Mean"]):
        raise ValueError(f"vq: input_width {component.config.input_width} does not match the {len(stats['Mean'])} "
                         f"dims of the stats in {folder}")
    mode = vq_features.stats_mode(stats) if dataset.kind == records.SOMA369 else None
    return component, stats, mode, folder


def make_encode_fn(component, stats, mode):
    """features [T, C] as stored -> VQ token ids [T // 4] (jitted per clip length)."""
    cfg, variables = component.config, vq.inference_variables(component.variables)
    encode = jax.jit(lambda variables, x_BTA: vq.encode(variables, cfg, x_BTA))
    normalise = vq_features.normaliser(stats)

    def encode_fn(features_TC):
        x_TA = (normalise.map({"features": np.asarray(features_TC)})["features"] if mode is None
                else vq_features.model_input(features_TC, stats, mode))
        return np.asarray(encode(variables, x_TA[None]))[0]

    return encode_fn


def tokenise(dataset, encode_fn, split, seed=0, frames_per_token=4):
    """{clip id: ids [N]} of the clips of `split` (t2mjax.data.loader.token_rows: one crop per clip)."""
    if not dataset.positions(split, frames_per_token):
        return {}
    return loader.token_rows(dataset, encode_fn, split=split, frames_per_token=frames_per_token, seed=seed)


def caption_rows(dataset, tokens_by_clip, end_id, pad_id, frames_per_token=4):
    """One row per (clip, caption): the caption's segment of tokens as TokenRow takes it, END, PAD after.

    Returns {'ids' [R, M], 'length' [R], 'has_end' [R], 'caption' [R]} (M = longest row + 1), or None."""
    rows, texts = [], []
    for clip_id, ids in tokens_by_clip.items():
        for entry in dataset.clips[dataset.position(clip_id)]["captions"]:
            start, end = entry["start"] // frames_per_token, entry["end"] // frames_per_token
            rows.append(np.asarray(ids[start:max(end, start + 1)], np.int32))
            texts.append(entry["text"])
    if not rows:
        return None
    width = max(len(row) for row in rows) + 1
    ids_RM = np.full((len(rows), width), pad_id, np.int32)
    for index, row in enumerate(rows):
        ids_RM[index, :len(row)] = row
        ids_RM[index, len(row)] = end_id
    return {"ids": ids_RM, "length": np.array([len(row) for row in rows], np.int32),
            "has_end": np.ones(len(rows), bool), "caption": np.array(texts)}


def spread(rows, limit):
    """At most `limit` rows, evenly spaced over the set (all of them when there are fewer)."""
    count = len(rows["length"])
    if count <= limit:
        return rows
    keep = np.linspace(0, count - 1, limit).round().astype(int)
    return {name: value[keep] for name, value in rows.items()}


def tile(rows, repeats):
    """Each row `repeats` times (a windowed evaluation then draws that many windows per row)."""
    return {name: np.concatenate([value] * repeats) for name, value in rows.items()}


def dataset_captions(dataset):
    """Every caption text of the dataset (all splits), sorted and unique: the GPT's caption features cover them."""
    return sorted({entry["text"] for clip in dataset.clips for entry in clip["captions"]})


def longest(tokens_by_clip):
    return max((len(ids) for ids in tokens_by_clip.values()), default=0)

"""Caption features for the engine: text-encoder features (CLIP's or MiniLM's) cached by caption text, or features
given directly."""

import zlib

import numpy as np

from t2mjax.core import buckets
from t2mjax.text import clip, minilm, tokenizer


# New captions are encoded in chunks of exactly this many rows, grouped by their own length bucket and padded
# to it by repeating a row: a caption's feature is then the same bits whatever captions it was encoded with
# (row results of a fixed-shape XLA:CPU matmul do not depend on the other rows), so a clip never depends on its
# batch mates or the batch size. 4: a batch-1 caption costs 1.4-1.7x a one-row call, 256 captions a third of the time of
# one call each (bench/results/caption_chunks.md).
CHUNK = 4


def fixed_chunks(bucket_of_row):
    """(rows, padded) pairs covering every row index of `bucket_of_row` (a bucket per row): `rows` are up to
    CHUNK rows of one bucket, `padded` the same rows repeated up to exactly CHUNK (the shape every call has)."""
    groups = {}
    for row, bucket in enumerate(bucket_of_row):
        groups.setdefault(bucket, []).append(row)
    for rows in groups.values():
        for start in range(0, len(rows), CHUNK):
            chunk = rows[start:start + CHUNK]
            yield chunk, chunk + [chunk[0]] * (CHUNK - len(chunk))


class CaptionEncoder:
    """The bundle's CLIP text tower behind a cache (a caption is encoded once per engine)."""

    def __init__(self, variables, cfg):
        self.variables, self.cfg = variables, cfg
        self._cache = {}
        self.hits = 0
        self.misses = 0

    @property
    def width(self):
        return self.cfg.embed_dim

    def encode(self, captions):
        """Features float32 [B, C] (CLIP's are not normalised) of non-empty caption strings."""
        missing = list(dict.fromkeys(c for c in captions if c not in self._cache))
        self.hits += len(captions) - len(missing)  # a caption repeated within one call is encoded once
        self.misses += len(missing)
        if missing:
            self._encode_new(missing)
        return np.stack([self._cache[c] for c in captions])

    def _encode_new(self, missing):
        """Encode the captions `missing` into the cache."""
        ids = tokenizer.tokenize(missing)
        row_buckets = [buckets.context_bucket(int(last), self.cfg.context_length) for last in np.argmax(ids, axis=-1)]
        for rows, padded in fixed_chunks(row_buckets):
            features = np.asarray(clip.encode_text(self.variables, self.cfg, ids[padded]), np.float32)
            self._cache.update((missing[row], features[index]) for index, row in enumerate(rows))


class SentenceEncoder(CaptionEncoder):
    """The bundle's MiniLM sentence encoder (t2mjax.text.minilm) behind the same cache: L2-normalised features."""

    def __init__(self, variables, cfg, sentence_tokenizer):
        super().__init__(variables, cfg)
        self.tokenizer = sentence_tokenizer  # a t2mjax.text.sentence_tokenizer.SentenceTokenizer of the same component

    @classmethod
    def from_component(cls, variables, cfg, meta, where="minilm"):
        """The encoder of a minilm component: its variables, config and meta (which holds the tokenizer)."""
        from t2mjax.text.sentence_tokenizer import SentenceTokenizer

        return cls(variables, cfg, SentenceTokenizer.from_meta(meta, cfg, where))

    @property
    def width(self):
        return self.cfg.width

    def _encode_new(self, missing):
        # Fixed chunks of one sentence bucket each (CHUNK's rule above).
        ids_BN, mask_BN = self.tokenizer.tokenize(missing)
        row_buckets = [buckets.sentence_bucket(int(length), self.cfg.max_seq_length) for length in mask_BN.sum(-1)]
        for rows, padded in fixed_chunks(row_buckets):
            features = np.asarray(minilm.encode_text(self.variables, self.cfg, ids_BN[padded], mask_BN[padded]),
                                  np.float32)
            self._cache.update((missing[row], features[index]) for index, row in enumerate(rows))


def bundle_encoder(loaded):
    """The encoder of a loaded bundle's (t2mjax.persistence.bundle.Bundle) CLIP tower or MiniLM component, whichever it holds;
    ValueError when it has neither."""
    if "minilm" in loaded.components:
        component = loaded.components["minilm"]
        return SentenceEncoder.from_component(component.variables, component.config, component.meta,
                                              f"bundle {loaded.path}: components.minilm")
    if "clip" in loaded.components:
        return CaptionEncoder(loaded.variables("clip"), loaded.config("clip"))
    raise ValueError(f"bundle {loaded.path}: no clip or minilm component (a text encoder) to encode captions with")


def features_of(encoder, items):
    """(features [B, C], names) from an encoder (CaptionEncoder, SentenceEncoder or text_table.TableEncoder):
    strings are encoded (one call for all of them), arrays [C] or [1, C] are caption features used as they are (their name is "")."""
    texts = [item for item in items if isinstance(item, str)]
    encoded = iter(encoder.encode(texts)) if texts else iter(())
    rows, names = [], []
    for index, item in enumerate(items):
        if isinstance(item, str):
            rows.append(next(encoded))
            names.append(item)
            continue
        feature = np.asarray(item, np.float32).reshape(-1)
        if feature.shape != (encoder.width,) or not np.all(np.isfinite(feature)):
            raise ValueError(f"captions[{index}]: a caption feature must be {encoder.width} finite numbers "
                             f"(shape [{encoder.width}] or [1, {encoder.width}]), got shape {np.shape(item)}")
        rows.append(feature)
        names.append("")
    return np.stack(rows), names

def seeded_feature(text, dim=512):
    """A fixed caption feature for a model trained without CLIP weights: standard normal [dim] float32 seeded by
    the caption's whitespace-normalised text (crc32), so the same caption always gets the same vector."""
    key = " ".join(text.split()).encode("utf-8")
    return np.random.default_rng(zlib.crc32(key)).standard_normal(dim).astype(np.float32)

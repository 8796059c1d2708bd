"""The text component of a bundle trained without CLIP weights: its training captions and their features.

Axis letters: N table captions, C caption feature width.

Free text reaches such a model through the nearest training caption: the captions are split into CLIP BPE tokens
(t2mjax.text.tokenizer), each token weighted by its inverse document frequency over the table (so the words every
caption shares, "a", "person", weigh little), and a request takes the feature of the caption with the largest
weighted Jaccard overlap (ties: the first). docs/DEFAULT_MODEL.md says why and what it cannot do.
"""

import dataclasses
import math

import jax
import numpy as np

from t2mjax.text import tokenizer
from t2mjax.text.captions import seeded_feature
from t2mjax.core.config import DictConfig


@dataclasses.dataclass(frozen=True)
class TextTableConfig(DictConfig):
    captions: tuple = ()
    width: int = 512

    def __post_init__(self):
        object.__setattr__(self, "captions", tuple(self.captions))
        if not self.captions or not all(isinstance(c, str) and c.strip() for c in self.captions):
            raise ValueError("TextTableConfig.captions: must be a non-empty list of non-empty strings")
        if len(set(self.captions)) != len(self.captions):
            raise ValueError("TextTableConfig.captions: must be unique")
        if isinstance(self.width, bool) or not isinstance(self.width, int) or self.width < 1:
            raise ValueError(f"TextTableConfig.width: must be an integer >= 1, got {self.width!r}")


def init(key, cfg):
    """{"table": {"features": [N, C]}}: each caption's seeded feature (deterministic; `key` is not used)."""
    del key
    return {"table": {"features": np.stack([seeded_feature(text, cfg.width) for text in cfg.captions])}}


def abstract(cfg):
    return {"table": {"features": jax.ShapeDtypeStruct((len(cfg.captions), cfg.width), np.float32)}}


def _tokens(text):
    return set(tokenizer.encode_caption(text))


class TableEncoder:
    """The CaptionEncoder interface (width, encode, hits, misses; captions.features_of) over a text table."""

    def __init__(self, variables, cfg):
        self.cfg = cfg
        self.table = np.asarray(variables["table"]["features"], np.float32)
        self.token_sets = [_tokens(text) for text in cfg.captions]
        counts = {}
        for tokens in self.token_sets:
            for token in tokens:
                counts[token] = counts.get(token, 0) + 1
        self.weights = {token: math.log(1.0 + len(cfg.captions) / count) for token, count in counts.items()}
        self.hits = 0
        self.misses = 0

    @property
    def width(self):
        return self.cfg.width

    def match(self, text):
        """(index of the nearest training caption, its weighted token overlap in [0, 1])."""
        tokens = _tokens(text)
        best, best_score = 0, -1.0
        for index, candidate in enumerate(self.token_sets):
            union = sum(self.weights.get(t, math.log(1.0 + len(self.token_sets))) for t in tokens | candidate)
            shared = sum(self.weights[t] for t in tokens & candidate)
            score = shared / union if union else 0.0
            if score > best_score:
                best, best_score = index, score
        return best, best_score

    def note(self, text):
        index, score = self.match(text)
        return (f"caption: no CLIP in this bundle; {text!r} was matched to the training caption "
                f"{self.cfg.captions[index]!r} (weighted token overlap {score:.2f})")

    def encode(self, captions):
        self.misses += len(captions)
        return np.stack([self.table[self.match(text)[0]] for text in captions])

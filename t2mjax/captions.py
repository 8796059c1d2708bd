"""Caption features for the engine: CLIP text features cached by caption text, or features given directly."""

import numpy as np

from t2mjax import clip, tokenizer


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
        """Features float32 [B, C] (not normalised) of non-empty caption strings."""
        missing = list(dict.fromkeys(c for c in captions if c not in self._cache))
        self.hits += len(captions) - len(missing)  # a caption repeated within one call is encoded once
        self.misses += len(missing)
        if missing:
            features = np.asarray(clip.encode_text(self.variables, self.cfg, tokenizer.tokenize(missing)), np.float32)
            self._cache.update(zip(missing, features))
        return np.stack([self._cache[c] for c in captions])

    def features(self, items):
        """(features [B, C], names): strings are encoded (one CLIP call for all new ones), arrays [C] or [1, C]
        are caption features used as they are (their name is "")."""
        texts = [item for item in items if isinstance(item, str)]
        encoded = iter(self.encode(texts)) if texts else iter(())
        rows, names = [], []
        for index, item in enumerate(items):
            if isinstance(item, str):
                rows.append(next(encoded))
                names.append(item)
                continue
            feature = np.asarray(item, np.float32).reshape(-1)
            if feature.shape != (self.width,) or not np.all(np.isfinite(feature)):
                raise ValueError(f"captions[{index}]: a caption feature must be {self.width} finite numbers "
                                 f"(shape [{self.width}] or [1, {self.width}]), got shape {np.shape(item)}")
            rows.append(feature)
            names.append("")
        return np.stack(rows), names

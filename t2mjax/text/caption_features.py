"""Captions -> a controller's caption features, the way that controller was trained.

Axis letters: B captions, C feature width.

A controller component's meta["caption_features"] names its features (the trainer records it, the engine and
`t2mjax eval` read it):
- {"kind": "class"} (the default when the key is absent): each caption maps to a caption class by keywords
  ("backward" -> walk backward, "jog" or "run" -> jog, else walk) and each class has a fixed random vector
  (standard normal, CLASS_DIM wide, seeded by the crc32 of the class name): for training without CLIP weights.
- {"kind": "clip"}: the CLIP text tower's features (t2mjax.text.captions.CaptionEncoder over a bundle's clip
  component), not normalised.
- {"kind": "seeded"}: t2mjax.text.captions.seeded_feature of the caption (one fixed vector per training caption); in a
  bundle with a text table (t2mjax.text.text_table) free text takes the feature of its nearest training caption.
- {"kind": "minilm"}: the all-MiniLM-L6-v2 sentence encoder's features (t2mjax.text.captions.SentenceEncoder over a
  bundle's minilm component; docs/TEXT_ENCODERS.md), L2-normalised, 384 wide.
"""

import zlib

import numpy as np

from t2mjax.text.captions import SentenceEncoder, seeded_feature

CLASS_DIM = 512
CAPTION_CLASSES = ("walk", "jog", "walk backward")
KINDS = ("class", "clip", "seeded", "minilm")


def caption_class(text):
    """The caption class of a caption text (the keyword rule above)."""
    lowered = text.lower()
    if "backward" in lowered:
        return "walk backward"
    if "jog" in lowered or "run" in lowered:
        return "jog"
    return "walk"


def class_feature(name, dim=CLASS_DIM):
    """The fixed random feature [dim] float32 of a caption class."""
    if name not in CAPTION_CLASSES:
        raise ValueError(f"caption class: {name!r} is not one of {list(CAPTION_CLASSES)}")
    return np.random.default_rng(zlib.crc32(name.encode("utf-8"))).standard_normal(dim).astype(np.float32)


def feature_kind(meta, where="controller"):
    """One of KINDS from a component's meta (ValueError on anything else)."""
    spec = meta.get("caption_features", {"kind": "class"}) if isinstance(meta, dict) else None
    if not isinstance(spec, dict) or spec.get("kind") not in KINDS:
        raise ValueError(f"{where}: meta['caption_features'] must be {{'kind': K}} with K one of {list(KINDS)}, "
                         f"got {spec!r}")
    return spec["kind"]


def controller_caption_features(captions, meta, caption_dim, text_encoder=None, where="controller"):
    """Caption features float32 [B, caption_dim] for a controller whose component meta is `meta`.

    text_encoder: a bundle's text encoder (t2mjax.text.captions.CaptionEncoder over its clip component, a
    SentenceEncoder over its minilm component, or a t2mjax.text.text_table.TableEncoder), needed for kinds "clip" and
    "minilm" and used for kind "seeded" when it is a table.
    ValueError when the features cannot be made or their width is not the controller's caption_dim.
    """
    captions = list(captions)
    for index, caption in enumerate(captions):
        if not isinstance(caption, str) or not caption.strip():
            raise ValueError(f"captions[{index}]: must be a non-empty string, got {caption!r}")
    kind = feature_kind(meta, where)
    if kind == "class":
        if caption_dim != CLASS_DIM:
            raise ValueError(f"{where}: caption_dim is {caption_dim}, but class caption features (meta "
                             f"caption_features kind 'class') are {CLASS_DIM} wide; the controller does not match")
        table = {name: class_feature(name) for name in CAPTION_CLASSES}
        return np.stack([table[caption_class(caption)] for caption in captions]) if captions else \
            np.zeros((0, CLASS_DIM), np.float32)
    if kind == "seeded":
        if hasattr(text_encoder, "match"):  # a text table: the nearest training caption's feature
            features = np.asarray(text_encoder.encode(captions), np.float32)
        else:
            features = np.stack([seeded_feature(caption, caption_dim) for caption in captions])
        if features.shape[1:] != (caption_dim,):
            raise ValueError(f"{where}: caption_dim is {caption_dim}, but the text table gives {features.shape[1:]}-"
                             f"wide features; the bundle does not match the controller")
        return features
    if kind == "minilm":
        if not isinstance(text_encoder, SentenceEncoder):
            raise ValueError(f"{where}: its caption features are all-MiniLM-L6-v2's (meta caption_features kind "
                             f"'minilm'); give a bundle whose minilm component encodes the captions")
        return _encoded(text_encoder, captions, caption_dim, "MiniLM encoder", where)
    if text_encoder is None or hasattr(text_encoder, "match") or isinstance(text_encoder, SentenceEncoder):
        raise ValueError(f"{where}: its caption features are CLIP's (meta caption_features kind 'clip'); give a "
                         f"bundle whose clip component encodes the captions (--bundle)")
    return _encoded(text_encoder, captions, caption_dim, "CLIP text tower", where)


def _encoded(text_encoder, captions, caption_dim, encoder_name, where):
    """The encoder's features float32 [B, caption_dim] of `captions`, once its width is the controller's."""
    if text_encoder.width != caption_dim:
        raise ValueError(f"{where}: caption_dim is {caption_dim}, but the {encoder_name} gives {text_encoder.width}-"
                         f"wide features; the bundle does not match the controller")
    return np.asarray(text_encoder.encode(captions), np.float32)

"""Captions from labels: the Bandai-Namco-2 corpus has content and style labels and no text.

Each (content, style) pair gets several paraphrases from two template families: a subject that carries the
style ("an elderly person") followed by an action that carries the content ("walks forward"), and a plain
subject followed by the action and a style adverb ("a person walks forward slowly"). Side words come from one
`{side}` slot, so mirroring a caption (t2mjax.data.mirror.mirror_caption) gives a caption of the mirrored
content: mirrored_content swaps wave-left-hand <-> wave-right-hand and walk-turn-left <-> walk-turn-right.

The vocabularies are read from the corpus' cfg/content_label.txt and cfg/style_label.txt (one label a line,
with or without the "dataset-2_" prefix, in index order); the known lists below are the default. A label
without templates here is an error naming the file, not a caption made up.
"""

import dataclasses
import pathlib
import re

LABEL_PREFIX = "dataset-2_"
CONTENT_FILE, STYLE_FILE = "content_label.txt", "style_label.txt"

# The corpus' labels in its cfg/ order (the JSON annotations index into these).
DEFAULT_CONTENTS = ("walk", "walk-turn-left", "walk-turn-right", "run", "wave-both-hands", "wave-left-hand",
                    "wave-right-hand", "raise-up-both-hands", "raise-up-left-hand", "raise-up-right-hand")
DEFAULT_STYLES = ("active", "elderly", "exhausted", "feminine", "masculine", "normal", "youthful")

# Per content: what is done, as third-person verb phrases; "{side}" is the one place left/right appears.
_ACTIONS = {
    "walk": ("walks forward", "walks straight ahead", "takes a few steps forward"),
    "walk-turn": ("walks forward and turns {side}", "walks and makes a {side} turn",
                  "walks ahead, then turns to the {side}"),
    "run": ("runs forward", "runs straight ahead", "runs ahead quickly"),
    "wave-both-hands": ("waves both hands", "waves with both hands", "waves both arms in the air"),
    "wave-hand": ("waves with the {side} hand", "waves the {side} hand", "raises the {side} hand and waves it"),
    "raise-up-both-hands": ("raises both hands", "lifts both hands up", "puts both arms up in the air"),
    "raise-up-hand": ("raises the {side} hand", "lifts the {side} hand up", "puts the {side} arm up in the air"),
}
_SIDED = re.compile(r"^(?P<stem>.+)-(?P<side>left|right)(?P<tail>-hand)?$")

# Per style: subjects that carry it, and adverbs for a plain subject.
_SUBJECTS = {
    "active": ("an energetic person", "a lively man", "someone full of energy"),
    "elderly": ("an elderly person", "an old man", "an old person"),
    "exhausted": ("a tired man", "an exhausted person", "a worn-out person"),
    "feminine": ("a woman", "a graceful woman", "a person with feminine poise"),
    "masculine": ("a man", "a burly man", "a person with a masculine bearing"),
    "normal": ("a person", "someone", "a human"),
    "youthful": ("a young person", "a youthful man", "a young, bouncy person"),
}
_ADVERBS = {
    "active": ("energetically", "with lots of energy"),
    "elderly": ("slowly, like an elderly person", "stiffly and slowly"),
    "exhausted": ("wearily", "as if exhausted"),
    "feminine": ("in a feminine way", "gracefully"),
    "masculine": ("in a masculine way", "with broad, heavy movements"),
    "normal": ("in an ordinary way", "naturally"),
    "youthful": ("in a youthful way", "with a spring in the step"),
}
_PLAIN_SUBJECT = "a person"


@dataclasses.dataclass(frozen=True)
class LabelCaption:
    """One caption and the label pair it was made from."""

    text: str
    content: str
    style: str


@dataclasses.dataclass(frozen=True)
class LabelVocabulary:
    """The corpus' content and style labels, in the index order of its JSON annotations."""

    contents: tuple = DEFAULT_CONTENTS
    styles: tuple = DEFAULT_STYLES

    def __post_init__(self):
        for field, labels, known in (("contents", self.contents, _content_templates),
                                     ("styles", self.styles, _SUBJECTS.get)):
            if not labels or len(set(labels)) != len(labels):
                raise ValueError(f"{field}: must be non-empty and without repeats, got {labels!r}")
            unknown = [label for label in labels if known(label) is None]
            if unknown:
                raise ValueError(f"{field}: no caption templates for {unknown}; known are "
                                 f"{list(DEFAULT_CONTENTS if field == 'contents' else DEFAULT_STYLES)}")


def _content_templates(content):
    """(actions with {side} filled, side) for a content label, or None when it has no templates."""
    match = _SIDED.match(content)
    if match is None:
        actions = _ACTIONS.get(content)
        return None if actions is None else (actions, None)
    key = f"{match['stem']}{match['tail'] or ''}"
    actions = _ACTIONS.get(key)
    return None if actions is None else (tuple(a.format(side=match["side"]) for a in actions), match["side"])


def mirrored_content(content):
    """The content label of the mirrored clip: left <-> right (wave-left-hand -> wave-right-hand)."""
    match = _SIDED.match(content)
    if match is None:
        return content
    other = "right" if match["side"] == "left" else "left"
    return f"{match['stem']}-{other}{match['tail'] or ''}"


def labelled_captions(content, style):
    """The captions of one (content, style) pair, each with its labels; ValueError for an unknown label."""
    templates = _content_templates(content)
    if templates is None:
        raise ValueError(f"content: unknown label {content!r}; known are {list(DEFAULT_CONTENTS)}")
    if style not in _SUBJECTS:
        raise ValueError(f"style: unknown label {style!r}; known are {list(DEFAULT_STYLES)}")
    actions, _ = templates
    texts = [f"{subject} {action}" for subject in _SUBJECTS[style] for action in actions]
    texts += [f"{_PLAIN_SUBJECT} {action} {adverb}" for action, adverb in zip(actions, _ADVERBS[style])]
    return tuple(LabelCaption(text, content, style) for text in texts)


def captions_for(content, style):
    """The caption texts of one (content, style) pair (several paraphrases, fixed order)."""
    return tuple(caption.text for caption in labelled_captions(content, style))


def caption_table(vocabulary=None):
    """Every caption of every (content, style) pair of the vocabulary, with its labels."""
    vocabulary = LabelVocabulary() if vocabulary is None else vocabulary
    return tuple(caption for content in vocabulary.contents for style in vocabulary.styles
                 for caption in labelled_captions(content, style))


def _read_label_file(path):
    try:
        lines = pathlib.Path(path).read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as error:
        raise ValueError(f"{path}: cannot read the label list ({error})") from None
    labels = tuple(line.strip().removeprefix(LABEL_PREFIX) for line in lines if line.strip())
    if not labels:
        raise ValueError(f"{path}: no labels (expected one label a line)")
    return labels


def read_vocabulary(cfg_dir=None):
    """The vocabulary of a corpus' cfg/ folder (the default lists when cfg_dir is None or lacks the files)."""
    if cfg_dir is None:
        return LabelVocabulary()
    cfg_dir = pathlib.Path(cfg_dir)
    contents, styles = DEFAULT_CONTENTS, DEFAULT_STYLES
    if (cfg_dir / CONTENT_FILE).is_file():
        contents = _read_label_file(cfg_dir / CONTENT_FILE)
    if (cfg_dir / STYLE_FILE).is_file():
        styles = _read_label_file(cfg_dir / STYLE_FILE)
    try:
        return LabelVocabulary(contents, styles)
    except ValueError as error:
        raise ValueError(f"{cfg_dir}: {error}") from None

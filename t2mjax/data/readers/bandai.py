"""The Bandai-Namco-Research-Motiondataset-2 corpus: labelled BVH clips, captions made from the labels.

Axis letters: T frames, J joints (30).
A corpus folder holds cfg/content_label.txt (and style_label.txt) and data/dataset-2_{content}_{style}_{take}.bvh,
each with a JSON {"content": i, "style": j} of indices into the cfg lists. It is found wherever it lies: as
the SRC itself, inside the public repository (dataset/Bandai-Namco-Research-Motiondataset-2/), or inside an
archive SRC (readers/archive.py). Clip ids are "bandai-namco-2/<file stem>" in every layout, so the same
files build the same dataset. The motion goes through the BVH reader; the captions are
label_captions.captions_for(content, style), each over the whole clip; the labels are kept for the index.
"""

import functools
import pathlib
import re

from t2mjax.data import label_captions, records
from t2mjax.data.readers import bvh, checks, kimodo

CORPUS = "bandai-namco-2"
DATA_DIR, CFG_DIR = "data", "cfg"
_NAME = re.compile(r"^dataset-2_(?P<content>[a-z-]+)_(?P<style>[a-z]+)_(?P<take>\d+)$")
# The three actors partition the styles (the corpus README: its Hips OFFSET takes one value per group).
ACTOR_STYLES = (("active", "elderly", "exhausted"), ("masculine", "normal"), ("feminine", "youthful"))
ACTOR_OF_STYLE = {style: actor for actor, styles in enumerate(ACTOR_STYLES) for style in styles}
HIPS = "Hips"


def is_corpus_folder(folder):
    folder = pathlib.Path(folder)
    return (folder / CFG_DIR / label_captions.CONTENT_FILE).is_file() and (folder / DATA_DIR).is_dir()


def clip_files(bvh_path):
    """What a clip's hash covers: the BVH, its label JSON (when there) and the cfg label lists."""
    cfg = bvh_path.parent.parent / CFG_DIR
    extra = [bvh_path.with_suffix(".json"), cfg / label_captions.CONTENT_FILE, cfg / label_captions.STYLE_FILE]
    return (bvh_path,) + tuple(path for path in extra if path.is_file())


def clip_paths(folder):
    """The corpus' BVH files, sorted (hidden files skipped)."""
    return sorted(p for p in (pathlib.Path(folder) / DATA_DIR).glob("*.bvh") if not p.name.startswith("."))


@functools.lru_cache(maxsize=8)
def _vocabulary(cfg_dir):
    return label_captions.read_vocabulary(cfg_dir)


def hips_offset(parsed):
    """The Hips joint's OFFSET (file units) of a parsed BVH (t2mjax.files.bvh.ParsedBvh), or None when it has no Hips."""
    if HIPS not in parsed.names:
        return None
    return [float(value) for value in parsed.offsets[parsed.names.index(HIPS)]]


def read_labels(path):
    """{"corpus", "content", "style", "take", "actor"} of a corpus BVH file (raises ClipSkipped); read_clip adds
    "hips_offset" from the parsed file.

    The name gives content, style and take; the JSON beside it, when there, must agree with the name."""
    path = pathlib.Path(path)
    match = _NAME.match(path.stem)
    if match is None:
        raise records.ClipSkipped(records.BAD_META, f"{path.name}: a corpus clip is named "
                                                    f"dataset-2_{{content}}_{{style}}_{{take}}.bvh")
    try:
        vocabulary = _vocabulary(path.parent.parent / CFG_DIR)
    except ValueError as error:
        raise records.ClipSkipped(records.BAD_META, str(error)) from None
    content, style = match["content"], match["style"]
    for field, label, known in (("content", content, vocabulary.contents), ("style", style, vocabulary.styles)):
        if label not in known:
            raise records.ClipSkipped(records.BAD_META, f"{path.name}: {field} {label!r} is not in the corpus' "
                                                        f"{field} labels {list(known)}")
    annotation = path.with_suffix(".json")
    if annotation.is_file():
        indices = checks.load_json(annotation)
        if not isinstance(indices, dict) or [type(indices.get(k)) for k in ("content", "style")] != [int, int]:
            raise records.ClipSkipped(records.BAD_META, f"{annotation.name}: expected {{\"content\": int, "
                                                        f"\"style\": int}}, got {indices!r}")
        given = (vocabulary.contents[indices["content"]] if 0 <= indices["content"] < len(vocabulary.contents)
                 else None, vocabulary.styles[indices["style"]] if 0 <= indices["style"] < len(vocabulary.styles)
                 else None)
        if given != (content, style):
            raise records.ClipSkipped(records.BAD_META, f"{annotation.name}: labels {indices} mean {given}, the file "
                                                        f"name says {(content, style)}")
    return {"corpus": CORPUS, "content": content, "style": style, "take": int(match["take"]),
            "actor": ACTOR_OF_STYLE.get(style)}


def captions(labels, num_frames):
    """The label captions as segments over the whole clip."""
    return tuple(records.Segment(text, 0, num_frames)
                 for text in label_captions.captions_for(labels["content"], labels["style"]))


def read_clip(path):
    """The RawClip of a corpus BVH file, with its labels (raises ClipSkipped)."""
    path = pathlib.Path(path)
    labels = read_labels(path)
    parsed = checks.load_bvh(path)  # read once: the motion and the Hips OFFSET both come from it
    joints, rotations = bvh.motion_of(parsed, path)
    labels["hips_offset"] = hips_offset(parsed)
    return records.RawClip(records.SOMA369, kimodo.FPS, captions(labels, len(joints)), joints=joints,
                           rotations=rotations, labels=labels)

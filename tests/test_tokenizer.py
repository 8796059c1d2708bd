"""t2mjax.text.tokenizer against OpenAI CLIP's own tokenizer (clip/simple_tokenizer.py of clip-anytorch)."""

import gzip
import importlib.util
import json
import pathlib
import random

import numpy as np
import pytest

from t2mjax.text import tokenizer as tk

CLIP_DIR = pathlib.Path(importlib.util.find_spec("clip").submodule_search_locations[0])
REPO = pathlib.Path(__file__).resolve().parents[1]


def _load_by_path(name, path):
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def openai_tokenizer():
    # `import clip` needs torchvision etc.; the tokenizer file alone needs only ftfy and regex.
    return _load_by_path("openai_simple_tokenizer", CLIP_DIR / "simple_tokenizer.py").SimpleTokenizer()


def reference_tokenize(openai_tokenizer, captions, context_length=77):
    """clip.tokenize(captions, context_length, truncate=True), from its documented behaviour."""
    sot = openai_tokenizer.encoder["<|startoftext|>"]
    eot = openai_tokenizer.encoder["<|endoftext|>"]
    result = np.zeros((len(captions), context_length), dtype=np.int64)
    for row, caption in enumerate(captions):
        tokens = [sot] + openai_tokenizer.encode(caption) + [eot]
        if len(tokens) > context_length:
            tokens = tokens[:context_length]
            tokens[-1] = eot
        result[row, : len(tokens)] = tokens
    return result


HAND_WRITTEN = [
    "a person walks forward slowly",
    "A man jogs in a circle, then stops.",
    "someone walks 3 steps, turns 90 degrees and waves!!!",
    "the person's arms swing; he doesn't stop — he keeps going...",
    "IT'S A MAN WHO'LL JUMP, WE'VE SEEN, YOU'RE RIGHT, I'M SURE, HE'D GO",
    "“curly quotes” and ‘single’ ones, and the person’s walk",
    "naïve café résumé über straße ÅNGSTRÖM",
    "İstanbul ǅ ﬁ ﬂ Ⅻ ½ ² ³ ① ⑴",
    "日本語のテキスト、歩く人。",
    "中文：一个人向前走",
    "한국어 문장입니다",
    "مرحبا بالعالم",
    "नमस्ते दुनिया",
    "Привет, мир! ЁЖ",
    "emoji 😀👍🏽🧍‍♂️🏃‍♀️ and 🇫🇷 flags",
    "combining e\u0301 a\u0308 n\u0303",
    "zero\u200bwidth\u200djoiner\ufeffbom",
    "tabs\tand\nnewlines\r\nand\u00a0nbsp\u2003em\u3000ideographic",
    "control \x00 \x07 \x1b chars",
    "&amp; &lt;b&gt;bold&lt;/b&gt; &quot;q&quot; &#39;a&#39; &#x27;b&#x27; &nbsp;x",
    "double &amp;amp; &amp;lt;tag&amp;gt; triple &amp;amp;amp;",
    "broken &amp &lt &unknown; &#; &#xZZ;",
    "mojibake: Ã©tÃ© cafÃ© â€œquotedâ€\x9d",
    "",
    " ",
    "   \n\t  ",
    ".",
    "!!!???...,,,;;;:::",
    "0123456789 3.14159 -42 1e10 1,000,000 $5 €10 ¥3 50%",
    "a<|endoftext|>b",
    "!<|endoftext|>x <|startoftext|> <|ENDOFTEXT|>",
    "<|endoftext|><|endoftext|>",
    "url https://example.com/path?q=1&r=2#frag and mail a.b@c.de",
    "snake_case camelCase kebab-case PascalCase",
    "(parentheses) [brackets] {braces} <angles> /slashes\\ |pipes|",
    "'s 't 're 've 'm 'll 'd ' 'x''",
    "a" * 500,
    "supercalifragilisticexpialidocious" * 10,
    " ".join(["walk"] * 76),
    " ".join(["walk"] * 75),
    " ".join(["walk"] * 74),
    " ".join(f"step{i}" for i in range(200)),
    "a person " * 100,
    "x" * 2000,
]

WORDS = "a the person man woman walks runs jumps turns left right forward backward slowly circle waves arms".split()
PUNCTUATION = list(".,;:!?-—–'\"()[]{}<>/\\|@#$%^&*_+=~`…·•")
UNICODE = list("éüñçøåßæœłğışžЖжΩλπ中文日本語한국ابجअआ" "😀🏃🏽‍♂️🎉🇯🇵½²ⅫﬁＡＢＣ１２３\u0301\u200b\u00a0\u2003")
ENTITIES = ["&amp;", "&lt;", "&gt;", "&quot;", "&#39;", "&#x27;", "&nbsp;", "&amp;amp;", "&eacute;", "&#8212;"]
SPACES = [" ", "  ", "\t", "\n", " \u00a0 "]


def random_captions(count, seed=0):
    rng = random.Random(seed)
    captions = []
    for index in range(count):
        pieces = []
        length = rng.choice([0, 1, 2, 5, 10, 20, 40]) if index % 10 else rng.randint(60, 160)
        for _ in range(length):
            kind = rng.random()
            if kind < 0.45:
                word = rng.choice(WORDS)
                pieces.append(word.upper() if rng.random() < 0.1 else word.capitalize() if rng.random() < 0.1 else word)
            elif kind < 0.6:
                pieces.append("".join(rng.choices(PUNCTUATION, k=rng.randint(1, 3))))
            elif kind < 0.72:
                pieces.append(str(rng.randint(0, 10 ** rng.randint(1, 6))))
            elif kind < 0.87:
                pieces.append("".join(rng.choices(UNICODE, k=rng.randint(1, 4))))
            else:
                pieces.append(rng.choice(ENTITIES))
            pieces.append(rng.choice(SPACES) if rng.random() < 0.8 else "")
        captions.append("".join(pieces))
    return captions


CAPTIONS = HAND_WRITTEN + random_captions(220)


def test_matches_openai_clip_tokenize_on_many_captions(openai_tokenizer):
    assert len(CAPTIONS) >= 200
    expected = reference_tokenize(openai_tokenizer, CAPTIONS)
    got = tk.tokenize(CAPTIONS)
    assert got.dtype == np.int32 and got.shape == (len(CAPTIONS), 77)
    mismatched = [i for i in range(len(CAPTIONS)) if not np.array_equal(got[i], expected[i])]
    assert not mismatched, f"{len(mismatched)} captions differ, first: {CAPTIONS[mismatched[0]]!r}"
    # The set exercises truncation, padding and the in-text special tokens, not just the easy middle.
    lengths = np.array([len(openai_tokenizer.encode(c)) + 2 for c in CAPTIONS])
    assert (lengths > 77).sum() >= 20 and (lengths == 77).sum() >= 1 and (lengths == 2).sum() >= 3
    assert (got == tk.EOT_ID).sum(axis=1).max() > 1


def test_truncation_keeps_the_end_token_last():
    ids = tk.tokenize(["walk " * 200, "walk " * 75, "walk " * 74])
    assert ids[0, -1] == tk.EOT_ID and ids[0, 0] == tk.SOT_ID and (ids[0] != 0).all()
    assert ids[1, -1] == tk.EOT_ID and (ids[1, 1:76] == ids[0, 1:76]).all()  # 75 words fill 77 exactly
    assert ids[2, 75] == tk.EOT_ID and ids[2, 76] == 0


def test_shipped_vocabulary_is_openais(openai_tokenizer):
    with gzip.open(tk.VOCAB_FILE, "rt", encoding="utf-8") as handle:
        vocab = json.load(handle)
    assert vocab == openai_tokenizer.encoder
    with gzip.open(tk.MERGES_FILE, "rt", encoding="utf-8") as handle:
        merges = [tuple(line.split(" ")) for line in handle.read().split("\n")[1:] if line]
    assert dict(zip(merges, range(len(merges)))) == openai_tokenizer.bpe_ranks


def test_vocabulary_script_regenerates_the_shipped_files(tmp_path):
    script = _load_by_path("build_clip_vocab", REPO / "scripts" / "build_clip_vocab.py")
    script.write_assets(script.default_source(), tmp_path)
    for name in (tk.VOCAB_FILE.name, tk.MERGES_FILE.name):
        assert (tmp_path / name).read_bytes() == (tk.ASSETS / name).read_bytes(), name


def test_empty_caption_list_is_an_error():
    with pytest.raises(ValueError, match="captions: the list is empty"):
        tk.tokenize([])


@pytest.mark.parametrize("bad, where", [(["ok", 3], r"captions\[1\]: expected a str, got int"),
                                        ([None], r"captions\[0\]: expected a str, got NoneType"),
                                        ([b"bytes"], r"captions\[0\]: expected a str, got bytes")])
def test_non_string_items_are_an_error(bad, where):
    with pytest.raises(ValueError, match=where):
        tk.tokenize(bad)


def test_a_bare_string_or_non_iterable_is_an_error():
    with pytest.raises(ValueError, match="single str"):
        tk.tokenize("a person walks")
    with pytest.raises(ValueError, match="expected a list of strings, got int"):
        tk.tokenize(5)

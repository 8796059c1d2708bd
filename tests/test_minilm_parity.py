"""t2mjax.text.minilm on the real all-MiniLM-L6-v2 weights against transformers' BertModel + mean pooling + L2 norm
(tests/reference/minilm.py), on 50 captions: token ids equal, features within 1e-5."""

import numpy as np
import pytest

from convert import minilm as convert_minilm
from t2mjax.text import minilm
from t2mjax.text.captions import SentenceEncoder
from tests.reference import minilm as reference

pytestmark = pytest.mark.torch

ATOL = 1e-5
LONG = " ".join(["the person walks forward slowly, then turns left and jogs back to where they started"] * 20)

CAPTIONS = [
    # motion captions as users write them
    "a person walks forward", "A person walks forward and picks something up from the ground",
    "someone jogs quickly", "an old man shuffles forward", "a person runs in a circle", "walking backwards",
    "the figure strides confidently across the room", "a woman dances happily", "A PERSON JUMPS UP AND DOWN",
    "a tired person drags their feet", "someone sneaks forward on tiptoe", "a child skips along",
    "a soldier marches", "a person walks, stops, then walks again", "person turns around 180 degrees",
    "a man limps with an injured left leg", "a person crawls on the floor", "she waves with her right hand",
    "he kicks a ball", "a zombie staggers toward the camera",
    # unicode and accents
    "café au lait, naïve façade, über-cool jalapeño", "Ångström résumé coöperate", "ÉLAN VITAL À LA MODE",
    "一个人向前走", "人が前に歩く", "человек идёт вперёд", "شخص يمشي إلى الأمام",
    "사람이 앞으로 걷는다", "a person walks 🏃‍♂️ then rests 😴", "ǅemal ﬁnds ﬂowers",
    "crème brûlée\u00a0and\u2009thin spaces",
    "zero\u200bwidth joiner", "combining accents: e\u0301 a\u0300 o\u0308",
    # punctuation and odd spacing
    "walk!!!", "...", "a person -- walks; (slowly) [forward] {quietly}?", "don't stop: it's 3:45pm, y'know",
    "#hashtag @mention $100 50% & more", "  leading and trailing spaces  ", "tabs\tand\nnewlines\r\nhere",
    "a/b\\c|d~e`f^g", "'quoted' \"double\" «guillemets» „low“",
    # empty-ish
    "", " ", "\t\n", "\u3000", "?",
    # 300-token captions (truncated at 256 tokens as the reference truncates)
    LONG, LONG.upper(), "🏃 " * 300,
]


@pytest.fixture(scope="module")
def encoder():
    variables, cfg, meta = convert_minilm.load_encoder()
    return SentenceEncoder.from_component(variables, cfg, meta)


@pytest.fixture(scope="module")
def torch_reference(tmp_path_factory):
    directory = reference.extract(convert_minilm.locate().archive, str(tmp_path_factory.mktemp("all-MiniLM-L6-v2")))
    return reference.load_model(directory), reference.load_tokenizer(directory)


def test_fifty_captions_of_every_kind():
    assert len(CAPTIONS) == 50 and len(set(CAPTIONS)) == 50


@pytest.mark.slow
def test_token_ids_equal_transformers(encoder, torch_reference):
    _, tokenizer = torch_reference
    expected = reference.token_ids(tokenizer, CAPTIONS)
    for caption, ids in zip(CAPTIONS, expected):
        assert encoder.tokenizer.ids(caption) == ids, caption
    lengths = [len(ids) for ids in expected]
    assert max(lengths) == minilm.ALL_MINILM_L6_V2.max_seq_length  # the long captions were truncated
    assert min(lengths) == 2  # the empty-ish ones are [CLS] [SEP]
    assert sum(length == 256 for length in lengths) == 3


@pytest.mark.slow
def test_features_match_bert_mean_pooling(encoder, torch_reference):
    model, tokenizer = torch_reference
    expected = np.concatenate([reference.sentence_features(model, tokenizer, CAPTIONS[start:start + 10])
                               for start in range(0, len(CAPTIONS), 10)])
    cached = encoder.encode(CAPTIONS)  # fixed chunks of captions.CHUNK rows, each of one length bucket
    np.testing.assert_allclose(cached, expected, atol=ATOL, rtol=0)
    ids_BN, mask_BN = encoder.tokenizer.tokenize(CAPTIONS)  # one padded batch of all 50
    batched = np.asarray(minilm.encode_text(encoder.variables, encoder.cfg, ids_BN, mask_BN))
    np.testing.assert_allclose(batched, expected, atol=ATOL, rtol=0)
    np.testing.assert_allclose(np.linalg.norm(cached, axis=-1), 1.0, atol=1e-6)


@pytest.mark.slow
def test_features_do_not_depend_on_batch_mates(encoder):
    alone = SentenceEncoder(encoder.variables, encoder.cfg, encoder.tokenizer).encode([CAPTIONS[3]])
    together = SentenceEncoder(encoder.variables, encoder.cfg, encoder.tokenizer).encode(CAPTIONS[:10])
    np.testing.assert_array_equal(alone[0], together[3])

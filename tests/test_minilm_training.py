"""Training caption features of kind 'minilm' (train/controller_captions.py): from the installed package or a
minilm component, equal to the engine's encoder, cached in the run directory, recorded in the meta."""

import numpy as np
import pytest

from convert import minilm as convert_minilm
from t2mjax.text.captions import SentenceEncoder
from train import controller_captions

TEXTS = ["a person walks forward", "an old man shuffles forward", "someone jogs quickly"]


@pytest.fixture(scope="module")
def encoder():
    return SentenceEncoder.from_component(*convert_minilm.load_encoder())


@pytest.mark.slow
def test_features_from_the_installed_package_are_the_encoders(encoder, tmp_path, monkeypatch):
    table = controller_captions.build("minilm", TEXTS, 384, None, str(tmp_path))
    assert table.width == 384
    np.testing.assert_array_equal(table.batch(TEXTS), encoder.encode(TEXTS))
    assert table.meta(None) == {"kind": "minilm", "encoder": controller_captions.MINILM_PACKAGE}
    assert (tmp_path / controller_captions.CACHE).is_file()
    # a resumed run reads the cache and never builds an encoder
    monkeypatch.setattr(controller_captions, "encoder_for", lambda *args: pytest.fail("encoder rebuilt"))
    again = controller_captions.build("minilm", TEXTS, 384, None, str(tmp_path))
    np.testing.assert_array_equal(again.batch(TEXTS), table.batch(TEXTS))


@pytest.mark.slow
def test_features_from_a_minilm_component(encoder, tmp_path):
    component = convert_minilm.convert(str(tmp_path / "minilm"))
    table = controller_captions.build("minilm", TEXTS, 384, component.path)
    np.testing.assert_array_equal(table.batch(TEXTS), encoder.encode(TEXTS))
    assert table.meta(component.path)["encoder"] == component.path


def test_a_controller_of_another_width_is_refused():
    with pytest.raises(ValueError, match="caption_dim is 512, but the MiniLM encoder gives 384-wide features"):
        controller_captions.build("minilm", TEXTS, 512)

"""grain loaders: VQ windows, controller targets, GPT rows; seeded determinism, epochs, worker processes, and a
resumed iterator (JSON state or orbax checkpoint) that sees the batches an uninterrupted one sees."""

import json

import grain
import numpy as np
import orbax.checkpoint as ocp
import pytest

from t2mjax.data import build, loader, store, transforms
from train import data as train_data

LENGTHS = (70, 96, 130, 150, 81, 200, 64, 300, 99, 120)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """10 clips of random 369-d features (no encoding needed), one with two captions, all in train."""
    rng = np.random.default_rng(0)
    src = tmp_path_factory.mktemp("src") / "clips"
    src.mkdir()
    for index, frames in enumerate(LENGTHS):
        features = rng.normal(size=(frames, 369)).astype(np.float32)
        features[:, 0] += np.linspace(0, 3, frames)  # a root that moves
        np.save(src / f"clip{index}.npy", features)
        meta = {"texts": ["walk", "run"], "durations": [frames / 60, frames / 60]} if index == 3 else \
            {"text": f"caption {index}"}
        (src / f"clip{index}.json").write_text(json.dumps(meta))
    out = tmp_path_factory.mktemp("ds") / "ds"
    build.build_dataset([src], out, val_fraction=0.0, test_fraction=0.0)
    return store.MotionDataset(out)


def _take(iterator, count):
    return [next(iterator) for _ in range(count)]


def _assert_batches_equal(first, second):
    assert len(first) == len(second)
    for a, b in zip(first, second):
        assert sorted(a) == sorted(b)
        for key in a:
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)


def test_vq_batches_are_normalised_windows(dataset):
    stats = dataset.stats()
    batch = next(iter(loader.vq_loader(dataset, window=64, batch_size=6, seed=3)))
    assert batch["features"].shape == (6, 64, 310) and batch["features"].dtype == np.float32
    for row in range(6):
        clip = dataset.features(int(batch["clip"][row]))
        start = int(batch["start"][row])
        window = clip[start:start + 64][:, stats["ActiveDims"]]
        np.testing.assert_allclose(batch["features"][row], (window - stats["Mean"]) / stats["Std"], atol=1e-5, rtol=0)
        assert 0 <= start <= len(clip) - 64


def test_same_seed_same_batches_other_seed_other_batches(dataset):
    first = _take(iter(loader.vq_loader(dataset, window=32, batch_size=4, seed=7)), 5)
    again = _take(iter(loader.vq_loader(dataset, window=32, batch_size=4, seed=7)), 5)
    other = _take(iter(loader.vq_loader(dataset, window=32, batch_size=4, seed=8)), 5)
    _assert_batches_equal(first, again)
    assert any(not np.array_equal(a["start"], b["start"]) or not np.array_equal(a["clip"], b["clip"])
               for a, b in zip(first, other))


def test_every_epoch_sees_every_clip_once_in_a_new_order(dataset):
    pipeline = loader.make_loader(dataset, [transforms.RandomWindow(64)], batch_size=1, seed=0, num_epochs=2,
                                  min_frames=64)
    clips = [int(b["clip"][0]) for b in pipeline]
    count = len(dataset.positions("train", 64))
    assert len(clips) == 2 * count
    assert sorted(clips[:count]) == sorted(clips[count:]) == dataset.positions("train", 64)
    assert clips[:count] != clips[count:]


@pytest.mark.slow
def test_resume_from_json_state_equals_uninterrupted(dataset):
    pipeline = loader.vq_loader(dataset, window=48, batch_size=4, seed=11)
    uninterrupted = iter(pipeline)
    _take(uninterrupted, 3)
    state = json.loads(json.dumps(uninterrupted.get_state()))  # what a checkpoint stores
    expected = _take(uninterrupted, 4)
    resumed = iter(loader.vq_loader(dataset, window=48, batch_size=4, seed=11))
    resumed.set_state(state)
    _assert_batches_equal(_take(resumed, 4), expected)


@pytest.mark.slow  # worker processes
def test_worker_processes_give_the_same_batches_and_resume(dataset):
    serial = _take(iter(loader.controller_loader(dataset, window=60, batch_size=4, seed=5)), 6)
    pipeline = loader.controller_loader(dataset, window=60, batch_size=4, seed=5, worker_count=2)
    parallel = iter(pipeline)
    _assert_batches_equal(_take(parallel, 2), serial[:2])
    state = parallel.get_state()
    parallel.close()
    resumed = iter(loader.controller_loader(dataset, window=60, batch_size=4, seed=5, worker_count=2))
    resumed.set_state(state)
    _assert_batches_equal(_take(resumed, 4), serial[2:])
    resumed.close()


@pytest.mark.slow
def test_orbax_checkpoint_holds_the_loader_state(dataset, tmp_path):
    pipeline = loader.vq_loader(dataset, window=32, batch_size=3, seed=2)
    iterator = iter(pipeline)
    _take(iterator, 2)
    manager = ocp.CheckpointManager(tmp_path / "ckpt", item_names=("params", "loader"))
    params = {"w": np.arange(4.0, dtype=np.float32)}
    manager.save(2, args=ocp.args.Composite(params=ocp.args.StandardSave(params),
                                            loader=grain.checkpoint.CheckpointSave(iterator)))
    manager.wait_until_finished()
    expected = _take(iterator, 3)
    fresh = iter(loader.vq_loader(dataset, window=32, batch_size=3, seed=2))
    restored = manager.restore(2, args=ocp.args.Composite(params=ocp.args.StandardRestore(params),
                                                          loader=grain.checkpoint.CheckpointRestore(fresh)))
    np.testing.assert_array_equal(restored["params"]["w"], params["w"])
    _assert_batches_equal(_take(fresh, 3), expected)


def test_controller_targets_follow_the_trainers_conventions(dataset):
    batch = next(iter(loader.controller_loader(dataset, window=60, batch_size=5, seed=1)))
    assert batch["path"].shape == (5, 60, 2) and batch["facing"].shape == (5, 60)
    for row in range(5):
        clip = dataset.features(int(batch["clip"][row]))
        window = clip[int(batch["start"][row]):int(batch["start"][row]) + 60]
        path, facing = train_data.path_and_facing(window)
        np.testing.assert_allclose(batch["path"][row], path - path[:1], atol=1e-6, rtol=0)
        np.testing.assert_allclose(np.cos(batch["facing"][row]), np.cos(facing), atol=1e-5, rtol=0)
        assert np.abs(np.diff(batch["facing"][row])).max() < np.pi  # unwrapped


def test_window_caption_is_the_most_overlapping_segment():
    segments, captions = np.array([[0, 75], [75, 150]]), ("walk", "run")
    rng = np.random.default_rng(0)
    assert transforms.caption_for_window(segments, captions, 80, 60, rng) == "run"
    assert transforms.caption_for_window(segments, captions, 0, 70, rng) == "walk"
    assert transforms.caption_for_window(segments, captions, 40, 60, rng) == "walk"  # 35 frames against 25
    ties = {transforms.caption_for_window(segments, captions, 45, 60, rng) for _ in range(40)}
    assert ties == {"walk", "run"}


def test_gpt_rows_follow_t2m_gpt(dataset):
    rows = loader.token_rows(dataset, lambda features: np.arange(len(features) // 4) % 512)
    for position in dataset.positions("train"):
        assert len(rows[dataset.clips[position]["id"]]) == dataset.clips[position]["frames"] // 4
    batches = _take(iter(loader.gpt_loader(dataset, rows, batch_size=8, seed=0)), 6)
    lengths_seen = set()
    for batch in batches:
        assert batch["ids"].shape == (8, 51) and batch["ids"].dtype == np.int32
        for ids, length, has_end, clip, caption in zip(batch["ids"], batch["length"], batch["has_end"],
                                                       batch["clip"], batch["caption"]):
            entry = dataset.clips[int(clip)]
            tokens = rows[entry["id"]]
            assert caption in [c["text"] for c in entry["captions"]]
            assert 1 <= length <= 50 and np.all(ids[:length] < 512)
            if has_end:
                assert ids[length] == 512 and np.all(ids[length + 1:] == 513)
            else:  # a crop of a long row stops short of the clip's end
                assert length == 50 and len(tokens) > 50
            segment = next(c for c in entry["captions"] if c["text"] == caption)
            full = len(tokens[segment["start"] // 4:segment["end"] // 4])  # the segment's tokens
            assert length in (min(full, 50), min(full - 1, 50))  # at most one token dropped
            lengths_seen.add(int(length))
    assert 50 in lengths_seen  # the 300-frame clip (75 tokens) is cropped


def test_loader_errors(dataset):
    with pytest.raises(ValueError, match="no 'train' clips with at least 400 frames"):
        loader.vq_loader(dataset, window=400, batch_size=2)
    with pytest.raises(ValueError, match="batch_size"):
        loader.make_loader(dataset, [], batch_size=0, seed=0)
    with pytest.raises(ValueError, match="frames"):
        transforms.RandomWindow(0)
    with pytest.raises(KeyError, match="tokens_by_clip"):
        next(iter(loader.gpt_loader(dataset, {}, batch_size=2)))

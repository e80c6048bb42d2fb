import numpy as np
import pytest

from planning.rng import make_rng, sample_categorical, spawn, _next_u64_py


def _draws(rng, n=5):
    from planning.rawptr import address

    return [int(_next_u64_py(address(rng))) for _ in range(n)]


def test_same_seed_same_stream_and_different_seeds_differ():
    assert _draws(make_rng(7)) == _draws(make_rng(7))
    assert _draws(make_rng(7)) != _draws(make_rng(8))


def test_spawned_generators_are_independent_and_reproducible():
    a, b = make_rng(1), make_rng(1)
    ca1, ca2 = spawn(a), spawn(a)
    cb1 = spawn(b)
    assert _draws(ca1) == _draws(cb1)
    assert _draws(spawn(make_rng(1))) != _draws(ca2)


def test_negative_seed_is_rejected():
    with pytest.raises(ValueError, match="seed"):
        make_rng(-1)


def test_sample_categorical_follows_the_weights():
    w = np.array([0.0, 1.0, 3.0, 0.0, 6.0])
    idx = sample_categorical(w, 40_000, make_rng(3))
    assert idx.min() >= 0 and idx.max() < 5
    freq = np.bincount(idx, minlength=5) / idx.size
    assert freq[0] == 0 and freq[3] == 0
    np.testing.assert_allclose(freq, w / w.sum(), atol=0.01)


def test_sample_categorical_rejects_zero_weights():
    with pytest.raises(ValueError):
        sample_categorical(np.zeros(3), 2, make_rng(0))


def test_compiled_code_only_takes_real_generators():
    from planning.rng import state_address

    for bad in (np.zeros(4, dtype=np.int64), np.zeros(3, dtype=np.uint64), np.random.default_rng(0)):
        with pytest.raises(TypeError):
            state_address(bad)

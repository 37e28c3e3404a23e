"""Replay memory (compression, sharing, eviction, files) and each sampling strategy's distribution."""

import os

import numpy as np
import pytest

from policy_node.replay import (
    MAX_STATE_BYTES, NoReplay, PrioritizedReplay, ReplayFormatError, ReplayMemory, TailPrioritizedReplay,
    TailReplay, UniformReplay, make_sampler, power_rank_probabilities,
)
from policy_node.state import Observation, StateFormatError, decode_state, encode_state


def tabletop(seed: int, size: int = 224, objects: int = 8, mask: bool = False, color_noise: float = 1.0,
             depth_noise: float = 1e-4) -> Observation:
    """A heightmap like the sim's: shaded table, 8 coloured, shaded boxes and cylinders, a few NaN holes,
    plus pixel noise (more than a rendered scene has)."""
    rng = np.random.default_rng(seed)
    rr, cc = np.mgrid[0:size, 0:size]
    shade = (0.9 + 0.1 * np.sin(rr / 37.0) * np.cos(cc / 53.0))[..., None]
    color = np.clip(np.array([150, 140, 125]) * shade + rng.normal(0, color_noise, (size, size, 3)), 0, 255)
    depth = np.abs(rng.normal(0, depth_noise, (size, size))).astype(np.float32)
    target = np.zeros((size, size), bool)
    for k in range(objects):
        r, c = rng.integers(20, size - 20, 2)
        half = rng.integers(5, 15)
        height = rng.uniform(0.02, 0.06)
        if k % 2:
            inside = (rr - r) ** 2 + (cc - c) ** 2 < half ** 2
        else:
            inside = (abs(rr - r) < half) & (abs(cc - c) < rng.integers(5, 15))
        tone = rng.integers(30, 255, 3) * (0.8 + 0.2 * (rr - r + half) / (2 * half + 1))[..., None]
        color[inside] = tone[inside]
        depth[inside] = height + 1e-3 * (cc[inside] - c) / half
        target |= inside if k == 0 else False
    depth[rng.random((size, size)) < 0.005] = np.nan
    return Observation(color.astype(np.uint8), depth, target if mask else None, stamp_ns=seed)


# -- compression ------------------------------------------------------------------------------------


def test_state_round_trip_is_lossless_up_to_a_tenth_of_a_millimetre():
    obs = tabletop(1, mask=True)
    assert encode_state(obs).color[:4] == b"\x89PNG"
    back = decode_state(encode_state(obs))
    np.testing.assert_array_equal(back.color, obs.color)
    np.testing.assert_array_equal(np.isnan(back.depth), np.isnan(obs.depth))
    finite = np.isfinite(obs.depth)
    assert np.max(np.abs(back.depth[finite] - obs.depth[finite])) <= 0.5e-4 + 1e-7
    np.testing.assert_array_equal(back.mask, obs.mask)
    assert back.stamp_ns == 1


def test_a_realistic_experience_stays_under_100_kb():
    memory = ReplayMemory()
    states = [tabletop(seed) for seed in range(6)]
    for s, s_next in zip(states[:-1], states[1:]):
        memory.add(s, 0, 3, 10, 20, 1.0, 1.2, next_state=s_next, next_value=0.4, future=True)
    assert memory.bytes_per_experience() <= MAX_STATE_BYTES
    assert len(memory._states) == len(states)  # s' of one experience is s of the next: stored once


def test_a_very_noisy_state_falls_back_to_jpeg_colour_within_budget():
    obs = tabletop(3, color_noise=6.0, depth_noise=3e-4)
    enc = encode_state(obs)
    assert enc.nbytes <= MAX_STATE_BYTES and enc.color[:2] == b"\xff\xd8"  # JPEG
    back = decode_state(enc)
    assert np.mean(np.abs(back.color.astype(float) - obs.color)) < 6.0  # within the pixel noise
    np.testing.assert_array_equal(np.isnan(back.depth), np.isnan(obs.depth))


def test_corrupt_state_bytes_raise():
    enc = encode_state(tabletop(2))
    with pytest.raises(StateFormatError):
        decode_state(type(enc)(enc.color[:100], enc.depth))
    with pytest.raises(StateFormatError):
        decode_state(type(enc)(enc.depth, enc.color))  # swapped: wrong dtype / channels
    with pytest.raises(StateFormatError):
        Observation(np.zeros((4, 4, 3), np.uint8), np.zeros((4, 5), np.float32))


# -- memory -----------------------------------------------------------------------------------------


def small_state(value: float, size: int = 16) -> Observation:
    color = np.full((size, size, 3), int(value * 10) % 256, np.uint8)
    return Observation(color, np.full((size, size), value / 100, np.float32))


def fill(memory: ReplayMemory, n: int, start: int = 0) -> None:
    prev = small_state(start)
    for k in range(start, start + n):
        nxt = small_state(k + 1)
        memory.add(prev, k % 2, k % 16, k % 16, (2 * k) % 16, reward=float(k), label=float(k) + 0.5,
                   next_state=nxt, next_value=0.5, future=True, predicted=0.0, step=k)
        prev = nxt


def test_get_returns_what_was_added():
    memory = ReplayMemory(100)
    fill(memory, 5)
    (sample,) = memory.get([3])
    assert (sample.primitive, sample.rotation, sample.row, sample.col) == (1, 3, 3, 6)
    assert sample.reward == 3.0 and sample.label == 3.5 and sample.future
    assert sample.state.depth[0, 0] == pytest.approx(0.03, abs=1e-4)
    assert sample.next_state.depth[0, 0] == pytest.approx(0.04, abs=1e-4)
    with pytest.raises(IndexError):
        memory.get([5])


def test_capacity_evicts_the_oldest_and_frees_its_states():
    memory = ReplayMemory(capacity=4)
    fill(memory, 10)
    assert len(memory) == 4 and memory.total_added == 10
    assert memory.column("reward").tolist() == [6.0, 7.0, 8.0, 9.0]
    assert len(memory._states) == 5  # s6..s10, shared along the chain


def test_update_refreshes_predictions_and_counts_replays():
    memory = ReplayMemory(10)
    fill(memory, 3)
    memory.update([0, 2], predicted=[0.5, 2.0])
    assert memory.surprise().tolist() == pytest.approx([0.0, 1.5, 0.5])
    assert memory.column("replays").tolist() == [1, 0, 1]


def test_save_and_load_round_trip(tmp_path):
    memory = ReplayMemory(capacity=6)
    fill(memory, 9)
    memory.update([1], predicted=[3.0])
    path = tmp_path / "replay.npz"
    memory.save(path)
    assert sorted(os.listdir(tmp_path)) == ["replay.npz"]  # no temporary left behind
    back = ReplayMemory.load(path)
    assert len(back) == 6 and back.capacity == 6 and back.total_added == 9
    for name in ("reward", "label", "predicted", "rotation", "row", "col", "future", "replays"):
        np.testing.assert_array_equal(back.column(name), memory.column(name))
    np.testing.assert_array_equal(back.get([5])[0].state.color, memory.get([5])[0].state.color)
    # loading into a smaller capacity keeps the newest experiences
    smaller = ReplayMemory.load(path, capacity=2)
    assert smaller.column("reward").tolist() == [7.0, 8.0] and len(smaller._states) == 3
    fill(back, 2, start=20)  # and a loaded memory keeps working
    assert len(back) == 6 and back.column("reward").tolist()[-1] == 21.0


def test_loading_bad_files_raises_a_clear_error(tmp_path):
    memory = ReplayMemory(10)
    fill(memory, 3)
    good = tmp_path / "good.npz"
    memory.save(good)
    data = good.read_bytes()

    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(data[: len(data) // 2])
    with pytest.raises(ReplayFormatError, match="not a readable replay file"):
        ReplayMemory.load(truncated)

    with pytest.raises(ReplayFormatError, match="no such"):
        ReplayMemory.load(tmp_path / "missing.npz")

    foreign = tmp_path / "foreign.npz"
    np.savez(foreign, weights=np.zeros(3))
    with pytest.raises(ReplayFormatError, match="missing arrays"):
        ReplayMemory.load(foreign)

    # an object array needs pickle: refused, never executed
    arrays = memory.state_dict()
    arrays["reward"] = np.array([object()] * 3, dtype=object)
    pickled = tmp_path / "pickled.npz"
    np.savez(pickled, **arrays)
    with pytest.raises(ReplayFormatError):
        ReplayMemory.load(pickled)

    arrays = memory.state_dict()
    arrays["state_ref"] = arrays["state_ref"] + 100
    dangling = tmp_path / "dangling.npz"
    np.savez(dangling, **arrays)
    with pytest.raises(ReplayFormatError, match="not stored"):
        ReplayMemory.load(dangling)

    arrays = memory.state_dict()
    arrays["meta"] = np.array('{"format": "someone.else/3"}')
    other = tmp_path / "other.npz"
    np.savez(other, **arrays)
    with pytest.raises(ReplayFormatError, match="format"):
        ReplayMemory.load(other)


# -- sampling strategies -----------------------------------------------------------------------------


def memory_with_surprise(surprise) -> ReplayMemory:
    memory = ReplayMemory(1000)
    fill(memory, len(surprise))
    memory.update(np.arange(len(surprise)), predicted=memory.column("label") + np.asarray(surprise))
    return memory


def draw_frequencies(sampler, memory, draws=20_000, seed=0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    counts = np.zeros(len(memory))
    for _ in range(draws):
        counts[sampler.sample(memory, 1, rng)] += 1
    return counts / draws


def test_none_never_replays():
    memory = memory_with_surprise(np.ones(10))
    sampler = make_sampler("none")
    assert isinstance(sampler, NoReplay)
    assert sampler.sample(memory, 8, np.random.default_rng(0)).size == 0
    assert not sampler.probabilities(memory).any()


def test_uniform_covers_everything_equally():
    memory = memory_with_surprise(np.linspace(0, 1, 20))
    sampler = make_sampler("uniform")
    assert isinstance(sampler, UniformReplay)
    np.testing.assert_allclose(sampler.probabilities(memory), 1 / 20)
    freq = draw_frequencies(sampler, memory)
    assert np.all(freq > 0) and np.max(np.abs(freq - 0.05)) < 0.01
    batch = sampler.sample(memory, 8, np.random.default_rng(1))
    assert len(batch) == 8 and len(set(batch.tolist())) == 8  # distinct
    assert sorted(sampler.sample(memory, 50, np.random.default_rng(1)).tolist()) == list(range(20))


def test_tail_only_samples_the_last_tail_length():
    memory = memory_with_surprise(np.zeros(30))
    sampler = make_sampler("tail", tail_length=8)
    assert isinstance(sampler, TailReplay)
    p = sampler.probabilities(memory)
    assert not p[:22].any() and np.allclose(p[22:], 1 / 8)
    rng = np.random.default_rng(2)
    seen = set()
    for _ in range(200):
        batch = sampler.sample(memory, 4, rng)
        assert len(batch) == 4 and all(i >= 22 for i in batch)
        seen.update(batch.tolist())
    assert seen == set(range(22, 30))
    short = memory_with_surprise(np.zeros(5))  # fewer experiences than the tail: all of them
    assert np.allclose(sampler.probabilities(short), 0.2)


def test_power_rank_probabilities_match_power_law_draws():
    p = power_rank_probabilities(10, 2.0)
    assert p.sum() == pytest.approx(1.0) and np.all(np.diff(p) > 0)
    np.testing.assert_allclose(p, (2 * np.arange(10) + 1) / 100)  # a = 2: linear in rank
    rng = np.random.default_rng(3)
    ranks = np.floor(rng.power(2.0, 200_000) * 10).astype(int)  # VPG's np.random.power(2) draw
    np.testing.assert_allclose(np.bincount(ranks, minlength=10) / 200_000, p, atol=0.005)
    assert power_rank_probabilities(1, 2.0).tolist() == [1.0]
    np.testing.assert_allclose(power_rank_probabilities(5, 1.0), 0.2)


def test_prioritized_prefers_high_surprise():
    surprise = np.array([0.9, 0.1, 0.5, 0.0, 0.7, 0.3, 1.2, 0.2])
    memory = memory_with_surprise(surprise)
    sampler = make_sampler("prioritized", priority_exponent=2.0)
    assert isinstance(sampler, PrioritizedReplay)
    p = sampler.probabilities(memory)
    assert p.sum() == pytest.approx(1.0)
    order = np.argsort(surprise)
    assert np.all(np.diff(p[order]) > 0), "probability strictly increases with surprise"
    np.testing.assert_allclose(p[order], power_rank_probabilities(8, 2.0))
    assert p.argmax() == 6 and p.argmin() == 3
    np.testing.assert_allclose(draw_frequencies(sampler, memory), p, atol=0.012)
    with pytest.raises(ValueError):
        PrioritizedReplay(0.5)


def test_a_non_default_priority_exponent_sets_the_rank_probabilities():
    # a = 3 over n = 4 ranks: P(k) = ((k + 1) / 4)^3 - (k / 4)^3 = (1, 7, 19, 37) / 64; the default a = 2 would
    # give (1, 3, 5, 7) / 16, and a = 1 the uniform 1/4
    assert power_rank_probabilities(4, 3.0).tolist() == pytest.approx([1 / 64, 7 / 64, 19 / 64, 37 / 64])
    memory = memory_with_surprise([0.3, 0.0, 0.9, 0.5])  # ranks 1, 0, 3, 2
    by_rank = np.array([7, 1, 37, 19]) / 64
    sampler = make_sampler("prioritized", priority_exponent=3.0)
    assert isinstance(sampler, PrioritizedReplay) and sampler.exponent == 3.0
    np.testing.assert_allclose(sampler.probabilities(memory), by_rank, rtol=1e-12)
    # the draws too, not only p: 4000 draws have a standard error below 0.008, a = 2 would be off by up to 0.14
    np.testing.assert_allclose(draw_frequencies(sampler, memory, draws=4000), by_rank, atol=0.03)
    np.testing.assert_allclose(make_sampler("prioritized", priority_exponent=1.0).probabilities(memory), 0.25)
    # tail_prioritized hands the exponent to its prioritized half: tail of 1 (the last experience) half the time
    mixed = make_sampler("tail_prioritized", tail_length=1, tail_fraction=0.5, priority_exponent=3.0)
    assert mixed.prioritized.exponent == 3.0
    expected = 0.5 * by_rank + 0.5 * np.array([0.0, 0.0, 0.0, 1.0])
    np.testing.assert_allclose(mixed.probabilities(memory), expected, rtol=1e-12)
    np.testing.assert_allclose(draw_frequencies(mixed, memory, draws=4000), expected, atol=0.03)


def test_tail_prioritized_mixes_by_tail_fraction():
    surprise = np.r_[np.linspace(1.0, 2.0, 16), np.zeros(4)]  # the tail (last 4) is unsurprising
    memory = memory_with_surprise(surprise)
    sampler = make_sampler("tail_prioritized", tail_length=4, tail_fraction=0.25)
    assert isinstance(sampler, TailPrioritizedReplay)
    p = sampler.probabilities(memory)
    prio = PrioritizedReplay(2.0).probabilities(memory)
    np.testing.assert_allclose(p, 0.25 * TailReplay(4).probabilities(memory) + 0.75 * prio)
    freq = draw_frequencies(sampler, memory)
    np.testing.assert_allclose(freq, p, atol=0.012)
    assert freq[16:].sum() == pytest.approx(0.25 + 0.75 * prio[16:].sum(), abs=0.015)
    batch = sampler.sample(memory, 10, np.random.default_rng(5))
    assert len(batch) == 10 and len(set(batch.tolist())) == 10
    assert np.allclose(make_sampler("tail_prioritized", tail_length=4, tail_fraction=1.0).probabilities(memory)[16:], 0.25)
    with pytest.raises(ValueError):
        make_sampler("tail_prioritized", tail_fraction=1.5)


def test_unknown_strategy_and_empty_memory():
    with pytest.raises(ValueError, match="unknown replay strategy"):
        make_sampler("recent")
    empty = ReplayMemory(5)
    for name in ("none", "uniform", "prioritized", "tail", "tail_prioritized"):
        assert make_sampler(name).sample(empty, 4, np.random.default_rng(0)).size == 0


def test_decoded_states_are_cached_exactly_and_next_states_only_on_request():
    from policy_node.replay import ReplayMemory
    from policy_node.state import decode_state, encode_state

    rng = np.random.default_rng(0)
    states = [Observation(rng.integers(0, 255, (32, 32, 3), dtype=np.uint8),
                          rng.uniform(0, 0.05, (32, 32)).astype(np.float32)) for _ in range(4)]
    memory = ReplayMemory(capacity=3)
    memory.decode_cache_states = 2
    for k in range(3):
        memory.add(states[k], 0, 0, 1, 1, 0.0, 0.0, next_state=states[k + 1])
    first = memory.get([0])[0]
    again = memory.get([0, 1], next_states=False)
    assert again[0].state is first.state  # served from the cache
    assert again[0].next_state is None and again[1].next_state is None and first.next_state is not None
    fresh = decode_state(encode_state(states[0]))
    assert np.array_equal(first.state.color, fresh.color) and np.array_equal(first.state.depth, fresh.depth)
    memory.add(states[3], 0, 0, 1, 1, 0.0, 0.0)  # evicts experience 0 and its state
    assert len(memory._decoded) <= 2
    assert all(state_id in memory._states for state_id in memory._decoded)

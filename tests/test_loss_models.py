"""Issue #3/#4: loss decisions are pure functions of (seed, channel, tick)."""

from __future__ import annotations

import numpy as np

from cloudwing.netem.loss_models import CHANNELS, Bernoulli, GilbertElliott, uniform


def test_uniform_is_pure_and_channels_are_independent():
    a = [uniform(7, CHANNELS["sensor"], t) for t in range(1000)]
    b = [uniform(7, CHANNELS["sensor"], t) for t in reversed(range(1000))][::-1]
    c = [uniform(7, CHANNELS["control"], t) for t in range(1000)]
    assert a == b
    assert abs(np.corrcoef(a, c)[0, 1]) < 0.1
    assert 0.0 <= min(a) and max(a) < 1.0


def test_bernoulli_decision_does_not_depend_on_call_order():
    m = Bernoulli(0.3, seed=5, channel=1)
    fwd = [m.lost(t) for t in range(500)]
    rev = [m.lost(t) for t in reversed(range(500))][::-1]
    assert fwd == rev
    assert 0.25 < np.mean(fwd) < 0.35


def test_gilbert_elliott_is_reproducible_and_order_independent():
    a = GilbertElliott(0.05, 0.3, 1.0, 0.0, seed=2, channel=2)
    b = GilbertElliott(0.05, 0.3, 1.0, 0.0, seed=2, channel=2)
    seq_a = [a.lost(t) for t in range(3000)]
    seq_b = [b.lost(t) for t in range(3000, -1, -1)][::-1][:3000]
    assert seq_a == seq_b


def test_vectorised_draws_equal_the_scalar_ones_bit_for_bit():
    from cloudwing.netem.loss_models import S_STATE, uniform_block

    rng = np.random.default_rng(0)
    for _ in range(5):
        seed = int(rng.integers(0, 2**63)) * 2 + 1
        ch, stream, start = int(rng.integers(1, 4)), int(rng.integers(0, 7)), int(
            rng.integers(0, 10**6))
        block = uniform_block(seed, ch, start, 3000, stream)
        scalar = [uniform(seed, ch, start + t, stream) for t in range(3000)]
        assert block.tolist() == scalar
    assert uniform_block(1, 2, 0, 10, S_STATE).tolist() == [uniform(1, 2, t, S_STATE)
                                                             for t in range(10)]

"""Issue #4: the netem models against their closed forms (paper-notes §9), and the relay core."""

from __future__ import annotations

import numpy as np
import pytest

from cloudwing.common.metrics import run_lengths
from cloudwing.common.packets import Codec, RelayNotice, SensorPacket
from cloudwing.netem.loss_models import Bernoulli, GilbertElliott
from cloudwing.netem.profile import ChannelFates, ChannelSpec, LossSpec, Profile, load_profile
from cloudwing.netem.relay_core import RelayCore

CODEC = Codec(0, None)
encode, decode = CODEC.encode, CODEC.decode

N = 200_000     # >= 20 000 ticks; enough that 5 % is several standard errors wide


def losses(model, n=N) -> np.ndarray:
    return np.array([model.lost(t) for t in range(n)])


@pytest.mark.parametrize("p", [0.1, 0.3, 0.65])
def test_bernoulli_rate_and_mean_burst(p):
    m = Bernoulli(p, seed=11, channel=1)
    lost = losses(m)
    assert lost.mean() == pytest.approx(m.expected_loss_rate(), rel=0.05)
    assert np.mean(run_lengths(lost)) == pytest.approx(m.expected_mean_burst(), rel=0.05)


@pytest.mark.parametrize("p,r", [(0.05, 0.2), (0.1, 0.3), (0.3, 0.7)])
def test_gilbert_elliott_rate_and_mean_burst(p, r):
    m = GilbertElliott(p, r, 1.0, 0.0, seed=12, channel=2)
    lost = losses(m)
    assert lost.mean() == pytest.approx(p / (p + r), rel=0.05)
    assert np.mean(run_lengths(lost)) == pytest.approx(1.0 / r, rel=0.05)


def test_gilbert_elliott_with_partial_loss_matches_the_steady_state_formula():
    m = GilbertElliott(0.1, 0.4, 0.8, 0.05, seed=13, channel=1)
    expected = 0.1 / 0.5 * 0.8 + 0.4 / 0.5 * 0.05
    assert m.expected_loss_rate() == pytest.approx(expected)
    assert losses(m).mean() == pytest.approx(expected, rel=0.05)


def test_duplicate_corrupt_and_delay_rates():
    spec = ChannelSpec(delay_ms=10.0, jitter_ms=5.0, duplicate=0.1, corrupt=0.05)
    f = ChannelFates(spec, seed=1, channel="sensor")
    fates = [f.decide(t) for t in range(50_000)]
    assert np.mean([x.corrupt for x in fates]) == pytest.approx(0.05, rel=0.1)
    ok = [x for x in fates if not x.corrupt]
    assert np.mean([x.duplicate for x in ok]) == pytest.approx(0.1, rel=0.1)
    d = np.array([x.delay_s for x in ok])
    assert d.min() >= 0.005 - 1e-12 and d.max() <= 0.015 + 1e-12
    assert d.mean() == pytest.approx(0.010, rel=0.02)


def _sensor(tick: int) -> bytes:
    return encode(SensorPacket("uav1", tick, tick * 20_000_000, (0.0,) * 11))


def test_relay_core_lockstep_makes_every_loss_explicit():
    prof = Profile(sensor=ChannelSpec(loss=LossSpec(model="bernoulli", p=0.5)))
    core = RelayCore(prof, seed=3, Ts_s=0.02, lockstep=True, uav_id="uav1", codec=CODEC)
    fates = ChannelFates(prof.sensor, 3, "sensor")
    for t in range(200):
        emits, _ = core.process("sensor", _sensor(t), 0)
        assert len(emits) == 1
        msg = decode(emits[0].data)
        if fates.decide(t).lost:
            assert isinstance(msg, RelayNotice) and msg.reason == "dropped" and msg.tick == t
        else:
            assert isinstance(msg, SensorPacket) and msg.tick == t


def test_relay_core_lockstep_releases_a_delayed_packet_at_its_tick():
    prof = Profile(sensor=ChannelSpec(delay_ms=45.0))             # two ticks late
    core = RelayCore(prof, seed=0, Ts_s=0.02, lockstep=True, uav_id="uav1", codec=CODEC)
    out = [[decode(e.data) for e in core.process("sensor", _sensor(t), 0)[0]]
           for t in range(4)]
    assert [type(m).__name__ for m in out[0]] == ["RelayNotice"]
    assert [(type(m).__name__, m.tick) for m in out[2]] == [("SensorPacket", 0),
                                                           ("RelayNotice", 2)]


def test_relay_core_corruption_fails_the_crc():
    prof = Profile(sensor=ChannelSpec(corrupt=1.0))
    core = RelayCore(prof, seed=0, Ts_s=0.02, lockstep=False, uav_id="uav1", codec=CODEC)
    emits, decisions = core.process("sensor", _sensor(1), 0)
    assert decisions[0].outcome == "corrupted"
    with pytest.raises(ValueError, match="bad_crc"):
        decode(emits[0].data)


def test_packaged_profiles_load():
    for name in ("lossless", "bernoulli30", "ge_bursty", "wifi_jitter", "late_control"):
        p = load_profile(name)
        assert p.ack.loss.model == "none", "ACKs are lossless in every packaged profile"


def test_relay_core_lockstep_holds_a_bounded_number_of_bytes():
    """The relay reads only a header, so a held packet can carry any body up to the
    packet limit: a stranger's large junk bodies (insecure relay, one tick, a delay
    profile) fill the held store only up to MAX_HELD_BYTES; the rest is held_full."""
    import zlib

    import msgpack

    from cloudwing.common.packets import K_SENSOR, SCHEMA_VERSION
    from cloudwing.netem.relay_core import MAX_HELD_BYTES

    head = bytes((SCHEMA_VERSION, 0)) + msgpack.packb(
        [K_SENSOR, "uav1", 0, 5, 100_000_000, b"x" * 60_000], use_bin_type=True)
    junk = head + zlib.crc32(head).to_bytes(4, "big")
    prof = Profile(sensor=ChannelSpec(delay_ms=1000.0))          # held 50 ticks
    core = RelayCore(prof, seed=0, Ts_s=0.02, lockstep=True, uav_id="uav1", codec=CODEC)
    for _ in range(300):
        core.process("sensor", junk, 0)
    c = core.counts["sensor"]
    held = sum(map(len, core.held["sensor"].values()))
    assert c["delayed"] == held and held * len(junk) == core.held_bytes["sensor"]
    assert core.held_bytes["sensor"] <= MAX_HELD_BYTES < (held + 1) * len(junk)
    assert c["held_full"] == 300 - held > 0
    core.process("sensor", _sensor(60), 0)                       # releases them all
    assert core.held_bytes["sensor"] == len(_sensor(60)) and held > 0

"""Writes what the three nodes would record, from inside the in-process loop.

The packets are encoded exactly as the nodes send them, and the relay's channels are
written from the link's fate of each packet, so a lockstep recording and an in-process
one hold the same bytes (with the same codec: ``cloudwing sim --mcap`` records unsigned
packets of flight 0, since nothing crosses a network in process).
"""

from __future__ import annotations

from cloudwing.cloud_node import telemetry as cloud_telemetry
from cloudwing.cloud_node.cloud import BcTick, CloudTick
from cloudwing.common.channels import RELAY_IN, RELAY_OUT
from cloudwing.common.packets import AckPacket, Codec, ControlPacket, SensorPacket
from cloudwing.common.recorder import Recorder
from cloudwing.common.scenario import ViewSettings
from cloudwing.common.signals import DECISIONS, pack_decisions
from cloudwing.deploy.inprocess.link import MemoryLink
from cloudwing.netem.relay_core import Decision
from cloudwing.uav_node import telemetry as uav_telemetry
from cloudwing.uav_node.frontend import UavFrontEnd

RX_TOPIC = {"sensor": "/cloud/rx/sensors", "control": "/uav/rx/control",
            "ack": "/cloud/rx/ack"}


class RecorderTap:
    def __init__(self, rec: Recorder, link: MemoryLink, Ts: float, codec: Codec,
                 view: ViewSettings | None = None) -> None:
        self.rec, self.link, self.Ts, self.encode = rec, link, Ts, codec.encode
        self.view = view
        if view is not None:
            uav_telemetry.declare_view(rec, view)
        self.Ts_ns = int(round(Ts * 1e9))
        self._sent: dict[str, int] = {}

    def relay(self, channel: str, k: int, raw: bytes) -> None:
        """Relay in/out and decision, from the link's last fate for this channel."""
        t = k * self.Ts_ns
        counts = self.link.counts[channel]
        total = sum(counts.values())
        before = self._sent.get(channel, 0)
        self._sent[channel] = total
        fate = self.link.last_fate[channel]
        msgs = [(RELAY_IN[channel], t, raw)]
        if total > before and not fate.lost and not fate.corrupt and fate.delay_s == 0.0:
            msgs += [(RELAY_OUT[channel], t, raw), (RX_TOPIC[channel], t, raw)] * \
                (2 if fate.duplicate else 1)
        decision = Decision(channel, k, self.link.last_outcome[channel], fate.delay_s)
        self.rec.write_all(msgs, ((DECISIONS, t, pack_decisions([decision]), 1),))

    def sensor(self, pkt: SensorPacket) -> None:
        raw = self.encode(pkt)
        self.rec.write("/uav/tx/sensors", pkt.tick * self.Ts_ns, raw)
        self.relay("sensor", pkt.tick, raw)

    def control(self, ct: CloudTick, pkt: ControlPacket, controller: str,
                solve_us: float) -> None:
        raw = self.encode(pkt)
        cloud_telemetry.hold_control(self.rec, pkt.t_ns, ct, controller, solve_us, raw)
        self.rec.hand()
        self.relay("control", pkt.tick, raw)

    def ack(self, uav: UavFrontEnd, pkt: AckPacket, h_ref: float, on_time: bool) -> None:
        raw = self.encode(pkt)
        k = pkt.tick
        uav_telemetry.hold_tick(self.rec, k * self.Ts_ns, k, self.Ts, uav, raw,
                                pkt.acked_tick, h_ref, on_time, float("nan"), self.view)
        self.rec.hand()
        self.relay("ack", k, raw)

    def bc(self, bt: BcTick) -> None:
        cloud_telemetry.hold_bc(self.rec, bt.tick * self.Ts_ns, bt)
        self.rec.hand()

"""Every MCAP channel cloudwing records, with its JSON Schema: the one place they are defined.

``docs/channels.md`` is generated from this module (``python -m cloudwing.common.channels``) and a
test keeps it in step.  Raw channels carry packets exactly as bytes on the wire
(message encoding ``msgpack``, CRC32 appended, see ``common/packets.py``); their
``zenoh_key`` metadata says which key they travelled on (``<uav>`` = the UAV id).
"""

from __future__ import annotations

import sys
from typing import Any

# topic -> (recorded by, zenoh key pattern, what it carries)
RAW: dict[str, tuple[str, str, str]] = {
    "/uav/tx/sensors": ("uav", "cloudwing/<uav>/uav/tx/sensors",
                        "sensor packets y(k) as the UAV sent them"),
    "/uav/tx/ack": ("uav", "cloudwing/<uav>/uav/tx/ack", "ACKs as the UAV sent them"),
    "/uav/rx/control": ("uav", "cloudwing/<uav>/uav/rx/control",
                        "everything the UAV received on its control key (packets, "
                        "lockstep notices, corrupted or foreign bytes)"),
    "/cloud/rx/sensors": ("cloud", "cloudwing/<uav>/cloud/rx/sensors",
                          "everything the Cloud received on its sensor key"),
    "/cloud/rx/ack": ("cloud", "cloudwing/<uav>/cloud/rx/ack",
                      "everything the Cloud received on its ACK key"),
    "/cloud/tx/control": ("cloud", "cloudwing/<uav>/cloud/tx/control",
                          "control packets P(k) (whole sequences) as the Cloud sent them"),
    **{f"/relay/in/{c}": ("relay", f"cloudwing/<uav>/{src}", f"{c} bytes the relay took in")
       for c, src in (("sensor", "uav/tx/sensors"), ("control", "cloud/tx/control"),
                      ("ack", "uav/tx/ack"))},
    **{f"/relay/out/{c}": ("relay", f"cloudwing/<uav>/{dst}",
                           f"{c} bytes the relay put out (copies, notices, corrupted bytes)")
       for c, dst in (("sensor", "cloud/rx/sensors"), ("control", "uav/rx/control"),
                      ("ack", "cloud/rx/ack"))},
}
# the relay's topics of a channel, by the channel's name (sensor, control, ack)
RELAY_IN = {c: f"/relay/in/{c}" for c in ("sensor", "control", "ack")}
RELAY_OUT = {c: f"/relay/out/{c}" for c in ("sensor", "control", "ack")}


# Every schema keeps to what Foxglove's JSON Schema reader understands (parseJsonSchema of
# Foxglove Studio and its fork Lichtblick): one type per field, no null, and arrays of
# scalars or objects only; it refuses a whole channel otherwise (seen in Lichtblick 1.28:
# 'Unsupported type ["number","null"]').  tests/test_recording.py checks that subset.  A
# value with nothing to say (latency_us of a late tick) is left out, not null.
def _num(desc: str = "") -> dict[str, Any]:
    return {"type": "number", "description": desc}


def _int(desc: str = "") -> dict[str, Any]:
    return {"type": "integer", "description": desc}


def _obj(props: dict[str, Any], desc: str = "", optional: tuple[str, ...] = ()
         ) -> dict[str, Any]:
    return {"type": "object", "description": desc, "properties": props,
            "required": sorted(set(props) - set(optional)), "additionalProperties": False}


def _vec(names: tuple[str, ...], desc: str = "") -> dict[str, Any]:
    return _obj({n: _num() for n in names}, desc)


STATE = ("u_m_s", "v_m_s", "w_m_s", "p_rad_s", "q_rad_s", "r_rad_s", "phi_rad", "theta_rad",
         "psi_rad", "north_m", "east_m", "down_m", "omega_prop_rad_s", "elevator_rad",
         "aileron_rad", "rudder_rad")
INPUTS = ("elevator_rad", "aileron_rad", "rudder_rad", "throttle_nd")
LON = ("w_m_s", "q_rad_s", "theta_rad", "z_down_m")
LAT = ("v_m_s", "p_rad_s", "r_rad_s", "phi_rad")
MEAS = ("p_rad_s", "q_rad_s", "r_rad_s", "phi_rad", "theta_rad", "psi_rad", "h_m",
        "airspeed_m_s", "alpha_rad", "beta_rad", "v_m_s")

# topic -> (recorded by, JSON Schema)
SIGNALS: dict[str, tuple[str, dict[str, Any]]] = {
    "/uav/truth": ("uav", _obj({
        "tick": _int(), "t_s": _num("flight time"),
        "state": _vec(STATE, "plant truth: 6-DOF state, propeller speed, servo positions"),
        "h_m": _num("true altitude"), "h_ref_m": _num("altitude reference"),
        "airspeed_m_s": _num("airspeed as the sensors measure it")},
        "plant truth each tick")),
    "/uav/sensors": ("uav", _obj({"tick": _int(), "y": _vec(MEAS)},
                                 "sensor outputs y(k) as sampled")),
    "/uav/actuators": ("uav", _obj({
        "tick": _int(), "u_a": _vec(INPUTS, "command applied over [k, k+1]"),
        "ba_tick": _int("generation tick of the packet Ba plays (-1: none yet)"),
        "ba_index": _int("element of it applied (-1: initial input)"),
        "acked_tick": _int("packet taken this tick (-1: none); = tick means ACK = 1"),
        "ack": _int("1 when this tick's own packet was taken"),
        "on_time": _int("1 when P(k) arrived before the actuation deadline"),
        "latency_us": _num("sensor send -> P(k) arrival on the UAV clock (absent: P(k) "
                           "did not arrive in time)"),
        "safe_mode": {"type": "boolean"}}, "actuator buffer Ba and what it applied",
        optional=("latency_us",))),
    "/cloud/estimate": ("cloud", _obj({
        "tick": _int(), "mu": _int("1 when y(k) arrived in time (eq. (12))"),
        "x_lon": _vec(LON, "KFLN a-posteriori estimate, deviation from trim"),
        "x_lat": _vec(LAT, "lateral KFLN estimate, deviation from trim"),
        "P_lon_diag": {"type": "array", "items": {"type": "number"}, "minItems": 4,
                       "maxItems": 4},
        "P_lat_diag": {"type": "array", "items": {"type": "number"}, "minItems": 4,
                       "maxItems": 4},
        "h_hat_m": _num("estimated altitude"), "psi_hat_rad": _num("estimated heading")},
        "KFLN estimate after the correction of tick k")),
    "/cloud/references": ("cloud", _obj({
        "tick": _int(), "h_ref_m": _num(), "theta_ref_rad": _num("outer PID output"),
        "phi_ref_rad": _num("outer PID output")}, "references of the outer and inner loops")),
    "/cloud/mpc": ("cloud", _obj({
        "tick": _int(), "controller": {"type": "string"},
        "sequence": _obj({n: {"type": "array", "items": {"type": "number"}} for n in INPUTS},
                         "the input sequence sent, one array per input, element j for tick "
                         "k + j (columns, not rows of four: Foxglove reads no nested "
                         "arrays)"),
        "status": {"type": "string", "description": "solver status"},
        "solve_us": _num("time of on_sensor (KFLN correction, PIDs, MPC/LQ)")},
        "the control sequence P(k) and how it was solved")),
    "/cloud/bc": ("cloud", _obj({
        "tick": _int(), "acked_tick": _int("what the ACK of tick k reported (-1: none)"),
        "ack": _int("ACK of Algorithm 1"), "bc_tick": _int("packet Bc holds"),
        "bc_index": _int("element given to the KFLN"),
        "u_kf": _vec(INPUTS, "u_KF(k), the input the KFLN predicts with")},
        "controller buffer Bc (Algorithm 1)")),
    "/cloud/reconfig": ("cloud", _obj({
        "tick": _int("the first tick flown with the new settings"),
        "set": {"type": "object", "description": "the scenario keys changed, and their "
                "new values"}},
        "a live reconfiguration (`cloudwing cloud set`, issue #10)")),
    "/relay/decisions": ("relay", _obj({
        "tick": _int(), "channel": {"type": "string", "enum": ["sensor", "control", "ack"]},
        "outcome": {"type": "string", "description": "delivered, dropped, corrupted, delayed, "
                    "released, delivered+duplicated, undecodable ..."},
        "delay_s": _num(), "release_tick": _int("lockstep: tick a delayed packet is released")},
        "every relay decision with its reason")),
    "/relay/profile": ("relay", _obj({
        "t_ns": _int(), "from": {"type": "string"}, "to": {"type": "string"},
        "profile": {"type": "object"}}, "a loss-profile change while flying")),
}


# the signals a node hands its recorder packed, whose JSON messages the writer makes when
# the recording ends (common/signals.py: its kinds make exactly these, tested)
PACKED = ("/uav/truth", "/uav/sensors", "/uav/actuators", "/cloud/estimate",
          "/cloud/references", "/cloud/mpc", "/cloud/bc", "/relay/decisions")


# topic -> (recorded by, well-known schema, what it carries); protobuf (common/wellknown.py)
WELL_KNOWN: dict[str, tuple[str, str, str]] = {
    "/uav/location": ("uav", "foxglove.LocationFix", "the aircraft on a map: latitude and "
                      "longitude from north/east about [view] origin, altitude = ground + h "
                      "(every [view] every_ticks ticks)"),
    "/uav/pose": ("uav", "foxglove.FrameTransform", "world (east-north-up at the origin) -> "
                  "uav (forward-left-up body axes): the aircraft in 3D (same rate)"),
    "/log": ("every node", "foxglove.Log", "the node's log lines, as it prints them"),
}


def markdown() -> str:
    lines = ["# MCAP channels", "",
             "Generated from `common/channels.py` (`python -m cloudwing.common.channels > "
             "docs/channels.md`). Every node writes `<node>.mcap` in the run directory; "
             "`cloudwing sim --mcap FILE` writes all of them into one file. Log time: integer "
             "nanoseconds (in lockstep and in-process runs the run's start, "
             "`time_origin_ns` of the `run` metadata record, + k·Ts; wall clock in real "
             "time).",
             "", "## Packets as bytes on the wire (message encoding `msgpack`)", "",
             "Each message is the packet exactly as it travelled: version | flags | "
             "msgpack([kind, uav_id, flight_id, tick, t_ns, ...]) | CRC32 | [link id | "
             "sender's HMAC tag] | [hop tag] (`common/packets.py`, `docs/security.md`). "
             "At the end of its run each node adds the metadata record `received_<node>`: "
             "every arrival, by bucket.", "",
             "Foxglove cannot read these bytes (a msgpack reader stops at the CRC with "
             "\"extra data\"), so beside each packet channel of the UAV and the Cloud the "
             "recorder's writer process writes `<topic>/fields` (message encoding `json`; "
             "the relay's in/out copies are the same packets, and `/relay/decisions` says "
             "what became of each; written when the recording ends, so decoding never "
             "competes with the flight; `cloudwing recover` makes them for a killed writer's "
             "file): "
             "the same packet's fields, "
             "CRC checked but its signature not verified (a recording is read without "
             "keys): `kind` (SensorPacket, ControlPacket, AckPacket, RelayNotice, ...), "
             "`bytes`, `signed`, `hop_tagged`, `flight_id`, `uav_id`, `tick`, `t_ns` and "
             "the message's own fields (`y` by name, `u` as rows of elevator, aileron, "
             "rudder, throttle); bytes that are not a packet (corrupted or foreign) give "
             "`kind: unreadable` and the `error` the receiver counted. "
             "`cloudwing.common.packets.readable` decodes one.", "",
             "Wire layout, byte by byte:", "",
             "| bytes | field |", "|---|---|",
             "| 1 | version (2) |",
             "| 1 | flags: bit 0 signed, bit 1 hop-tagged |",
             "| n | msgpack array `[kind, uav_id, flight_id, tick, t_ns, *body]` (kind 1 "
             "sensor: `y[11], ba_tick, ba_index, safe_mode`; 2 control: `seq_t_ns[N_B], "
             "u[N_B][4][, epoch]`; 3 ACK: `acked_tick, ba_tick, ba_index, safe_mode`; 4 "
             "relay notice; 5/6 relay control and reply; 7 shard hand-over, Cloud to "
             "Cloud on `cloud/handover`, never through the relay: `what, shard, role, "
             "epoch, state, message`, `state` the msgpack of "
             "`cloud_node.handover.encode_state`) |",
             "| 4 | CRC-32 (big-endian) of everything before it |",
             "| 1 + 16 | signed: link id, then HMAC-SHA256 (truncated) by the sender's key |",
             "| 16 | hop-tagged: HMAC-SHA256 (truncated) by the hop key |", "",
             "| topic | node | Zenoh key | carries |", "|---|---|---|---|"]
    for t, (node, key, what) in RAW.items():
        lines.append(f"| `{t}` | {node} | `{key}` | {what} |")
    lines += ["", "In a fleet with trunks (`cloudwing fleet`'s default, `common/trunk.py`) "
              "the packets between the relay and the Cloud processes (and a lab's UAV "
              "emulators) do not travel on these per-UAV keys but inside one message per "
              "burst, `msgpack([1, [uav_id, ...], [channel, ...], [packet, ...]])` on "
              "`cloudwing/_trunk/cloud/rx` (relay to Clouds), "
              "`cloudwing/_trunk/cloud/tx/<process>` (a Cloud process to the relay) and the "
              "same under `cloudwing/_trunk/uav/`; each packet is recorded on its topic "
              "above exactly as if it had come on its key, byte for byte."]
    lines += ["", "## Well-known schemas (message encoding `protobuf`, Foxglove's own)", "",
              "What a map, a 3D view or a log panel needs, in the schemas Foxglove ships "
              "(`common/wellknown.py`, encoded with the `foxglove-sdk` package). The UAV "
              "records its ticks' state (packed, below) and the map's origin (metadata "
              "`cloudwing_view`); its writer, a reader of its stream file and the live view "
              "make `/uav/location` and `/uav/pose` from them.", "",
              "| topic | node | schema | carries |", "|---|---|---|---|"]
    for t, (node, schema_name, what) in WELL_KNOWN.items():
        lines.append(f"| `{t}` | {node} | `{schema_name}` | {what} |")
    lines += ["", "## Signals (message encoding `json`, schema encoding `jsonschema`)", "",
              "A node hands its recorder the numbers of "
              + ", ".join(f"`{t}`" for t in PACKED)
              + " as one packed frame per step of its tick (`common/signals.py`), and its "
              "writer process makes these JSON messages from the frames when the recording "
              "ends, at the frames' log times and in the node's order among its other "
              "messages. While the flight runs the writer keeps only the node's bytes as "
              "they came (a stream file: channel `/cloudwing/stream`, message encoding "
              "`cloudwing.stream`, the frames of `common/recorder.py`), and renames the "
              "finished file over it at the end. A stream file left by a killed writer is "
              "read by `cloudwing report` and `replay` (`common.recorder.iter_file` makes "
              "its messages and these signals, up to its last complete chunk); "
              "`cloudwing recover` makes the finished file of it for Foxglove.", ""]
    for t, (node, schema) in SIGNALS.items():
        lines.append(f"### `{t}` ({node})")
        lines.append("")
        lines.append(schema.get("description", ""))
        lines.append("")
        lines.append("| field | description |")
        lines.append("|---|---|")
        for f, sub in schema["properties"].items():
            desc = sub.get("description", "")
            if sub.get("type") == "object" and "properties" in sub:
                desc = (desc + ": " if desc else "") + ", ".join(sub["properties"])
            lines.append(f"| `{f}` | {desc} |")
        lines.append("")
    return "\n".join(lines)


def register(rec: Any, node: str, uav_id: str) -> None:
    """Declare the channels of ``node`` ("uav", "cloud", "relay" or "all") on a Recorder."""
    for t, (owner, key, _) in RAW.items():
        if node in (owner, "all"):
            # the relay's copies are the endpoints' packets again (its decisions say what
            # became of each): decoding them twice more would double the writers' work
            rec.raw(t, key.replace("<uav>", uav_id), fields=owner != "relay")
    for t, (owner, schema) in SIGNALS.items():
        if node in (owner, "all"):
            rec.signal(t, schema)
    from cloudwing.common.wellknown import SCHEMAS

    for t, (owner, name, _) in WELL_KNOWN.items():
        if node in (owner, "all") or owner == "every node":
            s = SCHEMAS[name]
            rec.typed(t, name, s.encoding, s.data, s.encoding)


if __name__ == "__main__":
    sys.stdout.write(markdown() + "\n")

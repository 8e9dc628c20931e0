"""A minimal Foxglove WebSocket client (``foxglove.sdk.v1``), for the live-view tests.

It does what the Foxglove app does on "Open connection": reads the server's channel
advertisements, subscribes, and decodes each message by its channel's schema (JSON, or
protobuf from the advertised FileDescriptorSet).
"""

from __future__ import annotations

import base64
import json
import struct
import time
from collections.abc import Callable
from typing import Any

SUBPROTOCOL = "foxglove.sdk.v1"


def protobuf_class(schema_name: str, schema_b64: str) -> Any:
    """The message class of ``schema_name`` from a base64 FileDescriptorSet."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(schema_b64))
    pool = descriptor_pool.DescriptorPool()
    for fd in fds.file:
        pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


def watch(url: str, topics: list[str], seconds: float, connect_timeout_s: float = 60.0,
          until: Callable[[dict[str, list[tuple[int, Any]]]], bool] | None = None,
          ) -> dict[str, list[tuple[int, Any]]]:
    """(log time ns, decoded message) per topic, received for ``seconds`` after the
    subscription, or until ``until(received)`` holds or the server closes; retries the
    connection until the server is up."""
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    end = time.monotonic() + connect_timeout_s
    while True:
        try:
            ws = connect(url, subprotocols=[SUBPROTOCOL], open_timeout=5)
            break
        except OSError:
            if time.monotonic() > end:
                raise
            time.sleep(0.3)
    with ws:
        assert ws.subprotocol == SUBPROTOCOL, ws.subprotocol
        channels: dict[str, dict[str, Any]] = {}
        t_adv = time.monotonic() + 30.0
        while not all(t in channels for t in topics):
            if time.monotonic() > t_adv:
                raise AssertionError(f"not advertised: {set(topics) - set(channels)}")
            msg = ws.recv(timeout=30)
            if isinstance(msg, str):
                m = json.loads(msg)
                if m.get("op") == "advertise":
                    for ch in m["channels"]:
                        channels[ch["topic"]] = ch
        subs, decoders = {}, {}
        for i, t in enumerate(topics, start=1):
            ch = channels[t]
            subs[i] = t
            if ch["encoding"] == "protobuf":
                cls = protobuf_class(ch["schemaName"], ch["schema"])
                decoders[i] = cls.FromString
            else:
                decoders[i] = json.loads
        ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": i, "channelId": channels[t]["id"]} for i, t in subs.items()]}))
        out: dict[str, list[tuple[int, Any]]] = {t: [] for t in topics}
        stop = time.monotonic() + seconds
        while time.monotonic() < stop:
            try:
                msg = ws.recv(timeout=max(0.01, stop - time.monotonic()))
            except (TimeoutError, ConnectionClosed):
                break
            if isinstance(msg, bytes) and msg[:1] == b"\x01":       # message data
                sub, t_ns = struct.unpack_from("<IQ", msg, 1)
                out[subs[sub]].append((t_ns, decoders[sub](msg[13:])))
                if until is not None and until(out):
                    break
        return out

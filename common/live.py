"""The live view: a node's recording channels, served to Foxglove while it flies.

``--live-view [HOST:]PORT`` on a node starts a Foxglove WebSocket server (the
``foxglove-sdk`` package; it speaks the ``foxglove.sdk.v1`` subprotocol) in that node
and a :class:`Tee` in front of its recorder, so the live channels are exactly the
recorded ones, written by the same calls: every JSON signal with its JSON Schema, the
well-known map, 3D and log channels.  Packets as bytes on the wire stay in the file (a
viewer cannot decode them anyway; their fields are in the signals).

Why in each node rather than one viewer process subscribed over Zenoh: the signals
(truth, estimates, Bc, Ba) are made inside the nodes and never travel, so a viewer
would need them put on the flight's lossy link and a hole in its access control.  A
node's server adds nothing to the link: with no client connected the SDK drops each
message at once.  A remote flight is watched through its node's port (e.g. ``ssh -L``).
"""

from __future__ import annotations

import sys
from typing import Any

import orjson

from cloudwing.common.errors import ConfigError
from cloudwing.common.recorder import Holding, Message, Packed, signal_messages, view_of
from cloudwing.common.signals import VIEW_META

_ORJ = orjson.OPT_SERIALIZE_NUMPY
DEFAULT_PORT = 8765


def parse_endpoint(text: str) -> tuple[str, int]:
    """``PORT`` or ``HOST:PORT`` (default host 127.0.0.1: a view is not opened to the
    network unless asked)."""
    host, _, port = text.rpartition(":")
    try:
        p = int(port)
    except ValueError:
        p = -1
    if not 0 < p < 65536:
        raise ConfigError("command line", "--live-view", f"expects PORT or HOST:PORT, got "
                          f"{text!r}")
    return host or "127.0.0.1", p


class LiveView:
    """A Foxglove WebSocket server with a channel per recorded signal."""

    def __init__(self, endpoint: str, node: str, time_origin_ns: int = 0) -> None:
        import foxglove

        self._fg = foxglove
        self.host, self.port = parse_endpoint(endpoint)
        self.time_origin_ns = time_origin_ns
        self.ctx = foxglove.Context()
        try:
            self.server = foxglove.start_server(name=f"cloudwing {node}", host=self.host,
                                                port=self.port, context=self.ctx)
        except Exception as exc:      # the SDK's error when the port is taken
            raise ConfigError("command line", "--live-view",
                              f"cannot serve on {self.host}:{self.port} ({exc})") from None
        self.channels: dict[str, Any] = {}
        print(f"[{node}] live view: ws://{self.host}:{self.port} (Foxglove: Open connection "
              "> Foxglove WebSocket)", file=sys.stderr, flush=True)

    def raw(self, topic: str, zenoh_key: str = "", fields: bool = True) -> str:
        return topic                                  # bytes on the wire: the file's

    def signal(self, topic: str, schema: dict[str, Any]) -> str:
        self.channels[topic] = self._fg.Channel(topic, schema=schema, message_encoding="json",
                                                context=self.ctx)
        return topic

    def typed(self, topic: str, schema_name: str, schema_encoding: str, schema: bytes,
              message_encoding: str) -> str:
        self.channels[topic] = self._fg.Channel(
            topic, schema=self._fg.Schema(name=schema_name, encoding=schema_encoding,
                                          data=schema),
            message_encoding=message_encoding, context=self.ctx)
        return topic

    def write(self, topic: str, log_time_ns: int, data: bytes) -> None:
        """``data`` serialised (the :class:`Tee` does it once for the file and the view)."""
        ch = self.channels.get(topic)
        if ch is not None:
            ch.log(bytes(data), log_time=log_time_ns + self.time_origin_ns)

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        pass

    def close(self) -> None:
        self.server.stop()


class Tee(Holding):
    """A recorder (or none) and a live view behind one recorder interface."""

    def __init__(self, rec: Any, live: LiveView) -> None:
        super().__init__()
        self.rec, self.live = rec, live
        self.time_origin_ns = live.time_origin_ns
        self.view: Any = None        # the aircraft's messages (add_metadata's VIEW_META)

    def _both(self, name: str, *args: Any) -> str:
        if self.rec is not None:
            getattr(self.rec, name)(*args)
        return getattr(self.live, name)(*args)

    def raw(self, topic: str, zenoh_key: str = "", fields: bool = True) -> str:
        return self._both("raw", topic, zenoh_key, fields)

    def signal(self, topic: str, schema: dict[str, Any]) -> str:
        return self._both("signal", topic, schema)

    def typed(self, topic: str, schema_name: str, schema_encoding: str, schema: bytes,
              message_encoding: str) -> str:
        return self._both("typed", topic, schema_name, schema_encoding, schema,
                          message_encoding)

    def hand(self) -> None:
        """As the recorder's: what the node held, to the file and the view."""
        if self.held or self.held_packed:
            held, packed, self.held, self.held_packed = self.held, self.held_packed, [], []
            self._record(held, packed)

    def _record(self, msgs: list[Message], packed: list[Packed]) -> None:
        """To the recorder in one call (each message serialised once for both); the view
        gets a packed frame's signals now, made here."""
        msgs = [(topic, t, data if isinstance(data, bytes | bytearray)
                 else orjson.dumps(data, option=_ORJ)) for topic, t, data in msgs]
        if self.rec is not None:
            self.rec.write_all(msgs, packed)
        live = self.live
        for topic, t, data in msgs:
            live.write(topic, t, data)
        for kind, t, payload, _ in packed:
            for topic, data in signal_messages(kind, payload, t + self.time_origin_ns,
                                               self.view):
                live.write(topic, t, data)

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        if name == VIEW_META:
            self.view = view_of(data, self.live.channels)
        if self.rec is not None:
            self.rec.add_metadata(name, data)

    def end_input(self) -> None:
        """The recorder's end (its writer then finishes the file, not marked unfinished);
        the live view has nothing to end."""
        self.hand()
        if self.rec is not None:
            self.rec.end_input()

    def close(self) -> None:
        try:
            self.hand()
            if self.rec is not None:
                self.rec.close()
        finally:
            self.live.close()

"""A client of the Foxglove WebSocket protocol, as the Foxglove app speaks it, for tests.

It connects with the ``websockets`` library, reads the server's ``advertise``, subscribes
to topics by name, and decodes each binary ``messageData`` frame with the schema the
server advertised for its channel: JSON for ``json`` channels, and for ``protobuf``
channels a message class built at run time from the advertised ``FileDescriptorSet``.
Nothing about the schemas is known in advance.
"""

from __future__ import annotations

import base64
import contextlib
import json
import struct
import time
from dataclasses import dataclass
from typing import Any

from google.protobuf import descriptor_pb2, descriptor_pool, json_format, message_factory
from websockets.sync.client import ClientConnection, connect

#: Subprotocols the app offers; the SDK's server picks one.
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
#: Opcode of a server's binary message-data frame.
MESSAGE_DATA = 0x01


@dataclass
class Received:
    """One decoded message."""

    topic: str
    log_time: int
    data: dict[str, Any]


class FoxgloveClient:
    """A connection to a Foxglove WebSocket server at ``url``."""

    def __init__(self, url: str, timeout: float = 20.0) -> None:
        self._stack = contextlib.ExitStack()
        self.ws: ClientConnection = self._stack.enter_context(
            connect(url, subprotocols=SUBPROTOCOLS, open_timeout=timeout)
        )
        self.channels: dict[str, dict[str, Any]] = {}
        self.server_info: dict[str, Any] = {}
        self._subs: dict[int, dict[str, Any]] = {}
        self._decoders: dict[int, Any] = {}

    def close(self) -> None:
        self._stack.close()

    def __enter__(self) -> FoxgloveClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _text(self, frame: str | bytes) -> None:
        if isinstance(frame, bytes):
            return
        msg = json.loads(frame)
        if msg["op"] == "serverInfo":
            self.server_info = msg
        elif msg["op"] == "advertise":
            for ch in msg["channels"]:
                self.channels[ch["topic"]] = ch

    def wait_channels(self, topics: list[str], timeout: float) -> None:
        """Read frames until every topic in ``topics`` is advertised."""
        deadline = time.monotonic() + timeout
        while not all(t in self.channels for t in topics):
            left = deadline - time.monotonic()
            if left <= 0:
                missing = [t for t in topics if t not in self.channels]
                raise AssertionError(f"not advertised within {timeout} s: {missing}")
            self._text(self.ws.recv(timeout=left))

    def subscribe(self, topics: list[str]) -> None:
        subs = []
        for topic in topics:
            ch = self.channels[topic]
            sub_id = len(self._subs) + 1
            self._subs[sub_id] = ch
            self._decoders[sub_id] = _decoder(ch)
            subs.append({"id": sub_id, "channelId": ch["id"]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def messages(self, timeout: float):
        """Yield decoded messages until the server closes or ``timeout`` passes."""
        from websockets.exceptions import ConnectionClosed

        deadline = time.monotonic() + timeout
        while (left := deadline - time.monotonic()) > 0:
            try:
                frame = self.ws.recv(timeout=left)
            except (TimeoutError, ConnectionClosed):
                return
            if isinstance(frame, str):
                self._text(frame)
                continue
            if frame[0] != MESSAGE_DATA:
                continue
            sub_id, log_time = struct.unpack_from("<IQ", frame, 1)
            ch = self._subs[sub_id]
            yield Received(ch["topic"], log_time, self._decoders[sub_id](frame[13:]))


def _not_json(word: str) -> Any:
    raise AssertionError(f"{word} is not JSON")


def _decoder(channel: dict[str, Any]) -> Any:
    """A function decoding ``channel``'s payloads with its advertised schema."""
    if channel["encoding"] == "json":
        # Strict JSON, as the app's JSON.parse: NaN or Infinity in a payload is an error.
        return lambda payload: json.loads(payload, parse_constant=_not_json)
    if channel["encoding"] != "protobuf":
        raise AssertionError(f"unexpected encoding {channel['encoding']!r}")
    files = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel["schema"]))
    pool = descriptor_pool.DescriptorPool()
    for f in files.file:
        pool.Add(f)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(channel["schemaName"]))

    def decode(payload: bytes) -> dict[str, Any]:
        return json_format.MessageToDict(cls.FromString(payload), preserving_proto_field_name=True)

    return decode

#!/usr/bin/env python3
"""A Foxglove WebSocket protocol client written independently of lfd (no project code imported).

It speaks the server side of https://github.com/foxglove/ws-protocol as the Foxglove SDK serves
it: subprotocol `foxglove.sdk.v1` (channel advertisements carry their schema inline: base64
FileDescriptorSet for protobuf, plain text for jsonschema) or, with --subprotocol, the SDK's
`foxglove.sdk.v1.1` (advertisements reference a per-connection schema table). Binary message data
is opcode 0x01, u32 LE subscription id, u64 LE log time (ns), payload.

Modes (one JSON line per event on stdout; `ready: connected` on stderr once the WebSocket is up):

  channels  [--wait-topics T1,T2]          {"event":"channels","channels":[{topic,encoding,schemaName,schemaEncoding}..]}
  subscribe --topics T1,T2 --count N [--save-image DIR]
                                           {"event":"message","topic","log_time","schemaName","message"} per message
  churn     --cycles N [--abrupt]          connect, subscribe to everything advertised, disconnect; N times
  idle      --secs S                       subscribe to all image topics, never read for S seconds, close

Exit status: 0 on success, 1 on a connection or protocol failure, 3 on --timeout (overall).
Protobuf messages are decoded with message classes built from the advertised FileDescriptorSet
(google.protobuf descriptor_pool + message_factory) and rendered with json_format.MessageToDict
(preserving_proto_field_name=True, fields without presence printed even at their default value);
RawImage `data` is replaced by `data_len` and `data_sha256`. JSON channels are decoded with json.
This file is also a library: foxglove_snapshot.py imports FoxgloveClient, decode helpers and the
PNG writer from it.
"""
from __future__ import annotations

import argparse
import asyncio
import base64
import hashlib
import inspect
import json
import os
import re
import socket
import struct
import sys
import time
import urllib.parse
import zlib
from dataclasses import dataclass, field
from typing import Any

try:
    from websockets.asyncio.client import connect as ws_connect
except ImportError:  # websockets < 13
    ws_connect = None
import websockets
from google.protobuf import descriptor_pb2, descriptor_pool, json_format, message_factory

SUBPROTOCOL_V1 = "foxglove.sdk.v1"
SUBPROTOCOL_V1_1 = "foxglove.sdk.v1.1"
OP_MESSAGE_DATA = 0x01
OP_TIME = 0x02
IMAGE_SCHEMAS = ("foxglove.RawImage", "foxglove.CompressedImage")
EXIT_FAILURE = 1
EXIT_TIMEOUT = 3


class ClientError(Exception):
    """A connection or protocol failure, reported as `error: ...` with exit status 1."""


# ----------------------------------------------------------------------------------------------
# Channels and decoding


@dataclass
class Channel:
    id: int
    topic: str
    encoding: str
    schema_name: str
    schema_encoding: str | None
    schema: bytes  # decoded schema data (FileDescriptorSet bytes for protobuf, text for jsonschema)
    metadata: dict = field(default_factory=dict)

    def summary(self) -> dict:
        return {"topic": self.topic, "encoding": self.encoding, "schemaName": self.schema_name,
                "schemaEncoding": self.schema_encoding}

    @property
    def is_image(self) -> bool:
        return self.schema_name in IMAGE_SCHEMAS


def _decode_schema_data(encoding: str | None, data: str) -> bytes:
    # The SDK base64-encodes binary schema encodings (protobuf, flatbuffer) and sends others as text.
    if encoding in ("protobuf", "flatbuffer"):
        return base64.b64decode(data)
    return (data or "").encode()


_MESSAGE_CLASSES: dict[tuple[str, bytes], Any] = {}


def protobuf_class(schema_name: str, fds_bytes: bytes):
    """The message class of `schema_name` from a serialized FileDescriptorSet (cached)."""
    key = (schema_name, fds_bytes)
    cls = _MESSAGE_CLASSES.get(key)
    if cls is not None:
        return cls
    fds = descriptor_pb2.FileDescriptorSet.FromString(fds_bytes)
    files = {f.name: f for f in fds.file}
    pool = descriptor_pool.DescriptorPool()
    added: set[str] = set()

    def add(name: str, stack: tuple = ()):
        if name in added:
            return
        if name in stack:
            raise ClientError(f"schema {schema_name}: import cycle at {name}")
        proto = files.get(name)
        if proto is None:
            # A dependency the set does not carry (e.g. a well-known type): take it from the
            # default pool of the protobuf runtime.
            try:
                desc = descriptor_pool.Default().FindFileByName(name)
            except KeyError:
                raise ClientError(f"schema {schema_name}: FileDescriptorSet lacks {name}") from None
            proto = descriptor_pb2.FileDescriptorProto()
            desc.CopyToProto(proto)
        for dep in proto.dependency:
            add(dep, stack + (name,))
        pool.AddSerializedFile(proto.SerializeToString())
        added.add(name)

    for name in files:
        add(name)
    try:
        desc = pool.FindMessageTypeByName(schema_name)
    except KeyError:
        raise ClientError(f"schema {schema_name} is not in its advertised FileDescriptorSet") from None
    cls = message_factory.GetMessageClass(desc)
    _MESSAGE_CLASSES[key] = cls
    return cls


# json_format renamed including_default_value_fields to always_print_fields_with_no_presence.
_MTD_PARAMS = inspect.signature(json_format.MessageToDict).parameters
if "always_print_fields_with_no_presence" in _MTD_PARAMS:
    _MTD_DEFAULTS = {"always_print_fields_with_no_presence": True}
elif "including_default_value_fields" in _MTD_PARAMS:
    _MTD_DEFAULTS = {"including_default_value_fields": True}
else:
    _MTD_DEFAULTS = {}


def message_to_dict(msg) -> dict:
    return json_format.MessageToDict(msg, preserving_proto_field_name=True, **_MTD_DEFAULTS)


def timestamp_ns(msg) -> int | None:
    """Nanoseconds of a message's `timestamp` field (google.protobuf.Timestamp), if it has one."""
    f = msg.DESCRIPTOR.fields_by_name.get("timestamp")
    if f is None or f.message_type is None or not msg.HasField("timestamp"):
        return None
    ts = msg.timestamp
    return int(ts.seconds) * 1_000_000_000 + int(ts.nanos)


@dataclass
class Decoded:
    channel: Channel
    log_time: int
    message: Any  # dict for JSON, a protobuf message for protobuf
    raw: bytes

    def as_json(self) -> dict:
        """The message as JSON-able data (RawImage data replaced by its length and sha256)."""
        if isinstance(self.message, (dict, list)) or self.message is None:
            return self.message
        d = message_to_dict(self.message)
        if self.channel.schema_name in IMAGE_SCHEMAS and "data" in d:
            data = bytes(self.message.data)
            del d["data"]
            d["data_len"] = len(data)
            d["data_sha256"] = hashlib.sha256(data).hexdigest()
        return d

    def event(self) -> dict:
        ev = {"event": "message", "topic": self.channel.topic, "log_time": self.log_time,
              "schemaName": self.channel.schema_name, "message": self.as_json()}
        if not isinstance(self.message, (dict, list)) and self.message is not None:
            ns = timestamp_ns(self.message)
            if ns is not None:
                ev["stamp_ns"] = ns  # MessageToDict renders Timestamp as RFC 3339; this is exact ns
        return ev


def decode_payload(channel: Channel, log_time: int, payload: bytes) -> Decoded:
    if channel.encoding == "json":
        try:
            msg = json.loads(payload.decode())
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            raise ClientError(f"{channel.topic}: message is not JSON: {e}") from None
    elif channel.encoding == "protobuf":
        if channel.schema_encoding != "protobuf":
            raise ClientError(f"{channel.topic}: protobuf channel with schema encoding {channel.schema_encoding!r}")
        cls = protobuf_class(channel.schema_name, channel.schema)
        msg = cls()
        try:
            msg.ParseFromString(payload)
        except Exception as e:  # google.protobuf.message.DecodeError
            raise ClientError(f"{channel.topic}: protobuf {channel.schema_name} does not parse: {e}") from None
    else:
        raise ClientError(f"{channel.topic}: message encoding {channel.encoding!r} is not supported")
    return Decoded(channel, log_time, msg, payload)


# ----------------------------------------------------------------------------------------------
# Images


def raw_image_to_pixels(img) -> tuple[int, int, str, bytes]:
    """(width, height, mode, packed rows) of a foxglove.RawImage, mode "RGB" or "L"."""
    w, h, step, enc = int(img.width), int(img.height), int(img.step), img.encoding
    data = bytes(img.data)
    bpp = {"rgb8": 3, "bgr8": 3, "8UC3": 3, "rgba8": 4, "bgra8": 4, "8UC4": 4,
           "mono8": 1, "8UC1": 1, "mono16": 2, "16UC1": 2}.get(enc)
    if bpp is None:
        raise ClientError(f"RawImage encoding {enc!r} is not supported for saving")
    if w <= 0 or h <= 0:
        raise ClientError(f"RawImage is {w}x{h}")
    step = step or w * bpp
    if step < w * bpp or len(data) < step * (h - 1) + w * bpp:
        raise ClientError(f"RawImage {w}x{h} {enc} step {step} has only {len(data)} bytes")
    rows = []
    for v in range(h):
        row = data[v * step: v * step + w * bpp]
        if enc in ("bgr8",):
            b = bytearray(row)
            b[0::3], b[2::3] = row[2::3], row[0::3]
            row = bytes(b)
        elif enc in ("rgba8", "8UC4"):
            b = bytearray(w * 3)
            b[0::3], b[1::3], b[2::3] = row[0::4], row[1::4], row[2::4]
            row = bytes(b)
        elif enc == "bgra8":
            b = bytearray(w * 3)
            b[0::3], b[1::3], b[2::3] = row[2::4], row[1::4], row[0::4]
            row = bytes(b)
        elif bpp == 2:  # mono16 / 16UC1 are little-endian: keep the high byte
            row = bytes(row[1::2])
        rows.append(row)
    mode = "L" if bpp in (1, 2) else "RGB"
    return w, h, mode, b"".join(rows)


def write_png(path: str, width: int, height: int, mode: str, pixels: bytes) -> None:
    """Writes 8-bit RGB ("RGB") or grey ("L") packed rows as a PNG, with zlib and struct only."""
    channels = {"RGB": 3, "L": 1}[mode]
    color_type = {"RGB": 2, "L": 0}[mode]
    stride = width * channels
    if len(pixels) != stride * height:
        raise ValueError(f"{len(pixels)} bytes for {width}x{height} {mode}")
    raw = b"".join(b"\x00" + pixels[y * stride:(y + 1) * stride] for y in range(height))

    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body) & 0xFFFFFFFF)

    png = (b"\x89PNG\r\n\x1a\n"
           + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, color_type, 0, 0, 0))
           + chunk(b"IDAT", zlib.compress(raw, 6))
           + chunk(b"IEND", b""))
    tmp = path + ".tmp"
    with open(tmp, "wb") as f:
        f.write(png)
    os.replace(tmp, path)


def topic_file_stem(topic: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", topic.strip("/")) or "root"


def save_image(decoded: Decoded, directory: str) -> dict:
    os.makedirs(directory, exist_ok=True)
    msg = decoded.message
    stem = os.path.join(directory, topic_file_stem(decoded.channel.topic))
    if decoded.channel.schema_name == "foxglove.CompressedImage":
        ext = re.sub(r"[^a-z0-9]", "", (msg.format or "bin").lower()) or "bin"
        path = f"{stem}.{ext}"
        with open(path, "wb") as f:
            f.write(bytes(msg.data))
        return {"event": "image_saved", "topic": decoded.channel.topic, "path": path, "format": msg.format}
    w, h, mode, px = raw_image_to_pixels(msg)
    path = f"{stem}.png"
    write_png(path, w, h, mode, px)
    return {"event": "image_saved", "topic": decoded.channel.topic, "path": path, "width": w,
            "height": h, "encoding": msg.encoding, "log_time": decoded.log_time}


# ----------------------------------------------------------------------------------------------
# The connection


class FoxgloveClient:
    """One connection to a Foxglove WebSocket server (the server side of ws-protocol)."""

    def __init__(self, url: str, subprotocol: str = SUBPROTOCOL_V1, open_timeout: float = 10.0,
                 ping_interval: float | None = 20.0, max_queue: int | None = 64, rcvbuf: int = 0):
        self.url = url
        self.rcvbuf = rcvbuf
        self.subprotocol = subprotocol
        self.open_timeout = open_timeout
        self.ping_interval = ping_interval
        self.max_queue = max_queue
        self.ws = None
        self.server_info: dict | None = None
        self.channels: dict[int, Channel] = {}
        self.schemas: dict[int, dict] = {}  # v1.1 schema table
        self.subscriptions: dict[int, Channel] = {}
        self.advertise_count = 0
        self.status: list[dict] = []
        self._next_sub = 1

    async def connect(self) -> None:
        kwargs = dict(subprotocols=[self.subprotocol], max_size=None, compression=None,
                      open_timeout=self.open_timeout, ping_interval=self.ping_interval,
                      max_queue=self.max_queue)
        try:
            if self.rcvbuf:
                kwargs["sock"] = await self._small_buffer_socket()
            if ws_connect is not None:
                try:
                    self.ws = await ws_connect(self.url, proxy=None, **kwargs)  # no HTTP(S)_PROXY for loopback
                except TypeError:  # websockets < 15 has no proxy argument
                    self.ws = await ws_connect(self.url, **kwargs)
            else:
                self.ws = await websockets.connect(self.url, **kwargs)
        except (OSError, asyncio.TimeoutError, websockets.exceptions.InvalidHandshake,
                websockets.exceptions.InvalidURI) as e:
            raise ClientError(f"cannot connect to {self.url} with subprotocol {self.subprotocol}: "
                              f"{type(e).__name__}: {e}") from None
        got = getattr(self.ws, "subprotocol", None)
        if got is None and self.ws is not None and self.ws.response is not None:
            got = self.ws.response.headers.get("Sec-WebSocket-Protocol")
        if got != self.subprotocol:
            await self.close()
            raise ClientError(f"server negotiated subprotocol {got!r}, not {self.subprotocol!r}")

    async def _small_buffer_socket(self):
        """A TCP socket with SO_RCVBUF set before connecting (so the TCP window stays small)."""
        u = urllib.parse.urlsplit(self.url)
        sock = socket.socket(socket.AF_INET6 if ":" in (u.hostname or "") else socket.AF_INET, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, self.rcvbuf)
        sock.setblocking(False)
        try:
            await asyncio.wait_for(asyncio.get_running_loop().sock_connect(
                sock, (u.hostname, u.port or (443 if u.scheme == "wss" else 80))), self.open_timeout)
        except BaseException:
            sock.close()
            raise
        return sock

    async def close(self, abrupt: bool = False) -> None:
        if self.ws is None:
            return
        ws, self.ws = self.ws, None
        if abrupt:
            transport = getattr(ws, "transport", None)
            if transport is not None:
                transport.abort()
                return
        try:
            await asyncio.wait_for(ws.close(), 5)
        except (asyncio.TimeoutError, websockets.exceptions.WebSocketException, OSError):
            pass

    async def send_json(self, obj: dict) -> None:
        try:
            await self.ws.send(json.dumps(obj))
        except websockets.exceptions.ConnectionClosed as e:
            raise ClientError(f"connection closed while sending {obj.get('op')}: {e}") from None

    async def subscribe(self, channels: list[Channel]) -> dict[int, Channel]:
        subs = []
        new = {}
        for ch in channels:
            sid = self._next_sub
            self._next_sub += 1
            subs.append({"id": sid, "channelId": ch.id})
            new[sid] = ch
        if subs:
            await self.send_json({"op": "subscribe", "subscriptions": subs})
            self.subscriptions.update(new)
        return new

    async def unsubscribe(self, sub_ids: list[int]) -> None:
        if sub_ids:
            await self.send_json({"op": "unsubscribe", "subscriptionIds": list(sub_ids)})
            for s in sub_ids:
                self.subscriptions.pop(s, None)

    def topics(self) -> dict[str, Channel]:
        return {c.topic: c for c in self.channels.values()}

    def _advertise(self, msg: dict) -> list[Channel]:
        for s in msg.get("schemas", []) or []:
            self.schemas[int(s["id"])] = s
        out = []
        for c in msg.get("channels", []):
            if "schemaId" in c or self.subprotocol == SUBPROTOCOL_V1_1:
                sid = c.get("schemaId")
                s = self.schemas.get(int(sid)) if sid is not None else None
                if sid is not None and s is None:
                    raise ClientError(f"channel {c.get('topic')} references unknown schema id {sid}")
                name = s["name"] if s else ""
                enc = s["encoding"] if s else None
                data = _decode_schema_data(enc, s["data"]) if s else b""
            else:
                name = c.get("schemaName", "")
                enc = c.get("schemaEncoding")
                data = _decode_schema_data(enc, c.get("schema", ""))
            ch = Channel(int(c["id"]), c["topic"], c["encoding"], name, enc, data, c.get("metadata") or {})
            self.channels[ch.id] = ch
            out.append(ch)
        self.advertise_count += 1
        return out

    async def recv(self, timeout: float | None = None):
        """The next event: ("serverInfo", dict) | ("advertise", [Channel]) | ("unadvertise", [ids])
        | ("message", sub_id, log_time, payload) | ("time", ns) | ("other", obj)."""
        try:
            if timeout is None:
                data = await self.ws.recv()
            else:
                data = await asyncio.wait_for(self.ws.recv(), timeout)
        except websockets.exceptions.ConnectionClosed as e:
            raise ClientError(f"server closed the connection: {e}") from None
        if isinstance(data, (bytes, bytearray, memoryview)):
            data = bytes(data)
            if not data:
                raise ClientError("empty binary message")
            op = data[0]
            if op == OP_MESSAGE_DATA:
                if len(data) < 13:
                    raise ClientError(f"message data of {len(data)} bytes")
                sub_id, log_time = struct.unpack_from("<IQ", data, 1)
                return ("message", sub_id, log_time, data[13:])
            if op == OP_TIME and len(data) >= 9:
                return ("time", struct.unpack_from("<Q", data, 1)[0])
            return ("other", {"binary_op": op, "len": len(data)})
        try:
            msg = json.loads(data)
        except json.JSONDecodeError as e:
            raise ClientError(f"text message is not JSON: {e}: {data[:200]!r}") from None
        op = msg.get("op")
        if op == "serverInfo":
            self.server_info = msg
            return ("serverInfo", msg)
        if op == "advertise":
            return ("advertise", self._advertise(msg))
        if op == "unadvertise":
            ids = [int(i) for i in msg.get("channelIds", [])]
            for i in ids:
                self.channels.pop(i, None)
            for sid, ch in list(self.subscriptions.items()):
                if ch.id in ids:
                    del self.subscriptions[sid]
            return ("unadvertise", ids)
        if op == "status":
            self.status.append(msg)
            print(f"server status: level {msg.get('level')}: {msg.get('message')}", file=sys.stderr, flush=True)
            # The SDK (foxglove 0.30.3) sends a channel's advertise before it registers the
            # channel for the connection: a subscription sent at once can be refused with
            # `Unknown channel ID: N` although the channel exists. Subscribe to it again.
            m = re.match(r"Unknown channel ID: (\d+)", str(msg.get("message", "")))
            ch = self.channels.get(int(m.group(1))) if m else None
            if ch is not None and any(c.id == ch.id for c in self.subscriptions.values()):
                for sid in [s for s, c in self.subscriptions.items() if c.id == ch.id]:
                    del self.subscriptions[sid]
                await asyncio.sleep(0.01)
                await self.subscribe([ch])
                print(f"resubscribed: {ch.topic}", file=sys.stderr, flush=True)
        return ("other", msg)

    async def wait_server_info(self) -> dict:
        while self.server_info is None:
            await self.recv()
        return self.server_info

    async def wait_topics(self, topics: list[str] | None, settle: float = 0.5) -> dict[str, Channel]:
        """Waits for serverInfo and advertisements. With `topics`, until all of them are
        advertised; without, until the first advertise plus `settle` seconds of quiet."""
        await self.wait_server_info()
        if topics:
            while not set(topics) <= set(self.topics()):
                await self.recv()
            return self.topics()
        while self.advertise_count == 0:
            await self.recv()
        deadline = time.monotonic() + settle
        while (left := deadline - time.monotonic()) > 0:
            try:
                ev = await self.recv(timeout=left)
            except asyncio.TimeoutError:
                break
            if ev[0] == "advertise" and ev[1]:
                deadline = time.monotonic() + settle
        return self.topics()


# ----------------------------------------------------------------------------------------------
# Modes

PROGRESS = {"state": "starting"}


def emit(obj: dict) -> None:
    print(json.dumps(obj, separators=(",", ":")), flush=True)


def ready(what: str) -> None:
    print(f"ready: {what}", file=sys.stderr, flush=True)


def split_topics(s: str | None) -> list[str]:
    return [t.strip() for t in (s or "").split(",") if t.strip()]


async def mode_channels(args) -> int:
    client = FoxgloveClient(args.url, args.subprotocol)
    PROGRESS["state"] = f"connecting to {args.url}"
    await client.connect()
    PROGRESS["client"] = client
    ready("connected")
    try:
        want = split_topics(args.wait_topics)
        PROGRESS["state"] = "waiting for serverInfo and advertisements" + (f" of {want}" if want else "")
        await client.wait_topics(want, settle=args.settle)
        chans = sorted(client.channels.values(), key=lambda c: c.topic)
        emit({"event": "channels", "channels": [c.summary() for c in chans]})
    finally:
        await client.close()
    return 0


async def mode_subscribe(args) -> int:
    topics = split_topics(args.topics)
    if not topics:
        raise ClientError("--topics is empty")
    client = FoxgloveClient(args.url, args.subprotocol)
    PROGRESS["state"] = f"connecting to {args.url}"
    await client.connect()
    PROGRESS["client"] = client
    ready("connected")
    counts = {t: 0 for t in topics}
    PROGRESS["counts"] = counts
    last_image: dict[str, Decoded] = {}
    subscribed: dict[str, int] = {}  # topic -> channel id subscribed
    try:
        await client.wait_server_info()
        PROGRESS["state"] = f"waiting for topics {topics} to be advertised and send {args.count} messages each"

        async def subscribe_new():
            avail = client.topics()
            todo = [avail[t] for t in topics if t in avail and subscribed.get(t) != avail[t].id]
            if todo:
                await client.subscribe(todo)
                for ch in todo:
                    subscribed[ch.topic] = ch.id
                if len(subscribed) == len(topics):
                    ready("subscribed")

        while any(n < args.count for n in counts.values()):
            ev = await client.recv()
            if ev[0] == "advertise":
                await subscribe_new()
            elif ev[0] == "unadvertise":
                for t, cid in list(subscribed.items()):
                    if cid in ev[1]:
                        del subscribed[t]
            elif ev[0] == "message":
                _, sub_id, log_time, payload = ev
                ch = client.subscriptions.get(sub_id)
                if ch is None or counts.get(ch.topic, args.count) >= args.count:
                    continue
                counts[ch.topic] += 1
                if args.no_decode:
                    # A viewer elsewhere: every byte read off the socket, nothing decoded.
                    emit({"event": "message", "topic": ch.topic, "log_time": log_time,
                          "bytes": len(payload)})
                    continue
                d = decode_payload(ch, log_time, payload)
                emit(d.event())
                if args.save_image and ch.is_image:
                    last_image[ch.topic] = d
                if counts[ch.topic] >= args.count:
                    sids = [s for s, c in client.subscriptions.items() if c.topic == ch.topic]
                    await client.unsubscribe(sids)
        for t, d in sorted(last_image.items()):
            emit(save_image(d, args.save_image))
    finally:
        await client.close()
    return 0


async def mode_churn(args) -> int:
    start = time.monotonic()
    done = 0
    nchan = 0
    for i in range(args.cycles):
        client = FoxgloveClient(args.url, args.subprotocol)
        PROGRESS["state"] = f"churn cycle {i + 1}/{args.cycles}: connecting"
        await client.connect()
        if i == 0:
            ready("connected")
        try:
            PROGRESS["state"] = f"churn cycle {i + 1}/{args.cycles}: waiting for serverInfo and advertise"
            await client.wait_server_info()
            while client.advertise_count == 0:
                await client.recv()
            chans = list(client.channels.values())
            nchan = max(nchan, len(chans))
            await client.subscribe(chans)
        finally:
            await client.close(abrupt=args.abrupt)
        done += 1
    emit({"event": "churn", "cycles": args.cycles, "completed": done, "channels": nchan,
          "abrupt": bool(args.abrupt), "elapsed_s": round(time.monotonic() - start, 3)})
    return 0


async def mode_idle(args) -> int:
    # No keepalive pings (they would need reads) and a one-frame receive queue, so that the
    # library stops reading the socket at once and the server sees a stalled peer.
    client = FoxgloveClient(args.url, args.subprotocol, ping_interval=None, max_queue=1, rcvbuf=args.rcvbuf)
    PROGRESS["state"] = f"connecting to {args.url}"
    await client.connect()
    PROGRESS["client"] = client
    ready("connected")
    try:
        PROGRESS["state"] = "waiting for serverInfo and image topics"
        want = split_topics(args.topics)
        await client.wait_topics(want or None, settle=args.settle)
        chans = [c for c in client.channels.values() if (c.topic in want if want else c.is_image)]
        if not chans:
            raise ClientError("no image topics are advertised")
        await client.subscribe(chans)
        ready("subscribed")
        PROGRESS["state"] = f"idle for {args.secs}s (not reading)"
        t0 = time.monotonic()
        await asyncio.sleep(args.secs)
        idled = time.monotonic() - t0
        # Afterwards, read what is there for a moment: is the connection still served?
        drained = 0
        alive = True
        reason = None
        deadline = time.monotonic() + args.drain
        while (left := deadline - time.monotonic()) > 0:
            try:
                ev = await client.recv(timeout=left)
            except asyncio.TimeoutError:
                break
            except ClientError as e:
                alive, reason = False, str(e)
                break
            if ev[0] == "message":
                drained += 1
        emit({"event": "idle", "secs": round(idled, 3), "topics": sorted(c.topic for c in chans),
              "connection_alive": alive, "closed_reason": reason, "messages_after_idle": drained})
    finally:
        await client.close()
    return 0


MODES = {"channels": mode_channels, "subscribe": mode_subscribe, "churn": mode_churn, "idle": mode_idle}


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--url", required=True, help="ws://127.0.0.1:PORT")
    p.add_argument("--timeout", type=float, default=60.0, help="overall limit in seconds (default 60)")
    p.add_argument("--subprotocol", default=SUBPROTOCOL_V1, choices=[SUBPROTOCOL_V1, SUBPROTOCOL_V1_1])
    sub = p.add_subparsers(dest="mode", required=True)
    c = sub.add_parser("channels", help="print the advertised channels")
    c.add_argument("--wait-topics", help="comma-separated topics to wait for")
    c.add_argument("--settle", type=float, default=0.5,
                   help="without --wait-topics: seconds without new advertisements before printing")
    s = sub.add_parser("subscribe", help="print decoded messages")
    s.add_argument("--topics", required=True)
    s.add_argument("--count", type=int, default=1, help="messages per topic")
    s.add_argument("--save-image", metavar="DIR", help="save the last image of each image topic")
    s.add_argument("--no-decode", action="store_true",
                   help="read every message but decode none (print its topic, log time and size)")
    ch = sub.add_parser("churn", help="connect, subscribe to everything, disconnect; N times")
    ch.add_argument("--cycles", type=int, default=10)
    ch.add_argument("--abrupt", action="store_true", help="drop the TCP connection without a close handshake")
    i = sub.add_parser("idle", help="subscribe to image topics and stop reading")
    i.add_argument("--secs", type=float, default=10.0)
    i.add_argument("--topics", help="comma-separated topics instead of all image topics")
    i.add_argument("--settle", type=float, default=0.5)
    i.add_argument("--drain", type=float, default=1.0, help="seconds to read after the idle period")
    i.add_argument("--rcvbuf", type=int, default=4096,
                   help="SO_RCVBUF of the socket in bytes, so that the stall reaches the server quickly "
                        "(0: the system's default)")
    return p.parse_args(argv)


def run(coro_fn, args) -> int:
    async def guarded():
        return await asyncio.wait_for(coro_fn(args), args.timeout)

    try:
        return asyncio.run(guarded())
    except asyncio.TimeoutError:
        extra = ""
        client = PROGRESS.get("client")
        if "counts" in PROGRESS:
            extra += f"; messages so far {PROGRESS['counts']}"
        if client is not None:
            extra += f"; advertised so far {sorted(client.topics())}"
        print(f"error: timeout after {args.timeout}s while {PROGRESS['state']}{extra}", file=sys.stderr, flush=True)
        return EXIT_TIMEOUT
    except ClientError as e:
        print(f"error: {e}", file=sys.stderr, flush=True)
        return EXIT_FAILURE
    except KeyboardInterrupt:
        return 130


def main(argv=None) -> int:
    args = parse_args(argv)
    return run(MODES[args.mode], args)


if __name__ == "__main__":
    sys.exit(main())

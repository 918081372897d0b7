#!/usr/bin/env python3
"""Reads an MCAP file written by `lfd export-foxglove` with Foxglove's own Python MCAP reader
(`mcap`) and decodes its protobuf channels with `protobuf`, building the message classes from
the FileDescriptorSet each schema carries (as the Foxglove app does), its JSON channels with
`json` and its CBOR channels with `cbor2`. No project code.

Prints one JSON line: per topic, the message encoding, schema name and encoding, the number of
messages, and a summary of the first message decoded (RawImage: width, height, encoding, step,
data length; ImageAnnotations: circles, texts' metadata; FrameTransforms: child frames;
JSON/CBOR: its top-level keys). Exits 1 when a message does not decode.

    foxglove_mcap_check.py OUT.mcap
"""

import json
import sys

import cbor2
from google.protobuf import descriptor_pb2, descriptor_pool, json_format, message_factory
from mcap.reader import make_reader


def protobuf_class(schema, cache):
    if schema.id in cache:
        return cache[schema.id]
    fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
    cache[schema.id] = cls
    return cls


def summary(schema_name, decoded):
    if schema_name == "foxglove.RawImage":
        return {
            "width": decoded.width,
            "height": decoded.height,
            "encoding": decoded.encoding,
            "step": decoded.step,
            "data_len": len(decoded.data),
            "frame_id": decoded.frame_id,
        }
    if schema_name == "foxglove.ImageAnnotations":
        return {
            "circles": len(decoded.circles),
            "texts": [
                {kv.key: kv.value for kv in t.metadata} for t in decoded.texts
            ],
        }
    if schema_name == "foxglove.FrameTransforms":
        return {"children": [t.child_frame_id for t in decoded.transforms]}
    if hasattr(decoded, "DESCRIPTOR"):
        return json_format.MessageToDict(decoded, preserving_proto_field_name=True)
    if isinstance(decoded, dict):
        return {"keys": sorted(decoded.keys())}
    return {"type": type(decoded).__name__}


def main():
    path = sys.argv[1]
    topics = {}
    cache = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages():
            t = topics.setdefault(
                channel.topic,
                {
                    "encoding": channel.message_encoding,
                    "schema": schema.name if schema else "",
                    "schema_encoding": schema.encoding if schema else "",
                    "messages": 0,
                    "log_times_ordered": True,
                    "_last": 0,
                },
            )
            t["messages"] += 1
            if message.log_time < t["_last"]:
                t["log_times_ordered"] = False
            t["_last"] = message.log_time
            if t["messages"] > 1:
                continue
            try:
                if channel.message_encoding == "protobuf":
                    decoded = protobuf_class(schema, cache).FromString(message.data)
                elif channel.message_encoding == "json":
                    decoded = json.loads(message.data)
                elif channel.message_encoding == "cbor":
                    decoded = cbor2.loads(message.data)
                else:
                    raise ValueError(f"encoding {channel.message_encoding}")
            except Exception as e:  # noqa: BLE001 - report which topic failed
                print(f"{channel.topic}: cannot decode: {e}", file=sys.stderr)
                sys.exit(1)
            t["first"] = summary(schema.name if schema else "", decoded)
    for t in topics.values():
        del t["_last"]
    print(json.dumps({"file": path, "topics": topics}))


if __name__ == "__main__":
    main()

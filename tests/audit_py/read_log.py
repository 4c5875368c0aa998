"""Independent reader for the audit-log interop test: decodes every message of an MCAP file with
the Python `mcap` + `mcap_ros2` libraries and again with `rosbags.highlevel.AnyReader`, and prints
one JSON document (NaN becomes null, byte arrays become lists of ints)."""
import dataclasses
import json
import math
import sys
from pathlib import Path

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader


def plain(value):
    if isinstance(value, float):
        return None if math.isnan(value) else value
    if isinstance(value, (bytes, bytearray)):
        return list(value)
    if hasattr(value, "tolist"):  # numpy arrays (rosbags)
        return [plain(v) for v in value.tolist()]
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if dataclasses.is_dataclass(value):
        # rosbags adds __msgtype__ and the constants (upper case by ROS convention) as fields.
        return {
            f.name: plain(getattr(value, f.name))
            for f in dataclasses.fields(value)
            if not f.name.startswith("__") and not f.name.isupper()
        }
    if hasattr(value, "__slots__"):
        return {k: plain(getattr(value, k)) for k in value.__slots__}
    return value


def main(path):
    out = {"mcap": [], "rosbags": [], "metadata": {}, "attachments": {}, "profile": None}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        out["profile"] = reader.get_header().profile
        for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False):
            out["mcap"].append({
                "topic": channel.topic,
                "schema": schema.name,
                "schema_encoding": schema.encoding,
                "message_encoding": channel.message_encoding,
                "sequence": message.sequence,
                "log_time": message.log_time,
                "publish_time": message.publish_time,
                "msg": plain(decoded),
            })
        for m in reader.iter_metadata():
            out["metadata"][m.name] = dict(m.metadata)
        for a in reader.iter_attachments():
            out["attachments"][a.name] = bytes(a.data).decode("utf-8")
    with AnyReader([Path(path)]) as reader:
        for conn, timestamp, raw in reader.messages():
            out["rosbags"].append({
                "topic": conn.topic,
                "msgtype": conn.msgtype,
                "log_time": timestamp,
                "msg": plain(reader.deserialize(raw, conn.msgtype)),
            })
    print(json.dumps(out))


if __name__ == "__main__":
    main(sys.argv[1])

"""Independent reader of a faultmargin run folder (rotated audit logs, a rosbag2 MCAP bag): for
each .mcap file, counts its messages with the Python `mcap` reader and with `rosbags`, and decodes
every decision with `mcap_ros2`; then opens the folder as a rosbag2 bag (its metadata.yaml) with
`rosbags` and counts every message. Prints one JSON document with the counts and the time taken."""
import json
import sys
import time
from pathlib import Path

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader

DECISION = "faultmargin_msgs/msg/Decision"


def main(folder):
    folder = Path(folder)
    out = {"files": [], "bag_messages": None}
    for path in sorted(folder.glob("*.mcap")):
        t0 = time.monotonic()
        mcap_messages = 0
        decisions = 0
        with open(path, "rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            decoder = DecoderFactory()
            decode = None
            for schema, channel, message in reader.iter_messages(log_time_order=False):
                mcap_messages += 1
                if schema.name == DECISION:
                    if decode is None:
                        decode = decoder.decoder_for(channel.message_encoding, schema)
                    decoded = decode(message.data)
                    # Every decision names its previous one by digest: decode it in full.
                    assert len(decoded.previous_sha256) == 32
                    decisions += 1
        t1 = time.monotonic()
        rosbags_messages = 0
        with AnyReader([path]) as reader:
            for conn, _timestamp, raw in reader.messages():
                rosbags_messages += 1
                if conn.msgtype == DECISION:
                    reader.deserialize(raw, conn.msgtype)
        t2 = time.monotonic()
        out["files"].append({
            "file": path.name,
            "bytes": path.stat().st_size,
            "mcap_messages": mcap_messages,
            "decisions_decoded": decisions,
            "rosbags_messages": rosbags_messages,
            "mcap_s": round(t1 - t0, 3),
            "rosbags_s": round(t2 - t1, 3),
        })
    with AnyReader([folder]) as reader:
        out["bag_messages"] = sum(1 for _ in reader.messages())
    print(json.dumps(out))


if __name__ == "__main__":
    main(sys.argv[1])

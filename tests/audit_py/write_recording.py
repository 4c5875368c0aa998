"""Writes a real rosbag2 recording (bag directory, MCAP storage) with the `rosbags` library, for
the replay test: sensor_msgs/msg/FluidPressure at 10 Hz on /wellhead/pressure (a ramp with
Gaussian noise, a 3 s gap with no samples, and one sample whose stamp is older than the one before
it), plus a sensor_msgs/msg/Temperature topic that replay must ignore. Prints the pressure
samples written, in recording order, as JSON.

The optional third argument writes the same samples the other ways rosbag2 and rosbags write a
bag: `storage` (zstd chunks), `file` (the .mcap zstd-compressed whole, `compression_mode: file`),
`message` (each payload zstd-compressed, `compression_mode: message`), `big-endian` (CDR_BE
payloads), or `lz4` (a bare .mcap with lz4 chunks, rewritten by the `mcap` library)."""
import json
import random
import shutil
import sys
from pathlib import Path

from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore


def lz4_copy(bag, out):
    """Rewrites the bag's .mcap with lz4-compressed chunks, records as they were."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType
    from mcap.writer import Writer as McapWriter

    (mcap_file,) = bag.glob("*.mcap")
    with open(mcap_file, "rb") as src, open(out, "wb") as dst:
        w = McapWriter(dst, compression=CompressionType.LZ4)
        w.start(profile="ros2", library="write_recording.py")
        schemas, channels = {}, {}
        for schema, channel, message in make_reader(src).iter_messages(log_time_order=False):
            if schema.id not in schemas:
                schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channels:
                channels[channel.id] = w.register_channel(
                    channel.topic, channel.message_encoding, schemas[schema.id], channel.metadata
                )
            w.add_message(
                channels[channel.id], message.log_time, message.data, message.publish_time,
                message.sequence,
            )
        w.finish()


def main(path, reference_pa, variant="plain"):
    if variant == "lz4":
        plain = Path(path + ".plain")
        written = write(str(plain), reference_pa, "plain")
        lz4_copy(plain, path)
        shutil.rmtree(plain)
    else:
        written = write(path, reference_pa, variant)
    print(json.dumps(written))


def write(path, reference_pa, variant):
    ts = get_typestore(Stores.ROS2_HUMBLE)
    FluidPressure = ts.types["sensor_msgs/msg/FluidPressure"]
    Temperature = ts.types["sensor_msgs/msg/Temperature"]
    Header = ts.types["std_msgs/msg/Header"]
    Time = ts.types["builtin_interfaces/msg/Time"]
    rng = random.Random(20261214)
    written = []
    t0_ns = 1_765_000_000 * 10**9
    little_endian = variant != "big-endian"
    w = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    modes = {"storage": CompressionMode.STORAGE, "file": CompressionMode.FILE,
             "message": CompressionMode.MESSAGE}
    if variant in modes:
        w.set_compression(modes[variant], CompressionFormat.ZSTD)
    with w:
        pc = w.add_connection("/wellhead/pressure", FluidPressure.__msgtype__, typestore=ts)
        tc = w.add_connection("/wellhead/temperature", Temperature.__msgtype__, typestore=ts)
        for i in range(300):
            if 100 <= i < 130:  # the gap: 3 s without samples
                continue
            stamp_ns = t0_ns + i * 100_000_000
            receive_ns = stamp_ns + 2_000_000
            if i == 200:  # one stamp older than the previous sample's (a sensor clock glitch)
                stamp_ns -= 350_000_000
            excess = 20_000.0 + 50.0 * i * 0.1 + rng.gauss(0.0, 5.0)
            msg = FluidPressure(
                header=Header(
                    stamp=Time(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9),
                    frame_id="wellhead",
                ),
                fluid_pressure=reference_pa + excess,
                variance=25.0,
            )
            w.write(pc, receive_ns, ts.serialize_cdr(msg, FluidPressure.__msgtype__,
                                                     little_endian=little_endian))
            written.append({
                "sec": stamp_ns // 10**9,
                "nanosec": stamp_ns % 10**9,
                "fluid_pressure": msg.fluid_pressure,
            })
            if i % 10 == 0:
                temp = Temperature(
                    header=Header(
                        stamp=Time(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9),
                        frame_id="wellhead",
                    ),
                    temperature=21.5,
                    variance=0.1,
                )
                w.write(tc, receive_ns, ts.serialize_cdr(temp, Temperature.__msgtype__,
                                                         little_endian=little_endian))
    return written


if __name__ == "__main__":
    main(sys.argv[1], float(sys.argv[2]), *sys.argv[3:4])

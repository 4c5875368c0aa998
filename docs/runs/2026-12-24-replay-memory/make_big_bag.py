"""Writes a large rosbag2 recording (bag directory, MCAP storage) with the `rosbags` library for
the replay memory record: sensor_msgs/msg/FluidPressure on /wellhead/pressure at RATE_HZ for
HOURS (a slow sine about 20 kPa excess with Gaussian noise), and a sensor_msgs/msg/Image camera
topic at 1 Hz whose frames make up the bulk of the file (replay reads past them).

usage: make_big_bag.py PATH REFERENCE_PA HOURS RATE_HZ IMAGE_BYTES [file]
The optional `file` writes the bag zstd-compressed whole (compression_mode: file)."""
import math
import random
import sys

import numpy as np
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore


def main(path, reference_pa, hours, rate_hz, image_bytes, mode=""):
    ts = get_typestore(Stores.ROS2_HUMBLE)
    FluidPressure = ts.types["sensor_msgs/msg/FluidPressure"]
    Image = ts.types["sensor_msgs/msg/Image"]
    Header = ts.types["std_msgs/msg/Header"]
    Time = ts.types["builtin_interfaces/msg/Time"]
    rng = random.Random(20261224)
    t0_ns = 1_765_000_000 * 10**9
    period_ns = 10**9 // rate_hz
    width = 640
    height = max(1, image_bytes // (3 * width))
    frame = Image(
        header=Header(stamp=Time(sec=0, nanosec=0), frame_id="camera"),
        height=height, width=width, encoding="rgb8", is_bigendian=0, step=3 * width,
        data=np.frombuffer(rng.randbytes(3 * width * height), dtype=np.uint8),
    )
    frame_cdr = ts.serialize_cdr(frame, Image.__msgtype__)
    w = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    if mode == "file":
        w.set_compression(CompressionMode.FILE, CompressionFormat.ZSTD)
    with w:
        pc = w.add_connection("/wellhead/pressure", FluidPressure.__msgtype__, typestore=ts)
        ic = w.add_connection("/camera/image_raw", Image.__msgtype__, typestore=ts)
        n = int(hours * 3600 * rate_hz)
        for i in range(n):
            stamp_ns = t0_ns + i * period_ns
            t_s = i / rate_hz
            excess = 20_000.0 + 2_000.0 * math.sin(2 * math.pi * t_s / 3600.0) + rng.gauss(0, 5)
            msg = FluidPressure(
                header=Header(
                    stamp=Time(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9),
                    frame_id="wellhead",
                ),
                fluid_pressure=reference_pa + excess,
                variance=25.0,
            )
            w.write(pc, stamp_ns + 2_000_000, ts.serialize_cdr(msg, FluidPressure.__msgtype__))
            if i % rate_hz == 0:
                w.write(ic, stamp_ns + 5_000_000, frame_cdr)
    print(f"{n} pressure samples, {n // rate_hz} frames of {len(frame_cdr)} bytes")


if __name__ == "__main__":
    main(sys.argv[1], float(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4]),
         int(sys.argv[5]), *sys.argv[6:7])

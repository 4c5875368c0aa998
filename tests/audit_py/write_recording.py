"""Writes a real rosbag2 recording (bag directory, MCAP storage) with the `rosbags` library, for
the replay test: sensor_msgs/msg/FluidPressure at 10 Hz on /wellhead/pressure (a ramp with
Gaussian noise, a 3 s gap with no samples, and one sample whose stamp is older than the one before
it), plus a sensor_msgs/msg/Temperature topic that replay must ignore. Prints the pressure
samples written, in recording order, as JSON."""
import json
import random
import sys

from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore


def main(path, reference_pa):
    ts = get_typestore(Stores.ROS2_HUMBLE)
    FluidPressure = ts.types["sensor_msgs/msg/FluidPressure"]
    Temperature = ts.types["sensor_msgs/msg/Temperature"]
    Header = ts.types["std_msgs/msg/Header"]
    Time = ts.types["builtin_interfaces/msg/Time"]
    rng = random.Random(20261214)
    written = []
    t0_ns = 1_765_000_000 * 10**9
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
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
            w.write(pc, receive_ns, ts.serialize_cdr(msg, FluidPressure.__msgtype__))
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
                w.write(tc, receive_ns, ts.serialize_cdr(temp, Temperature.__msgtype__))
    print(json.dumps(written))


if __name__ == "__main__":
    main(sys.argv[1], float(sys.argv[2]))

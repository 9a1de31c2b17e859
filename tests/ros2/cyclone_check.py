"""A second DDS implementation beside `softtrack run --ros2`: Eclipse Cyclone DDS, through its
Python binding (PyPI `cyclonedds`), with no ROS 2 at all. The types are declared here from the
ROS 2 message definitions as DDS sees them (`sensor_msgs::msg::dds_::JointState_`, and
softtrack_msgs' Cycle as its .msg file in ros2/softtrack_msgs says), and read off the raw DDS
topics `rt/joint_states` and `rt/softtrack/cycle` during a q5 trial on the plant with --ros2
--realtime. Every message received must equal the log's (read with rosbags) of the same
stamp, the joint states less one constant between the wall clock and trial time, and at
least 95 % of each must have come.

    python tests/ros2/cyclone_check.py target/release/softtrack
"""

import os
import pathlib
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass

import joint_state_stamps
from cyclonedds.core import Policy, Qos
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import float64, int32, sequence, uint32
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from rosbags.highlevel import AnyReader

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def fail(what):
    print(f"cyclone_check: {what}", file=sys.stderr)
    sys.exit(1)


@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32
    nanosec: uint32


@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time
    frame_id: str


@dataclass
class JointState(IdlStruct, typename="sensor_msgs::msg::dds_::JointState_"):
    header: Header
    name: sequence[str]
    position: sequence[float64]
    velocity: sequence[float64]
    effort: sequence[float64]


@dataclass
class JointCycle(IdlStruct, typename="softtrack_msgs::msg::dds_::JointCycle_"):
    reference_rad: float64
    reference_velocity_rad_per_s: float64
    reference_acceleration_rad_per_s2: float64
    command_percent: float64
    command_unsaturated_percent: float64
    feedforward_percent: float64
    true_rad: float64
    true_velocity_rad_per_s: float64


@dataclass
class Cycle(IdlStruct, typename="softtrack_msgs::msg::dds_::Cycle_"):
    time_s: float64
    truth_known: bool
    joints: sequence[JointCycle]


def main(softtrack):
    domain = int(os.environ.get("ROS_DOMAIN_ID", "0"))
    dp = DomainParticipant(domain)
    best_effort = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(100))
    reliable = Qos(Policy.Reliability.Reliable(0), Policy.History.KeepLast(1000))
    states = DataReader(dp, Topic(dp, "rt/joint_states", JointState), qos=best_effort)
    cycles = DataReader(dp, Topic(dp, "rt/softtrack/cycle", Cycle), qos=reliable)
    got_states, got_cycles = [], []
    with tempfile.TemporaryDirectory() as results:
        sets = ["repetitions=1", "trial.duration_s=6", "trial.steady_state_window.start_s=4"]
        run = subprocess.Popen(
            [softtrack, "run", os.path.join(ROOT, "experiments", "q5.toml"), *[a for s in sets for a in ("--set", s)],
             "--quiet", "--results", results, "--ros2", "--realtime"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        ended = None
        while ended is None or time.monotonic() < ended + 0.5:
            # (A writer leaving is an InvalidSample: its instance's state, no data.)
            got_states += [s for s in states.take(N=100) if isinstance(s, JointState)]
            got_cycles += [c for c in cycles.take(N=100) if isinstance(c, Cycle)]
            time.sleep(0.01)
            if ended is None and run.poll() is not None:
                ended = time.monotonic()
        out, err = run.communicate()
        if run.returncode != 0:
            fail(f"softtrack exited {run.returncode}: {err}")
        run_dir = out.strip().splitlines()[-1]
        log = {}
        with AnyReader([pathlib.Path(run_dir, "trials", "q5-001.mcap")]) as reader:
            for conn, _, raw in reader.messages():
                log.setdefault(conn.topic, []).append(reader.deserialize(raw, conn.msgtype))

    logged = log["/joint_states"]
    joint_state_stamps.check(got_states, logged, fail)

    fields = [f for f in JointCycle.__annotations__]
    by_time = {m.time_s: m for m in log["/softtrack/cycle"]}
    for c in got_cycles:
        ours = by_time.get(c.time_s)
        if ours is None or c.truth_known != ours.truth_known or len(c.joints) != len(ours.joints):
            fail(f"the cycle at {c.time_s} s is not the log's")
        for a, b in zip(c.joints, ours.joints):
            if [getattr(a, f) for f in fields] != [getattr(b, f) for f in fields]:
                fail(f"the cycle at {c.time_s} s differs from the log's")
    shares = (len(got_states) / len(logged), len(got_cycles) / len(by_time))
    print(f"cyclone_check: in domain {domain}, Cyclone DDS read {len(got_states)} of {len(logged)} joint states "
          f"({100 * shares[0]:.1f} %) off rt/joint_states and {len(got_cycles)} of {len(by_time)} cycles "
          f"({100 * shares[1]:.1f} %) off rt/softtrack/cycle, each the log's")
    if min(shares) < 0.95:
        fail("under 95 % received")


if __name__ == "__main__":
    if len(sys.argv) != 2:
        fail("usage: cyclone_check.py SOFTTRACK_BINARY")
    main(sys.argv[1])

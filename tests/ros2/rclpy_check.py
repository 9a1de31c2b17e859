"""Real ROS 2 nodes beside `softtrack run --ros2`: rclpy as PyPI's ros-rclpy wheels publish it
(ROS 2 Kilted, Fast DDS), on this machine, written from ROS 2's documentation and nothing of
softtrack's.

1. A q5 trial, shortened, on the plant with --ros2 --realtime. A subscriber takes
   /joint_states (sensor-data QoS) and the latched /softtrack/status and /robot_description;
   the graph must show the node /softtrack publishing the log's topics with their types and
   QoS. When the run ends, every joint state received must equal the log's message (read with
   rosbags) of the same stamp, less the one constant between the wall clock and trial time,
   and at least 95 % of them must have come.
2. The teleop example: this script publishes AB/AD's reference on /abad_target
   (std_msgs/Float64) and F/E's on /fe_target (trajectory_msgs/JointTrajectoryPoint) while
   the trial runs, stops for 1.5 s, then publishes again. The log's reference must be the
   published values, in order, each from the cycle it arrived (F/E's with its published
   velocity); a `stale` event must come a timeout after the last message of the first burst,
   with the reference held still and at zero velocity, and a `fresh` event when messages come
   again; F/E must follow within 20 mrad; run.json must say the case is not deterministic.
3. The teleop example again, while this script publishes /abad_target as std_msgs/String:
   the run must be refused (exit 1) with the message that says so, and write nothing.

    python tests/ros2/rclpy_check.py target/release/softtrack
"""

import json
import math
import os
import pathlib
import subprocess
import sys
import tempfile
import time

import joint_state_stamps
import rclpy
from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rosbags.highlevel import AnyReader
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, String
from trajectory_msgs.msg import JointTrajectoryPoint

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
LATCHED = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


def fail(what):
    print(f"rclpy_check: {what}", file=sys.stderr)
    sys.exit(1)


def spin_until(node, done, limit_s):
    until = time.monotonic() + limit_s
    while not done() and time.monotonic() < until:
        rclpy.spin_once(node, timeout_sec=0.02)
    return done()


def read_log(path):
    out = {}
    with AnyReader([pathlib.Path(path)]) as reader:
        for conn, t, raw in reader.messages():
            out.setdefault(conn.topic, []).append((t, reader.deserialize(raw, conn.msgtype)))
    return out


def start(softtrack, experiment, sets, results):
    args = [softtrack, "run", experiment, *[a for s in sets for a in ("--set", s)], "--quiet", "--results", results]
    return subprocess.Popen(args + ["--ros2", "--realtime"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def finish(run, what):
    out, err = run.communicate(timeout=60)
    if run.returncode != 0:
        fail(f"{what}: softtrack exited {run.returncode}: {err}")
    return out.strip().splitlines()[-1]


def subscribers(softtrack, results):
    node = Node("softtrack_subscriber_check")
    states, statuses, descriptions = [], [], []
    node.create_subscription(JointState, "/joint_states", states.append, qos_profile_sensor_data)
    node.create_subscription(DiagnosticStatus, "/softtrack/status", statuses.append, LATCHED)
    node.create_subscription(String, "/robot_description", descriptions.append, LATCHED)
    sets = ["repetitions=1", "trial.duration_s=6", "trial.steady_state_window.start_s=4"]
    run = start(softtrack, os.path.join(ROOT, "experiments", "q5.toml"), sets, results)
    graph = {}
    topics = ["/joint_states", "/softtrack/cycle", "/softtrack/events", "/softtrack/loop", "/softtrack/status",
              "/robot_description"]

    def look():
        # Discovery comes piece by piece: an endpoint is the node's once ros_discovery_info says so.
        if len(graph) < len(topics) and ("softtrack", "/") in node.get_node_names_and_namespaces():
            for topic in topics:
                info = [i for i in node.get_publishers_info_by_topic(topic) if i.node_name == "softtrack"]
                if info:
                    graph[topic] = info[0]
        return run.poll() is not None

    spin_until(node, look, 60)
    spin_until(node, lambda: False, 0.5)
    run_dir = finish(run, "q5")
    if not graph:
        fail("the graph never showed the node /softtrack (get_node_names_and_namespaces)")
    expected = {
        "/joint_states": ("sensor_msgs/msg/JointState", ReliabilityPolicy.BEST_EFFORT, DurabilityPolicy.VOLATILE),
        "/softtrack/cycle": ("softtrack_msgs/msg/Cycle", ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE),
        "/softtrack/events": ("softtrack_msgs/msg/Event", ReliabilityPolicy.RELIABLE, DurabilityPolicy.TRANSIENT_LOCAL),
        "/softtrack/loop": ("softtrack_msgs/msg/LoopTiming", ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE),
        "/softtrack/status": ("diagnostic_msgs/msg/DiagnosticStatus", ReliabilityPolicy.RELIABLE,
                              DurabilityPolicy.TRANSIENT_LOCAL),
        "/robot_description": ("std_msgs/msg/String", ReliabilityPolicy.RELIABLE, DurabilityPolicy.TRANSIENT_LOCAL),
    }
    for topic, (ty, reliability, durability) in expected.items():
        info = graph.get(topic)
        if info is None:
            found = [(i.node_name, i.topic_type) for i in node.get_publishers_info_by_topic(topic)]
            fail(f"/softtrack does not publish {topic} (its publishers, by node and type: {found})")
        got = (info.topic_type, info.qos_profile.reliability, info.qos_profile.durability)
        if got != (ty, reliability, durability):
            fail(f"{topic}: type and QoS {got}, expected {(ty, reliability, durability)}")

    if not descriptions or "<robot" not in descriptions[-1].data or 'name="abad"' not in descriptions[-1].data:
        fail(f"/robot_description: {descriptions[-1].data[:200] if descriptions else 'nothing received'}")
    urdf = subprocess.run([softtrack, "urdf", os.path.join(ROOT, "experiments", "q5.toml")],
                          capture_output=True, text=True, check=True).stdout
    if descriptions[-1].data != urdf:
        fail("/robot_description is not what `softtrack urdf` prints")
    states_seen = [s.values[0].value for s in statuses]
    if "running" not in states_seen or states_seen[-1] != "finished":
        fail(f"/softtrack/status went {states_seen}")
    running = next(s for s in statuses if s.values[0].value == "running")
    values = {kv.key: kv.value for kv in running.values}
    if (values["case"], values["trial"], values["trials"]) != ("q5", "1", "1"):
        fail(f"/softtrack/status while running: {values}")

    log = read_log(os.path.join(run_dir, "trials", "q5-001.mcap"))
    logged = [m for _, m in log["/joint_states"]]
    offset = joint_state_stamps.check(states, logged, fail)
    wall = time.time_ns()
    if not 0 < wall - offset < 600 * 10**9:
        fail(f"the stamps are not the wall clock's: trial time 0 at {offset} ns, now {wall} ns")
    share = len(states) / len(logged)
    print(f"rclpy_check: {len(states)} of {len(logged)} joint states received ({100 * share:.1f} %), each the log's; "
          f"node /softtrack publishes {len(graph)} topics with their types and QoS; /robot_description is "
          f"`softtrack urdf`'s; status went {' -> '.join(dict.fromkeys(states_seen))}")
    if share < 0.95:
        fail(f"received {len(states)} of {len(logged)} joint states, under 95 %")
    node.destroy_node()


def publisher(softtrack, results):
    node = Node("softtrack_reference_check")
    abad = node.create_publisher(Float64, "/abad_target", 10)
    fe = node.create_publisher(JointTrajectoryPoint, "/fe_target", 10)
    statuses = []
    node.create_subscription(DiagnosticStatus, "/softtrack/status", statuses.append, LATCHED)
    sets = ["trial.duration_s=9", "trial.steady_state_window.start_s=1"]
    run = start(softtrack, os.path.join(ROOT, "experiments", "examples", "teleop.toml"), sets, results)
    if not spin_until(node, lambda: any(s.values[0].value == "running" for s in statuses) or run.poll() is not None, 60) \
            or run.poll() is not None:
        fail(f"the teleop run never said it was running: {run.communicate()}")
    # Let the trial's first cycles go by: what it follows is what comes while it runs.
    spin_until(node, lambda: False, 0.3)
    sent_abad, sent_fe = [], []

    def burst(seconds, start_k):
        k = start_k
        until = time.monotonic() + seconds
        while time.monotonic() < until:
            a = 0.2 + 0.15 * (1 - math.cos(0.4 * k * 0.05))
            f = 0.2 + 0.1 * math.sin(0.3 * k * 0.05)
            v = 0.1 * 0.3 * math.cos(0.3 * k * 0.05)
            abad.publish(Float64(data=a))
            fe.publish(JointTrajectoryPoint(positions=[f], velocities=[v], accelerations=[0.0]))
            sent_abad.append(a)
            sent_fe.append((f, v))
            k += 1
            spin_until(node, lambda: False, 0.05)
        return k

    k = burst(2.5, 1)
    first_burst = len(sent_abad)
    spin_until(node, lambda: False, 1.5)
    burst(1.5, k)
    run_dir = finish(run, "teleop")
    node.destroy_node()

    record = json.loads(pathlib.Path(run_dir, "run.json").read_text())
    case = record["cases"][0]
    if case["deterministic"] is not False or case["reference_topics"] != ["/abad_target", "/fe_target"]:
        fail(f"run.json says deterministic {case['deterministic']}, reference topics {case['reference_topics']}")
    log = read_log(os.path.join(run_dir, "trials", "teleop-001.mcap"))
    cycles = [m for _, m in log["/softtrack/cycle"]]
    events = [(m.time_s, m.kind, m.message) for _, m in log["/softtrack/events"]]
    states = [m for _, m in log["/joint_states"]]

    # Each joint's reference, changes only: each must be a published value, in order.
    def changes(j):
        out, last = [], None
        for c in cycles:
            r = c.joints[j]
            if r.reference_rad != last:
                out.append((c.time_s, r.reference_rad, r.reference_velocity_rad_per_s))
                last = r.reference_rad
        return out

    for j, sent, name in [(0, sent_abad, "abad"), (1, [f for f, _ in sent_fe], "fe")]:
        seen = [r for _, r, _ in changes(j)[1:]]  # the first is the start it held
        at = 0
        for r in seen:
            while at < len(sent) and sent[at] != r:
                at += 1
            if at == len(sent):
                fail(f"{name}: the log's reference {r!r} is no published value, or out of order")
        share = len(set(seen) & set(sent)) / len(set(sent))
        print(f"rclpy_check: {name}: {len(seen)} reference changes in the log, each a published value in order; "
              f"{100 * share:.1f} % of the {len(sent)} published")
        if share < 0.95:
            fail(f"{name}: only {100 * share:.1f} % of the published references reached the log")
    for t, r, v in changes(1)[1:]:
        f, sent_v = next(x for x in sent_fe if x[0] == r)
        if v != sent_v:
            fail(f"fe at {t} s: reference velocity {v}, published {sent_v}")

    stale = [e for e in events if e[1] == "stale"]
    fresh = [e for e in events if e[1] == "fresh"]
    if len(stale) < 2 or len(fresh) < 2:
        fail(f"expected a stale and a fresh event for each joint, got {events}")
    # The last change of the first burst, and the stale event a timeout (0.5 s) after it.
    for j, name in [(0, "abad"), (1, "fe")]:
        (t_stale,) = [e[0] for e in stale if e[2].startswith(name + ":")][:1] or [None]
        (t_fresh,) = [e[0] for e in fresh if e[2].startswith(name + ":")][:1] or [None]
        if t_stale is None or t_fresh is None:
            fail(f"{name}: no stale or no fresh event: {events}")
        last = max(t for t, r, _ in changes(j) if t < t_stale)
        if not 0.5 - 1e-6 <= t_stale - last <= 0.5 + 0.03:
            fail(f"{name}: stale at {t_stale} s, {t_stale - last:.3f} s after the last message at {last} s")
        held = [c.joints[j] for c in cycles if t_stale <= c.time_s < t_fresh]
        if len({r.reference_rad for r in held}) != 1 or any(r.reference_velocity_rad_per_s != 0 for r in held):
            fail(f"{name}: the reference moved while stale")
        print(f"rclpy_check: {name}: stale {t_stale - last:.3f} s after its last message, held for "
              f"{t_fresh - t_stale:.2f} s at {held[0].reference_rad:.4f} rad with zero velocity, then fresh")
    if first_burst == 0:
        fail("nothing was published")
    # The trial tracks it: F/E, given its velocity, follows the first burst closely. (AB/AD,
    # given θd alone, lags and then coasts past it: its pump can only inflate.)
    first = [(c, s) for c, s in zip(cycles, states) if 0.5 <= c.time_s <= stale[0][0] - 0.5]
    error = max(abs(s.position[1] - c.joints[1].reference_rad) for c, s in first)
    moved = first[-1][0].joints[1].reference_rad - first[0][0].joints[1].reference_rad
    print(f"rclpy_check: fe follows the published reference within {error * 1e3:.2f} mrad over the first burst, "
          f"which moves it {moved * 1e3:.1f} mrad")
    if error > 0.02 or error > abs(moved) / 2:
        fail(f"fe is up to {error} rad from its reference during the first burst")


def mismatch(softtrack, results):
    node = Node("softtrack_mismatch_check")
    node.create_publisher(String, "/abad_target", 10)
    spin_until(node, lambda: False, 1.0)
    run = subprocess.run([softtrack, "run", os.path.join(ROOT, "experiments", "examples", "teleop.toml"),
                          "--quiet", "--results", results], capture_output=True, text=True, timeout=60)
    node.destroy_node()
    want = ("error: /abad_target is published as std_msgs/msg/String in the ROS 2 graph, but the reference of "
            "abad reads it as std_msgs/msg/Float64")
    if run.returncode != 1 or not run.stderr.startswith(want):
        fail(f"a reference topic of another type: exit {run.returncode}, {run.stderr!r}")
    if os.path.exists(os.path.join(results, "teleop")):
        fail("a run refused for a reference topic of another type wrote a run folder")
    print(f"rclpy_check: a reference topic published as std_msgs/String is refused: {run.stderr.strip()}")


def main(softtrack):
    rclpy.init()
    with tempfile.TemporaryDirectory() as results:
        subscribers(softtrack, results)
        publisher(softtrack, results)
    with tempfile.TemporaryDirectory() as results:
        mismatch(softtrack, results)
    rclpy.shutdown()


if __name__ == "__main__":
    if len(sys.argv) != 2:
        fail("usage: rclpy_check.py SOFTTRACK_BINARY")
    main(sys.argv[1])

"""Every trial log of a run folder, read by the tools a ROS 2 lab reads it with.

    python tests/ros2/read_logs.py RUN_DIR [JOINT,JOINT,...]

Each log is opened with rosbags' AnyReader (what ROS users reach for in pandas work) and
with the official mcap reader and its ROS 2 decoder (mcap-ros2-support), and every message
is decoded by both, from the schemas in the file alone. The two decodings must agree field
for field; the log's own structure must hold (one /joint_states and one /softtrack/cycle per
control cycle, header stamps and exact times that match the log times, a start event and an
end); and the tables of the run (summary.json) must follow from the decoded messages: every
completed trial's tracking error over the steady-state window, recomputed here, gives the
case's mean error, MSE and largest error of summary.json. With JOINT names, every log's
JointState names and metadata must be those names, in that order (a robot as its file
declares it).

Exits 1 naming the log and what was wrong; prints one line per case otherwise.
"""

import json
import math
import sys
from pathlib import Path

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader

TYPES = {
    "/joint_states": "sensor_msgs/msg/JointState",
    "/softtrack/cycle": "softtrack_msgs/msg/Cycle",
    "/softtrack/events": "softtrack_msgs/msg/Event",
    "/softtrack/loop": "softtrack_msgs/msg/LoopTiming",
}


class Bad(Exception):
    pass


def check(cond, what):
    if not cond:
        raise Bad(what)


def same(a, b):
    """Equal f64s, NaN equal to NaN: both decoders read the same bits."""
    return a == b or (isinstance(a, float) and math.isnan(a) and math.isnan(b))


def with_rosbags(path):
    """(topic, log time, message) of every message, in log order, decoded by rosbags."""
    out = []
    with AnyReader([path]) as reader:
        for conn in reader.connections:
            check(conn.msgtype == TYPES.get(conn.topic), f"{conn.topic} is {conn.msgtype}")
        for conn, log_time, raw in reader.messages():
            out.append((conn.topic, log_time, reader.deserialize(raw, conn.msgtype)))
    return out


def with_mcap(path):
    """(topic, log time, message) of every message, and the softtrack metadata, by mcap."""
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        check(header.profile == "ros2", f"profile {header.profile!r}")
        summary = reader.get_summary()
        check(summary is not None and summary.statistics is not None, "no summary statistics")
        for channel in summary.channels.values():
            check(channel.message_encoding == "cdr", f"{channel.topic}: {channel.message_encoding}")
            check("offered_qos_profiles" in channel.metadata, f"{channel.topic}: no offered_qos_profiles")
            check(summary.schemas[channel.schema_id].encoding == "ros2msg", f"{channel.topic}: schema encoding")
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        check("softtrack" in meta, "no softtrack metadata record")
        messages = [(c.topic, m.log_time, d) for _, c, m, d in reader.iter_decoded_messages(log_time_order=True)]
        check(len(messages) == summary.statistics.message_count, "message count differs from the statistics")
    return messages, meta["softtrack"]


def compare(a, b, where):
    """The two decoders' messages, field by field."""
    fields = [f for f in dir(b) if not f.startswith("_")]
    for name in fields:
        x, y = getattr(a, name), getattr(b, name)
        if hasattr(y, "__slots__") or hasattr(y, "__dataclass_fields__") or type(y).__module__.startswith("mcap"):
            compare(x, y, f"{where}.{name}")
        elif isinstance(y, list) and y and not isinstance(y[0], (int, float, str)):
            check(len(x) == len(y), f"{where}.{name}: {len(x)} vs {len(y)} elements")
            for i, (p, q) in enumerate(zip(x, y)):
                compare(p, q, f"{where}.{name}[{i}]")
        elif isinstance(y, (list, tuple)) or hasattr(x, "tolist"):
            xs = x.tolist() if hasattr(x, "tolist") else list(x)
            check(len(xs) == len(y) and all(same(p, q) for p, q in zip(xs, y)), f"{where}.{name}: {xs} vs {y}")
        else:
            check(same(x, y), f"{where}.{name}: {x!r} (rosbags) vs {y!r} (mcap)")


def trial(path):
    """The trial's joints, window, whether it completed, and each joint's errors (measured and
    true) over its window."""
    ros = with_rosbags(path)
    official, meta = with_mcap(path)
    check(len(ros) == len(official), f"{len(ros)} messages by rosbags, {len(official)} by mcap")
    for i, ((t1, l1, a), (t2, l2, b)) in enumerate(zip(ros, official)):
        check((t1, l1) == (t2, l2), f"message {i}: {t1}@{l1} vs {t2}@{l2}")
        compare(a, b, f"message {i} on {t1}")

    joints = [j for j in meta["joints"].split(",") if j]
    start, end = float(meta["window_start_s"]), float(meta["window_end_s"])
    states = [(t, m) for topic, t, m in ros if topic == "/joint_states"]
    cycles = [(t, m) for topic, t, m in ros if topic == "/softtrack/cycle"]
    events = [m for topic, _, m in ros if topic == "/softtrack/events"]
    check(abs(len(states) - len(cycles)) <= 1, f"{len(states)} joint states, {len(cycles)} cycles")
    check(events and events[0].kind == "start", "no start event first")
    errors = {j: ([], []) for j in joints}
    for (t, state), (t2, cycle) in zip(states, cycles):
        check(t == t2, f"a joint state at {t} ns beside a cycle at {t2} ns")
        check(state.header.stamp.sec * 10**9 + state.header.stamp.nanosec == t, f"header stamp is not the log time {t}")
        check(round(cycle.time_s * 1e9) == t, f"cycle time_s {cycle.time_s} is not the log time {t} ns")
        check(list(state.name) == joints, f"joint names {list(state.name)}, metadata {joints}")
        check(len(cycle.joints) == len(joints), "a cycle of the wrong number of joints")
        # Window edges as the run takes them: a sample on an edge instant belongs to it.
        eps = 1e-9 * max(1.0, abs(cycle.time_s))
        if start - eps <= cycle.time_s < end - eps:
            for j, angle, c in zip(joints, state.position, cycle.joints):
                errors[j][0].append(angle - c.reference_rad)
                if cycle.truth_known:
                    errors[j][1].append(c.true_rad - c.reference_rad)
    completed = events[-1].kind == "stop"
    return meta["case"], joints, completed, errors


def stats(errors):
    n = len(errors)
    return {
        "mean_error_rad": sum(errors) / n,
        "mse_rad2": sum(e * e for e in errors) / n,
        "max_abs_error_rad": max(abs(e) for e in errors),
    }


def main():
    run = Path(sys.argv[1])
    declared = sys.argv[2].split(",") if len(sys.argv) > 2 else None
    summary = json.loads((run / "summary.json").read_text())
    logs = sorted((run / "trials").glob("*.mcap"))
    check(logs, f"{run}/trials has no logs")
    per_case = {}
    for path in logs:
        try:
            case, joints, completed, errors = trial(path)
        except Bad as e:
            raise SystemExit(f"{path}: {e}")
        if declared is not None and joints != declared:
            raise SystemExit(f"{path}: joints {joints}, the experiment declares {declared}")
        if completed:
            per_case.setdefault(case, []).append((joints, errors))

    for entry in summary["cases"]:
        case = entry["case"]
        trials = per_case.get(case, [])
        check(len(trials) == entry["completed"], f"{case}: {len(trials)} completed logs, summary says {entry['completed']}")
        if not trials:
            continue
        for j, table in entry["joints"].items():
            metrics = table["metrics"]
            for prefix, k in (("", 0), ("truth_", 1)):
                per_trial = [stats(errors[j][k]) for _, errors in trials if errors[j][k]]
                if not per_trial:
                    continue
                for name in ("mean_error_rad", "mse_rad2", "max_abs_error_rad"):
                    ours = sum(s[name] for s in per_trial) / len(per_trial)
                    theirs = metrics[prefix + name]["mean"]
                    # The same numbers summed in another order: equal to a few ulps.
                    if not math.isclose(ours, theirs, rel_tol=1e-9, abs_tol=1e-15):
                        raise SystemExit(f"{case} {j} {prefix}{name}: {float(ours)!r} from the logs, {theirs!r} in summary.json")
        print(f"ros2: {case}: {len(trials)} trial log(s) read by rosbags and mcap; the tables follow from them")
    names = f" of joints {', '.join(declared)}" if declared else ""
    print(f"ros2: {len(logs)} logs{names}, every message decoded by both readers")


if __name__ == "__main__":
    main()

"""A Foxglove WebSocket client (subprotocol foxglove.sdk.v1), written from the protocol's
documentation and nothing of softtrack's, watching a rig run against `softtrack emulate`
with `--live`.

It starts the emulator and `softtrack run --live 127.0.0.1:0` (the port it prints), connects
with the `websockets` library, checks the server's advertisement (every log topic, CDR
with ros2msg schemas), subscribes to all of them, and decodes every message it receives
with rosbags' CDR deserializer, from the type definitions the server advertised. When the
run ends it compares what it saw with the trial's log: at least 90 % of its joint states,
each equal to the log's message with the same stamp, and the log's event sequence.

    python tests/ros2/live_client.py target/release/softtrack
"""

import asyncio
import json
import os
import pathlib
import struct
import subprocess
import sys
import tempfile

import websockets
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore, get_types_from_msg

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
# q1 shortened to 6 s of real time, with the missed-cycle limit a shared CI machine needs
# (tests/e2e/hardware.rs has the reasons).
SETS = [
    "repetitions=1",
    "trial.max_missed_cycles=400",
    "trial.duration_s=6",
    "trial.steady_state_window.start_s=4",
    "joints.abad.trajectory.move_s=3",
    "joints.abad.trajectory.target_rad=0.3",
]
TOPICS = {
    "/joint_states": "sensor_msgs/msg/JointState",
    "/softtrack/cycle": "softtrack_msgs/msg/Cycle",
    "/softtrack/events": "softtrack_msgs/msg/Event",
    "/softtrack/loop": "softtrack_msgs/msg/LoopTiming",
    # The bodies of a rig's motion capture; this rig has none, so the channel stays quiet.
    "/tf": "tf2_msgs/msg/TFMessage",
}
MESSAGE_DATA = 0x01  # server to client binary opcode


def fail(what):
    print(f"live_client: {what}", file=sys.stderr)
    sys.exit(1)


def register(typestore, name, concatenated):
    """Register a ros2msg schema as ROS 2 writes it: the root definition, then each
    dependency after a line of '=' and `MSG: pkg/Type`."""
    parts = concatenated.split("\n" + "=" * 80 + "\n")
    types = get_types_from_msg(parts[0], name)
    for part in parts[1:]:
        head, _, body = part.partition("\n")
        if not head.startswith("MSG: "):
            fail(f"schema of {name}: a dependency block starts with {head!r}, not `MSG: pkg/Type`")
        dep = head[len("MSG: "):].strip()
        if "/msg/" not in dep:
            dep = dep.replace("/", "/msg/", 1)
        types.update(get_types_from_msg(body, dep))
    # Types that rosbags already knows (std_msgs/msg/Header, ...) must agree with it.
    typestore.register({k: v for k, v in types.items() if k not in typestore.fielddefs or k == name})


async def watch(url, done, typestore):
    seen = {topic: [] for topic in TOPICS}
    async with websockets.connect(url, subprotocols=["foxglove.sdk.v1"], max_size=None) as ws:
        if ws.subprotocol != "foxglove.sdk.v1":
            fail(f"the server chose subprotocol {ws.subprotocol!r}")
        info = json.loads(await ws.recv())
        if info.get("op") != "serverInfo":
            fail(f"the first message is {info.get('op')!r}, not serverInfo")
        channels = {}
        subscribed = False
        while True:
            recv = asyncio.ensure_future(ws.recv())
            finished = asyncio.ensure_future(done.wait())
            await asyncio.wait([recv, finished], return_when=asyncio.FIRST_COMPLETED)
            if not recv.done():
                recv.cancel()
                # The run ended: take what is still queued, then stop.
                try:
                    while True:
                        msg = await asyncio.wait_for(ws.recv(), 0.5)
                        take(msg, channels, seen, typestore)
                except (asyncio.TimeoutError, websockets.ConnectionClosed):
                    pass
                return info, channels, seen
            finished.cancel()
            try:
                msg = recv.result()
            except websockets.ConnectionClosed:
                return info, channels, seen
            if isinstance(msg, str):
                op = json.loads(msg)
                if op["op"] == "advertise":
                    for c in op["channels"]:
                        channels[c["id"]] = c
                    if not subscribed and set(TOPICS) <= {c["topic"] for c in channels.values()}:
                        for c in channels.values():
                            if c["encoding"] != "cdr" or c["schemaEncoding"] != "ros2msg":
                                fail(f"{c['topic']}: encoding {c['encoding']}, schema {c['schemaEncoding']}")
                            if c["schemaName"] != TOPICS[c["topic"]]:
                                fail(f"{c['topic']}: schema {c['schemaName']}, expected {TOPICS[c['topic']]}")
                            register(typestore, c["schemaName"], c["schema"])
                        subs = [{"id": i, "channelId": c["id"]} for i, c in enumerate(channels.values())]
                        for s in subs:
                            channels[s["channelId"]]["subscription"] = s["id"]
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                        subscribed = True
            else:
                take(msg, channels, seen, typestore)


def take(msg, channels, seen, typestore):
    if isinstance(msg, str):
        return
    if msg[0] != MESSAGE_DATA:
        return
    sub, log_time = struct.unpack_from("<IQ", msg, 1)
    by_sub = {c["subscription"]: c for c in channels.values() if "subscription" in c}
    if sub not in by_sub:
        fail(f"message data for subscription {sub}, which was never made")
    c = by_sub[sub]
    decoded = typestore.deserialize_cdr(bytes(msg[13:]), c["schemaName"])
    seen[c["topic"]].append(decoded)


async def main(softtrack):
    results = tempfile.mkdtemp()
    q1 = os.path.join(ROOT, "experiments", "q1.toml")
    sets = [a for s in SETS for a in ("--set", s)]
    emulator = subprocess.Popen([softtrack, "emulate", q1, *sets], stdout=subprocess.PIPE, text=True)
    ports = []
    for line in emulator.stdout:
        line = line.strip()
        if line == "ready":
            break
        table, path = line.split(" ", 1)
        ports.append(("--set", f"backend.hardware.{table}.port={path}"))
    host_sets = ["--set", "backend.kind=hardware", "--set", "backend.hardware.imu.silence_ms=1000"]
    host_sets += [a for p in ports for a in p]
    run = subprocess.Popen(
        [softtrack, "run", q1, *sets, *host_sets, "--quiet", "--results", results, "--live", "127.0.0.1:0"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    line = run.stderr.readline()
    if not line.startswith("live: ws://"):
        fail(f"expected `live: ws://ADDR` first on stderr, got {line!r}")
    url = line.split()[1]
    done = asyncio.Event()
    typestore = get_typestore(Stores.ROS2_HUMBLE)

    async def wait_run():
        out, err = await asyncio.get_running_loop().run_in_executor(None, run.communicate)
        done.set()
        return out, err

    (info, channels, seen), (out, err) = await asyncio.gather(watch(url, done, typestore), wait_run())
    emulator.terminate()
    emulator.wait()
    if run.returncode != 0:
        fail(f"the run exited {run.returncode}: {err}")
    run_dir = out.strip().splitlines()[-1]

    # The trial's log, read with rosbags, is what the live view should have shown.
    logged = {topic: [] for topic in TOPICS}
    log = os.path.join(run_dir, "trials", "q1-001.mcap")
    with AnyReader([pathlib.Path(log)]) as reader:
        for conn, _, raw in reader.messages():
            logged[conn.topic].append(reader.deserialize(raw, conn.msgtype))
    states = {(m.header.stamp.sec, m.header.stamp.nanosec): m for m in logged["/joint_states"]}
    matched = 0
    for m in seen["/joint_states"]:
        key = (m.header.stamp.sec, m.header.stamp.nanosec)
        if key not in states:
            fail(f"a live joint state stamped {key} is not in the log")
        if list(m.name) != list(states[key].name) or list(m.position) != list(states[key].position):
            fail(f"the live joint state at {key} differs from the log's")
        matched += 1
    total = len(logged["/joint_states"])
    share = matched / total if total else 0.0
    print(
        f"live_client: {info.get('name')}: {len(channels)} channels; "
        f"{matched} of {total} joint states ({100 * share:.1f} %), "
        f"{len(seen['/softtrack/cycle'])} cycles, {len(seen['/softtrack/loop'])} loop timings, "
        f"events {[e.kind for e in seen['/softtrack/events']]}"
    )
    if share < 0.9:
        fail(f"received {matched} of {total} joint states, under 90 %")
    # The client subscribes as the run starts; the trial's `start` event may come before.
    live_events = [e.kind for e in seen["/softtrack/events"]]
    log_events = [e.kind for e in logged["/softtrack/events"]]
    if not live_events or log_events[-len(live_events):] != live_events or live_events[-1] != "stop":
        fail(f"events {live_events} live, {log_events} in the log")


if __name__ == "__main__":
    if len(sys.argv) != 2:
        fail("usage: live_client.py SOFTTRACK_BINARY")
    asyncio.run(main(sys.argv[1]))

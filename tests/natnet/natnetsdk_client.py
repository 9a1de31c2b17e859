"""OptiTrack's own NatNet client (PyPI natnetsdk, the NatNetClient sample of the NatNet SDK)
against `softtrack emulate --natnet`: every frame it decodes must carry the bodies, ids,
names, positions and quaternions the emulator logged for that frame number.

The emulator plays q1's rig, and a `softtrack run` of q1 drives it, so the upper arm moves;
that run takes its truth from the same Motive. Its trial log is then read with rosbags,
from the schemas in the file alone: its /tf messages (tf2_msgs/msg/TFMessage) must hold
both bodies at poses between those of the Motive frames around each cycle, their MCAP
sequence numbers Motive's frame numbers, and its cycles the true angle. The emulator's take
(--natnet-take, Motive's CSV export) is read with pandas as labs read Motive's exports (its
Name, quantity and axis header rows as the columns): every frame's cells must be the
emulator's logged pose to the export's six decimals, and empty where a body was occluded.
Run as: python natnetsdk_client.py SOFTTRACK_BINARY VERSION [multicast]
(multicast needs a network where the sample's bind to the interface's own address receives
group traffic, as on Windows; on Linux it receives none.)
(VERSION is the NatNet version the emulator streams, e.g. 4.1 or 3.0). Exits 1 naming what
differs.
"""

import csv
import json
import os
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import natnetsdk.NatNetClient as sample
from natnetsdk.NatNetClient import NatNetClient

# The sample prints a line per frame whatever its print level: quiet it, and nothing else.
sample.print = lambda *args, **kwargs: None

binary, version = sys.argv[1], sys.argv[2]
multicast = len(sys.argv) > 3 and sys.argv[3] == "multicast"
root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
experiment = os.path.join(root, "experiments", "q1.toml")
trial = ["backend.kind=hardware", "backend.hardware.imu.port=-", "backend.hardware.board.port=-",
         "repetitions=1", "trial.duration_s=4", "trial.steady_state_window.start_s=3"]
sets = [arg for s in trial for arg in ("--set", s)]

work = tempfile.mkdtemp()
log = os.path.join(work, "frames.csv")
take = os.path.join(work, "take.csv")
switches = ["--natnet", "127.0.0.1:0", "--natnet-version", version, "--natnet-log", log, "--natnet-take", take,
            "--natnet-occlusion", "0.05"]
if multicast:
    switches += ["--natnet-multicast", "239.255.42.99:1511"]
emulator = subprocess.Popen([binary, "emulate", experiment, *sets, *switches],
                            stdout=subprocess.PIPE, text=True)
ports, natnet = [], None
for line in emulator.stdout:
    line = line.strip()
    if line == "ready":
        break
    table, path = line.split(" ", 1)
    if table == "natnet":
        natnet = path
    else:
        ports.append(f"backend.hardware.{table}.port={path}")
threading.Thread(target=lambda: [None for _ in emulator.stdout], daemon=True).start()
host, port = natnet.rsplit(":", 1)

truth = ["backend.hardware.truth.kind=natnet", f"backend.hardware.truth.server={natnet}",
         "backend.hardware.truth.shoulder.torso=torso", "backend.hardware.truth.shoulder.upper_arm=upper_arm"]
run = subprocess.Popen([binary, "run", "--quiet", "--results", os.path.join(work, "results"), experiment,
                        *sets, *[arg for s in ports + truth for arg in ("--set", s)]],
                       stdout=subprocess.PIPE, text=True)

# The client as OptiTrack's sample sets it up, on loopback.
client = NatNetClient()
client.set_print_level(0)
client.server_ip_address = host
client.local_ip_address = "127.0.0.1"
client.command_port = int(port)
client.set_use_multicast(multicast)
if multicast:
    client.multicast_address = "239.255.42.99"
    client.data_port = 1511
else:
    # The sample joins its multicast group even in unicast unless told there is none.
    client.multicast_address = "255.255.255.255"

frames, pending, descriptions = {}, [], []
lock = threading.Lock()


def rigid_body(new_id, position, rotation):
    with lock:
        pending.append((new_id, tuple(position), tuple(rotation)))


def new_frame(data):
    with lock:
        frames[data["frame_number"]] = list(pending)
        pending.clear()


client.rigid_body_listener = rigid_body
client.new_frame_listener = new_frame
unpack = client._NatNetClient__unpack_data_descriptions


def keep_descriptions(*args):
    got = unpack(*args)
    descriptions.append(got[1])
    return got


client._NatNetClient__unpack_data_descriptions = keep_descriptions
# The sample sends model-definition requests as it prints its tables; as it would:
# Its shutdown closes the sockets to wake the threads blocked on them, which on Linux does
# not wake them; a timeout does (in unicast nothing ever comes to its data socket).
create_data_socket = client._NatNetClient__create_data_socket


def data_socket_with_timeout(port):
    s = create_data_socket(port)
    s.settimeout(0.5)
    return s


client._NatNetClient__create_data_socket = data_socket_with_timeout
if not client.run():
    sys.exit("natnetsdk: could not open its sockets")
time.sleep(0.5)
client.send_request(client.command_socket, client.NAT_REQUEST_MODELDEF, "",
                    (client.server_ip_address, client.command_port))
time.sleep(3.0)
client.shutdown()
run_dir = run.communicate(timeout=60)[0].strip().splitlines()[-1]
emulator.kill()
emulator.wait()

failures = []
server_version = client.get_nat_net_version_server()[:2]
if [int(v) for v in version.split(".")] != list(server_version):
    failures.append(f"SERVERINFO: natnetsdk read NatNet {server_version}, the emulator streams {version}")
if not descriptions:
    failures.append("no model definitions decoded")
names = {}
for d in descriptions[:1]:
    for rb in d.rigid_body_list:
        name = rb.sz_name.decode() if isinstance(rb.sz_name, bytes) else rb.sz_name
        names[rb.id_num] = name

f32 = lambda v: struct.unpack("<f", struct.pack("<f", float(v)))[0]
logged = {}
with open(log) as f:
    for row in csv.DictReader(f):
        logged.setdefault(int(row["frame"]), []).append(row)

compared = 0
for number, bodies in frames.items():
    rows = logged.get(number)
    if rows is None:
        failures.append(f"frame {number}: decoded, but the emulator logged no such frame")
        continue
    if [b[0] for b in bodies] != [int(r["id"]) for r in rows]:
        failures.append(f"frame {number}: body ids {[b[0] for b in bodies]}, logged {[r['id'] for r in rows]}")
        continue
    for (new_id, pos, rot), row in zip(bodies, rows):
        if names.get(new_id) != row["name"]:
            failures.append(f"frame {number}: body {new_id} is named {names.get(new_id)!r}, logged {row['name']!r}")
        want_pos = tuple(f32(row[k]) for k in ("x", "y", "z"))
        want_rot = tuple(f32(row[k]) for k in ("qx", "qy", "qz", "qw"))
        if pos != want_pos or rot != want_rot:
            failures.append(f"frame {number}: body {new_id} at {pos} {rot}, logged {want_pos} {want_rot}")
    compared += 1

moved = len({tuple(b[2]) for bodies in frames.values() for b in bodies if b[0] == 2})
if compared < 100:
    failures.append(f"only {compared} frames decoded in 3 s of a 120 Hz stream")
if moved < 10:
    failures.append(f"the upper arm took only {moved} orientations: the run did not move it")
if run.returncode != 0:
    failures.append(f"softtrack run exited {run.returncode}")
    # Why, from the run's manifest, which goes with the temporary folder.
    manifest = Path(run_dir) / "manifest.json"
    if manifest.exists():
        for t in json.loads(manifest.read_text())["trials"]:
            if t["status"] != "completed":
                failures.append(f"{t['file'] or t['case']}: {t['status']}: {t.get('fault', '')}")
else:
    # The run's log as rosbags reads it: Motive's bodies on /tf, the truth in each cycle.
    from mcap.reader import make_reader
    from rosbags.highlevel import AnyReader

    trial_log = Path(run_dir) / "trials" / "q1-001.mcap"
    with open(trial_log, "rb") as f:
        sequence = {m.log_time: m.sequence for _, _, m in make_reader(f).iter_messages(topics=["/tf"])}

    def z_up(row):
        """A logged Motive position (y up) in the log's z-up world: a quarter turn about x."""
        x, y, z = (f32(row[k]) for k in ("x", "y", "z"))
        return (x, -z, y)

    tf_count, known, both = 0, 0, 0
    with AnyReader([trial_log]) as reader:
        for conn, log_time, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == "/softtrack/cycle":
                known += msg.truth_known
            if conn.topic != "/tf":
                continue
            tf_count += 1
            if conn.msgtype != "tf2_msgs/msg/TFMessage":
                failures.append(f"/tf is {conn.msgtype}")
                break
            bodies = {t.child_frame_id: t for t in msg.transforms}
            # A body occluded in a frame around the cycle is left out.
            if not bodies or not set(bodies) <= {"torso", "upper_arm"}:
                failures.append(f"/tf at {log_time}: bodies {list(bodies)}")
                continue
            both += len(bodies) == 2
            for t in msg.transforms:
                stamp = t.header.stamp.sec * 1_000_000_000 + t.header.stamp.nanosec
                if stamp != log_time or t.header.frame_id != "world":
                    failures.append(f"/tf at {log_time}: stamp {stamp} in {t.header.frame_id!r}")
            # The message's sequence number is the Motive frame nearest the cycle, so each
            # body lies between the logged frames one either side of it.
            n = sequence[log_time]
            for name, body in bodies.items():
                around = [z_up(r) for k in (n - 1, n, n + 1) for r in logged.get(k, []) if r["name"] == name]
                p = body.transform.translation
                if len(around) < 2 or not all(
                    min(a[i] for a in around) - 1e-6 <= v <= max(a[i] for a in around) + 1e-6
                    for i, v in enumerate((p.x, p.y, p.z))
                ):
                    failures.append(f"/tf at {log_time} (frame {n}): {name} at {p}, frames around it {around}")
    if tf_count < 300:
        failures.append(f"only {tf_count} /tf messages in a 4 s trial at 100 Hz")
    if both < 0.8 * tf_count:
        failures.append(f"only {both} of {tf_count} /tf messages with both bodies")
    if known < 0.8 * tf_count:
        failures.append(f"only {known} cycles with truth, of {tf_count} with poses")

# The take as pandas reads a Motive export: after the metadata line and the blank line, the
# rows Type, Name, ID, quantity and axis; the columns by (name, quantity, axis).
import pandas as pd

frame_rows = pd.read_csv(take, skiprows=[0, 1], header=[1, 3, 4])
meta = open(take).readline().strip().split(",")
meta = dict(zip(meta[0::2], meta[1::2]))
if meta.get("Format Version") != "1.23" or meta.get("Rotation Type") != "Quaternion":
    failures.append(f"take header {meta}")
take_frames, occluded = 0, 0
frame_column = frame_rows.columns[0]
for _, row in frame_rows.iterrows():
    number = int(row[frame_column])
    for r in logged.get(number, []):
        cells = [row[(r["name"], q, a)] for q, a in
                 [("Rotation", "X"), ("Rotation", "Y"), ("Rotation", "Z"), ("Rotation", "W"),
                  ("Position", "X"), ("Position", "Y"), ("Position", "Z")]]
        want = [f32(r[k]) for k in ("qx", "qy", "qz", "qw", "x", "y", "z")]
        if r["tracked"] == "false":
            occluded += 1
            if not all(pd.isna(c) for c in cells):
                failures.append(f"take frame {number}: {r['name']} occluded, but its cells are {cells}")
        elif any(pd.isna(c) or abs(c - w) > 5e-7 for c, w in zip(cells, want)):
            failures.append(f"take frame {number}: {r['name']} is {cells}, logged {want}")
    take_frames += 1
if take_frames < 300 or occluded == 0:
    failures.append(f"the take has {take_frames} frames, {occluded} occluded bodies")
for f in failures[:20]:
    print(f)
if failures:
    sys.exit(1)
mode = "multicast" if multicast else "unicast"
print(f"natnetsdk decoded {compared} frames of NatNet {version} ({mode}), bodies {sorted(names.values())}, "
      f"{moved} upper-arm orientations: each equal to the emulator's log; rosbags read {tf_count} /tf messages "
      f"of the run that took its truth from it, each between the Motive frames around it, {known} cycles with truth; "
      f"pandas read the take's {take_frames} frames, each the emulator's, {occluded} occluded bodies empty")

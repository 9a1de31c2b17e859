"""The same work as `softtrack run` of q1..q8, in plain Python: the comparison of the
`processes` bench (runner/benches/throughput.rs), which runs both side by side.

    python runner/benches/python_peer.py RESULTS_DIR experiments/q1.toml ...

Per experiment file (its `extends` merged in, as softtrack merges them): every trial's control
loop, one float at a time, as a lab's own script would write it: the mannequin plant (the
linear model of each joint held over 5 ms sub-steps, the coupling of the two actuators, their
loads, the gravity load on F/E, the stops, the IMU's noise and quantum), the quintic reference
and its feedforward, the GPI law in its Tustin realisation with anti-windup, saturated to the
PWM limits; each cycle's /joint_states and /softtrack/cycle written by the official MCAP
writer for ROS 2 (mcap-ros2-support: CDR, ros2msg schemas, LZ4 chunks, as softtrack's plant
logs are); then each case's steady-state MSE per joint, mean and SD over its trials, into a
CSV. It draws no plots and writes no journal, report or run.json, all of which softtrack
does: the peer does less than softtrack, never more.

Needs `mcap` and `mcap-ros2-support` (what .ci/run installs into target/ros2-venv).
"""

import math
import random
import statistics
import sys
import tomllib
from pathlib import Path

from mcap.writer import CompressionType
from mcap_ros2.writer import Writer

TIME = "int32 sec\nuint32 nanosec"
HEADER = "builtin_interfaces/Time stamp\nstring frame_id"
JOINT_STATE = (
    "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n"
    + "=" * 80 + "\nMSG: std_msgs/Header\n" + HEADER + "\n"
    + "=" * 80 + "\nMSG: builtin_interfaces/Time\n" + TIME
)


def cycle_definition(msg_dir):
    cycle = (msg_dir / "Cycle.msg").read_text()
    joint = (msg_dir / "JointCycle.msg").read_text()
    return cycle + "\n" + "=" * 80 + "\nMSG: softtrack_msgs/JointCycle\n" + joint


def load(path):
    """An experiment file with what it extends merged under it, tables key by key."""
    data = tomllib.loads(path.read_text())
    base = data.pop("extends", None)
    if base is None:
        return data
    merged = load(path.parent / base)

    def merge(into, over):
        for k, v in over.items():
            if isinstance(v, dict) and isinstance(into.get(k), dict):
                merge(into[k], v)
            else:
                into[k] = v

    merge(merged, data)
    return merged


def zoh(g0, g1, g2, h):
    """exp([[0, 1, 0], [-g2, -g1, g0], [0, 0, 0]] h) by its series: Phi and Gamma."""
    a = [[0.0, h, 0.0], [-g2 * h, -g1 * h, g0 * h], [0.0, 0.0, 0.0]]
    e = [[1.0 if i == j else 0.0 for j in range(3)] for i in range(3)]
    term = [row[:] for row in e]
    for n in range(1, 30):
        term = [[sum(term[i][k] * a[k][j] for k in range(3)) / n for j in range(3)] for i in range(3)]
        e = [[e[i][j] + term[i][j] for j in range(3)] for i in range(3)]
    return (e[0][0], e[0][1], e[1][0], e[1][1]), (e[0][2], e[1][2])


def quintic(start, target, move_s, t):
    tau = min(max(t / move_s, 0.0), 1.0)
    d = target - start
    s = tau**3 * (10 - 15 * tau + 6 * tau * tau)
    ds = 30 * tau * tau * (1 - 2 * tau + tau * tau)
    dds = 60 * tau * (1 - 3 * tau + 2 * tau * tau)
    return (target if tau >= 1 else start + d * s), d * ds / move_s, d * dds / move_s**2


def run_file(path, results, msg_dir):
    x = load(path)
    name, trial = x["name"], x["trial"]
    period = 1.0 / trial["rate_hz"]
    steps = round(trial["duration_s"] * trial["rate_hz"])
    window = trial["steady_state_window"]["start_s"]
    substeps = max(1, math.ceil(period / 0.005))
    names = ["abad", "fe"]
    j = [x["joints"][n] for n in names]
    driven = [i for i, n in enumerate(names) if n in x["actuators"]]
    plant = [zoh(q["gamma0"], q["gamma1"], q["gamma2"], period / substeps) for q in j]
    quantum = math.radians(180.0 / 32768.0)
    gains = []
    for q in j:
        xi, wn = q["controller"]["xi"], q["controller"]["wn_rad_per_s"]
        g0, g1, g2 = q["gamma0"], q["gamma1"], q["gamma2"]
        k3 = 4 * xi * wn - g1
        k = [wn**4, 4 * xi * wn**3 - g2 * k3, 2 * wn * wn + 4 * xi * xi * wn * wn - g1 * k3 - g2, k3]
        n0, n1, n2, p = k[0] / g0, k[1] / g0, k[2] / g0, k3
        c = 2.0 / period
        a0 = c * (c + p)
        b = ((n2 * c * c + n1 * c + n0) / a0, (-2 * n2 * c * c + 2 * n0) / a0, (n2 * c * c - n1 * c + n0) / a0)
        rho = (c - p) / (c + p)
        alpha = math.exp(-wn * period)
        gains.append((b, (alpha + rho, -alpha * rho, 1 - alpha, -(1 - alpha) * rho)))
    out = results / name
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for rep in range(x.get("repetitions", 1)):
        rng = random.Random(f"{x['seed']}-{name}-{rep}")
        state = [[q["initial_rad"], 0.0] for q in j]
        u = [0.0, 0.0]
        hist = [[0.0] * 6 for _ in j]  # v1, v2, w1, w2, e1, e2
        errors = {i: [] for i in driven}
        with open(out / f"{name}-{rep + 1:03}.mcap", "wb") as f:
            writer = Writer(f, chunk_size=64 << 10, compression=CompressionType.LZ4)
            js_schema = writer.register_msgdef("sensor_msgs/msg/JointState", JOINT_STATE)
            cy_schema = writer.register_msgdef("softtrack_msgs/msg/Cycle", cycle_definition(msg_dir))
            for step in range(steps):
                t = step * period
                drive = (u[0] + u[1]) * 0.01
                measured = []
                for i in range(2):
                    y = state[i][0] + (4e-5 + 6e-5 * drive) * rng.gauss(0.0, 1.0)
                    measured.append(round(y / quantum) * quantum)
                cycles = []
                for i in driven:
                    q, traj = j[i], j[i]["trajectory"]
                    r, dr, ddr = quintic(q["initial_rad"], traj["target_rad"], traj["move_s"], t)
                    ud = (ddr + q["gamma1"] * dr + q["gamma2"] * r) / q["gamma0"]
                    (b0, b1, b2), (hv1, hv2, hw1, hw2) = gains[i]
                    v1, v2, w1, w2, e1, e2 = hist[i]
                    e = r - measured[i]
                    v = hv1 * v1 + hv2 * v2 + hw1 * w1 + hw2 * w2 + b1 * e1 + b2 * e2 + b0 * e
                    unsat = ud + v
                    u[i] = min(max(unsat, q["pwm_min"]), q["pwm_max"])
                    hist[i] = [v, v1, u[i] - ud, w1, e, e1]
                    if t >= window:
                        errors[i].append(measured[i] - r)
                    cycles.append({
                        "reference_rad": r, "reference_velocity_rad_per_s": dr,
                        "reference_acceleration_rad_per_s2": ddr, "command_percent": u[i],
                        "command_unsaturated_percent": unsat, "feedforward_percent": ud,
                        "true_rad": state[i][0], "true_velocity_rad_per_s": state[i][1],
                    })
                ns = round(t * 1e9)
                stamp = {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}
                writer.write_message("/joint_states", js_schema, {
                    "header": {"stamp": stamp, "frame_id": ""},
                    "name": [names[i] for i in driven], "position": [measured[i] for i in driven],
                    "velocity": [], "effort": [],
                }, log_time=ns, publish_time=ns, sequence=2 * step)
                writer.write_message("/softtrack/cycle", cy_schema,
                                     {"time_s": t, "truth_known": True, "joints": cycles},
                                     log_time=ns, publish_time=ns, sequence=2 * step + 1)
                for _ in range(substeps):
                    g = 77.2 * math.cos(state[0][0]) * math.sin(state[1][0])
                    v = [u[0] + 0.4 * u[1] - 2.0, u[1] + 0.05 * u[0] - 2.0 - g]
                    for i in range(2):
                        (p00, p01, p10, p11), (g0_, g1_) = plant[i]
                        th, om = state[i]
                        th, om = p00 * th + p01 * om + g0_ * v[i], p10 * th + p11 * om + g1_ * v[i]
                        lo, hi = 0.2, j[i]["max_rad"]
                        if th < lo:
                            th, om = lo, max(om, 0.0)
                        elif th > hi:
                            th, om = hi, min(om, 0.0)
                        state[i] = [th, om]
            writer.finish()
        for i in driven:
            rows.append((names[i], rep, sum(e * e for e in errors[i]) / len(errors[i])))
    with open(out / "summary.csv", "w") as f:
        f.write("case,joint,trials,mse_rad2_mean,mse_rad2_sd\n")
        for i in driven:
            mse = [m for n, _, m in rows if n == names[i]]
            sd = statistics.stdev(mse) if len(mse) > 1 else 0.0
            f.write(f"{name},{names[i]},{len(mse)},{statistics.fmean(mse)!r},{sd!r}\n")


def main():
    results = Path(sys.argv[1])
    msg_dir = Path(__file__).resolve().parents[2] / "ros2" / "softtrack_msgs" / "msg"
    for path in sys.argv[2:]:
        run_file(Path(path), results, msg_dir)


if __name__ == "__main__":
    main()

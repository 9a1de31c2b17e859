"""`softtrack urdf` read by ROS's own URDF parser (PyPI urdf-parser-py, the parser of
robot_state_publisher's Python tools): its joints must be the experiment's, named as on
/joint_states, within their declared ranges, and for the paper's shoulder the chain's forward
kinematics must put the wrist where the paper's kinematics do, l_a (cθ1 cθ2, sθ1 cθ2, −sθ2).
Run as: python urdf_check.py SOFTTRACK_BINARY EXPERIMENT JOINTS RANGES...
(JOINTS comma-separated; RANGES as lower:upper per joint). Exits 1 naming what differs.
"""

import math
import subprocess
import sys

import numpy as np
from urdf_parser_py.urdf import URDF

binary, experiment, joints = sys.argv[1], sys.argv[2], sys.argv[3].split(",")
ranges = [tuple(float(x) for x in r.split(":")) for r in sys.argv[4:]]
text = subprocess.run([binary, "urdf", experiment], check=True, capture_output=True, text=True).stdout
robot = URDF.from_xml_string(text)
failures = []
moving = [j for j in robot.joints if j.type == "revolute"]
if [j.name for j in moving] != joints:
    failures.append(f"revolute joints {[j.name for j in moving]}, the experiment's {joints}")
for j, (lo, hi) in zip(moving, ranges):
    if (j.limit.lower, j.limit.upper) != (lo, hi):
        failures.append(f"{j.name}: limits {j.limit.lower}..{j.limit.upper}, declared {lo}..{hi}")


def rotation(axis, angle):
    """Rodrigues: the turn by `angle` about the unit `axis`."""
    k = np.array(axis, dtype=float)
    k /= np.linalg.norm(k)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * kx + (1 - math.cos(angle)) * kx @ kx


def rpy(r, p, y):
    return rotation([0, 0, 1], y) @ rotation([0, 1, 0], p) @ rotation([1, 0, 0], r)


def tip(angles):
    """The last link's origin in the root's frame, walking the chain from the root."""
    child_of = {j.parent: j for j in robot.joints}
    link, R, p = robot.get_root(), np.eye(3), np.zeros(3)
    while link in child_of:
        j = child_of[link]
        o = j.origin
        xyz = o.xyz if o is not None else [0, 0, 0]
        p = p + R @ np.array(xyz)
        R = R @ rpy(*(o.rpy if o is not None else [0, 0, 0]))
        if j.type == "revolute":
            R = R @ rotation(j.axis, angles[j.name])
        link = j.child
    return p


if joints == ["abad", "fe"]:
    for t1, t2 in [(0.0, 0.0), (0.3, 0.2), (1.2, 0.5), (0.6981, 0.4)]:
        got = tip({"abad": t1, "fe": t2})
        want = 0.14 * np.array([math.cos(t1) * math.cos(t2), math.sin(t1) * math.cos(t2), -math.sin(t2)])
        if np.linalg.norm(got - want) > 1e-12:
            failures.append(f"wrist at θ = ({t1}, {t2}): {got}, the paper's kinematics {want}")
else:
    rest, turned = tip({n: 0.0 for n in joints}), tip({n: 0.3 for n in joints})
    if np.linalg.norm(rest - turned) < 1e-3:
        failures.append("the chain's tip does not move when its joints turn")
for f in failures:
    print(f)
if failures:
    sys.exit(1)
print(f"urdf_parser_py read {robot.name}: links {[l.name for l in robot.links]}, joints {joints} in their ranges"
      + (", the wrist where the paper's kinematics put it" if joints == ["abad", "fe"] else ""))

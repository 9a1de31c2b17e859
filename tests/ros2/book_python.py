"""The book's Python snippets (docs/src/logs.md), run as a reader would run them, on a real run.

    python tests/ros2/book_python.py RUN_DIR

RUN_DIR is a run of experiments/q5.toml that `softtrack export` has written CSV into. Each
```python block of the chapter is run as it is, with `results/q5/RUN` standing for RUN_DIR,
and what it builds is checked against the run: the angles read from the first log with
rosbags, one row per control cycle of both joints, equal to that trial's CSV; the CSV's
columns; trials.csv's pivot, one row per trial. Exits 1 naming the block; prints what it read.
"""

import math
import re
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # the snippets plot; nothing is shown


def blocks(page):
    return [m.group(1) for m in re.finditer(r"^```python\n(.*?)^```", page, re.S | re.M)]


def main():
    run_dir = Path(sys.argv[1])
    page = (Path(__file__).parents[2] / "docs/src/logs.md").read_text()
    found = blocks(page)
    if len(found) != 2:
        sys.exit(f"docs/src/logs.md: expected its 2 python blocks (rosbags, CSV), found {len(found)}")
    spaces = []
    for n, block in enumerate(found, 1):
        code = block.replace("results/q5/RUN", str(run_dir))
        space = {}
        try:
            exec(compile(code, f"docs/src/logs.md python block {n}", "exec"), space)
        except Exception as e:  # noqa: BLE001: any failure of a reader's snippet is the finding
            sys.exit(f"docs/src/logs.md python block {n} fails: {type(e).__name__}: {e}")
        spaces.append(space)

    angles = spaces[0]["angles"]
    cycles = 3000  # 30 s at 100 Hz
    if list(angles.columns) != ["time_s", "abad", "fe"] or len(angles) != cycles:
        sys.exit(f"block 1: angles is {angles.shape} with {list(angles.columns)}, expected {cycles} rows of time_s, abad, fe")
    csv = spaces[1]["t"]
    for joint in ("abad", "fe"):
        for n, (a, b) in enumerate(zip(angles[joint], csv[f"{joint}_angle_rad"])):
            if a != b or not math.isfinite(a):
                sys.exit(f"row {n}: {joint} is {a} in the log read with rosbags, {b} in the CSV")
    trials = spaces[1]["m"].pivot_table(index=["case", "repetition"], columns=["joint", "metric"], values="value")
    if len(trials) != 8:
        sys.exit(f"block 2: trials.csv pivots to {len(trials)} trials, expected q5's 8")
    print(f"book: docs/src/logs.md's python blocks read {len(angles)} cycles of 2 joints and {len(trials)} trials")


if __name__ == "__main__":
    main()

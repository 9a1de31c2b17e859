"""summary.parquet as pyarrow and pandas read it: Arrow's own C++ reader, not the crate that wrote it.

    python tests/tables/parquet_check.py SOFTTRACK PAPER_RUN_DIR

PAPER_RUN_DIR is a run of experiments/paper.toml (11 cases): its summary.parquet must hold
summary.csv's rows in summary.csv's order, every cell the same value (a CSV cell is the
shortest text that reads back to the run's f64, so the two agree bit for bit), a seed as an
unsigned 64-bit integer, an empty CSV cell as a null.

Then it runs, with the binary SOFTTRACK, a sweep of 60 cases (more than the 50 the text tables
list): summary.csv and summary.json must list 20 cases, and summary.parquet every case and
trial, each trial row's metrics the journal's outcome bit for bit (the journal read from its
zstd file by Arrow's own decompressor), each mean and SD row the mean and SD of its case's
trials. Exits 1 naming what differs; prints what it read.
"""

import json
import math
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

# summary.csv's metric columns and where each is in a journal outcome's metrics of a joint.
STATS = {"mse_rad2": "mse_rad2", "rmse_rad": "rmse_rad", "mean_error_rad": "mean_rad", "sd_rad": "sd_rad",
         "max_abs_error_rad": "max_abs_rad"}


def journal_value(m, column):
    for prefix, part in [("truth_", "truth"), ("sensor_", "sensor"), ("", "measured")]:
        if column.startswith(prefix) and column[len(prefix):] in STATS:
            return (m.get(part) or {}).get(STATS[column[len(prefix):]])
    return {"iae_rad_s": lambda: m["measured"]["iae_rad_s"], "truth_unknown_cycles": lambda: m["truth_unknown"]}.get(
        column, lambda: m[column])()


def fail(what):
    sys.exit(f"summary.parquet: {what}")


def rows(table):
    return [dict(zip(table.column_names, r)) for r in zip(*(c.to_pylist() for c in table.columns))]


def same_as_csv(run_dir):
    table = pq.read_table(run_dir / "summary.parquet")
    csv = (run_dir / "summary.csv").read_text().splitlines()
    header = csv[0].split(",")
    if table.column_names != header:
        fail(f"{run_dir}: columns {table.column_names}, summary.csv's {header}")
    if table.schema.field("seed").type != pa.uint64():
        fail(f"seed is {table.schema.field('seed').type}, not uint64")
    if any(table.schema.field(c).type != pa.float64() for c in header[5:]):
        fail(f"metric columns are not all doubles: {table.schema}")
    got = rows(table)
    if len(got) != len(csv) - 1:
        fail(f"{run_dir}: {len(got)} rows, summary.csv has {len(csv) - 1}")
    for n, (line, row) in enumerate(zip(csv[1:], got), 2):
        for name, cell in zip(header, line.split(",")):
            value = row[name]
            want = None if cell == "" else int(cell) if name == "seed" else float(cell) if name in header[5:] else cell
            if value != want:
                fail(f"{run_dir}: summary.csv line {n}, {name}: {want!r} there, {value!r} here")
    frame = pd.read_parquet(run_dir / "summary.parquet")
    if frame.shape != (len(csv) - 1, len(header)):
        fail(f"pandas reads {frame.shape}")
    print(f"{run_dir.name}: summary.parquet has summary.csv's {len(got)} rows, cell for cell; pandas reads {frame.shape}")


def sweep(softtrack, results):
    root = Path(__file__).resolve().parents[2]
    wn = ", ".join(f"{4 + 0.5 * i:.1f}" for i in range(6))
    xi = ", ".join(f"{0.6 + 0.05 * i:.2f}" for i in range(10))
    experiment = results / "wide.toml"
    experiment.write_text(
        f'extends = "{root / "experiments/q1.toml"}"\nname = "wide"\nrepetitions = 2\n'
        '[trial]\nduration_s = 2.0\nlog = "none"\nsteady_state_window = { start_s = 1.5 }\n'
        '[joints.abad.trajectory]\nmove_s = 1.0\n'
        f'[sweep.grid]\n"joints.abad.controller.wn_rad_per_s" = [{wn}]\n"joints.abad.controller.xi" = [{xi}]\n')
    out = subprocess.run([softtrack, "run", "--quiet", "--results", str(results), str(experiment)],
                         capture_output=True, text=True)
    if out.returncode != 0:
        fail(f"the sweep failed: {out.stderr}")
    run_dir = Path(out.stdout.strip())
    summary = json.loads((run_dir / "summary.json").read_text())
    csv_cases = {line.split(",")[0] for line in (run_dir / "summary.csv").read_text().splitlines()[1:]}
    if len(summary["cases"]) != 20 or len(csv_cases) != 20 or summary["listed"]["cases_in_run"] != 60:
        fail(f"summary.json lists {len(summary['cases'])} cases, summary.csv {len(csv_cases)}; expected 20 of 60")
    outcomes = {}
    # A run of more than 50 cases compresses its journal once its tables are written: zstd,
    # read here by Arrow's own zstd stream reader.
    if (run_dir / "journal.jsonl").exists():
        fail("the sweep's journal.jsonl is still there; it should be journal.jsonl.zst")
    with pa.CompressedInputStream(str(run_dir / "journal.jsonl.zst"), "zstd") as stream:
        journal = stream.read().decode()
    for line in journal.splitlines():
        entry = json.loads(line)
        if entry["state"] == "finished":
            o = entry["outcome"]
            outcomes[(o["case"], str(o["repetition"]))] = o
    table = pq.read_table(run_dir / "summary.parquet")
    metrics = table.column_names[5:]
    got = rows(table)
    trials = [r for r in got if r["row"] not in ("mean", "sd")]
    if len({r["case"] for r in got}) != 60 or len(trials) != len(outcomes) != 120:
        fail(f"{len({r['case'] for r in got})} cases and {len(trials)} trial rows; expected 60 and 120")
    by_case = {}
    for r in trials:
        o = outcomes[(r["case"], r["row"])]
        if (r["status"], r["seed"]) != (o["status"], o["seed"]):
            fail(f"{r['case']} {r['row']}: {r['status']} {r['seed']}, the journal's {o['status']} {o['seed']}")
        for c in metrics:
            if r[c] != journal_value(o["metrics"][r["joint"]], c):
                fail(f"{r['case']} {r['row']} {c}: {r[c]!r}, the journal's {journal_value(o['metrics'][r['joint']], c)!r}")
        by_case.setdefault((r["case"], r["joint"]), []).append(r)
    for r in got:
        if r["row"] in ("mean", "sd"):
            for c in metrics:
                xs = [t[c] for t in by_case[(r["case"], r["joint"])]]
                mean = sum(xs) / len(xs)
                sd = math.sqrt(sum((x - mean) * (x - mean) for x in xs) / (len(xs) - 1))
                want = mean if r["row"] == "mean" else sd
                if r[c] != want:
                    fail(f"{r['case']} {r['row']} {c}: {r[c]!r}, the trials' {want!r}")
    print(f"a sweep of 60 cases: summary.csv and summary.json list 20, summary.parquet has {len(got)} rows "
          f"(120 trials, each the journal's, and each case's mean and SD); journal.jsonl.zst "
          f"{(run_dir / 'journal.jsonl.zst').stat().st_size} bytes for {len(journal)} of text")


def book_snippet(run_dir):
    """docs/src/output.md's python block that reads summary.parquet, as a reader runs it on the paper's run."""
    page = (Path(__file__).resolve().parents[2] / "docs/src/output.md").read_text()
    found = [b for b in re.findall(r"^```python\n(.*?)^```", page, re.S | re.M) if "read_parquet" in b]
    if len(found) != 1:
        fail(f"docs/src/output.md: expected one python block that reads summary.parquet, found {len(found)}")
    space = {}
    exec(compile(found[0].replace("results/q5/RUN", str(run_dir)), "docs/src/output.md python block", "exec"), space)
    cases = [c["case"] for c in json.loads((run_dir / "summary.json").read_text())["cases"]]
    means, rows = space["means"], space["rows"]
    if sorted(means.index) != sorted(cases) or str(rows["seed"].dtype) != "UInt64":
        fail(f"docs/src/output.md's snippet gives {list(means.index)} and seeds of {rows['seed'].dtype}")
    print(f"docs/src/output.md's snippet: MSE means of {means.shape[0]} cases by joint, seeds as {rows['seed'].dtype}")


def main():
    softtrack, paper = sys.argv[1], Path(sys.argv[2])
    same_as_csv(paper)
    book_snippet(paper)
    with tempfile.TemporaryDirectory() as results:
        sweep(softtrack, Path(results))


main()

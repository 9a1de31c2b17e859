#!/usr/bin/env bash
# The README's Slurm job array (examples/slurm/sweep.sh and merge.sh), scaled to 4 shards, on
# a real single-node Slurm: Debian's munge, slurmctld and slurmd, started here by hand (there
# is no systemd in CI) and stopped at the end. $SCRATCH is unset, as Slurm leaves it.
#
#   1. While task 2 runs, Slurm requeues it (what preemption does). It comes back with the
#      same ids, finds its run folder through --run-id and goes on from there.
#   2. Task 3 is cancelled while it runs: a failed task. The merge (afterany) still runs, and
#      refuses the unfinished shard, naming it; no job is left pending.
#   3. Task 3 is resubmitted into the same run (RUN_ID=...), and a second merge succeeds.
#   The merged tables equal those of one run of the same experiment, byte for byte.
#
# The trials run on a plugin that sleeps one loop period in each read, so a task takes a few
# seconds of wall time and the requeue and the cancel land in the middle of one.
#
# Needs root (the daemons run as root here), the Debian packages munge, slurmctld, slurmd and
# slurm-client, a C compiler, and target/ci/softtrack (built by the test command).
set -euo pipefail
unset SCRATCH
root="$(cd "$(dirname "$0")/../.." && pwd)"
bin="$root/target/ci"
test -x "$bin/softtrack" || { echo "slurm: $bin/softtrack is not built" >&2; exit 1; }
work="$(mktemp -d /tmp/softtrack-slurm-XXXXXX)"
export SLURM_CONF="$work/slurm.conf"
export PATH="$bin:$PATH"

say() { echo "slurm: $*"; }
fail() {
    echo "slurm: FAILED: $*" >&2
    for f in "$work"/*.out "$work"/slurmctld.log; do
        [ -f "$f" ] && { echo "--- $f" >&2; tail -20 "$f" >&2; }
    done
    exit 1
}

# --- a cluster of one node ---------------------------------------------------------------
host="$(hostname -s)"
mem_mb=$(( $(awk '/MemTotal/ {print $2}' /proc/meminfo) / 1024 - 512 ))
mkdir -p "$work/state" "$work/spool"
cat >"$SLURM_CONF" <<EOF
ClusterName=softtrack-ci
SlurmctldHost=$host
AuthType=auth/munge
SlurmUser=root
SlurmdUser=root
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
MpiDefault=none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
SchedulerType=sched/backfill
ReturnToService=2
JobRequeue=1
StateSaveLocation=$work/state
SlurmdSpoolDir=$work/spool
SlurmctldPidFile=$work/slurmctld.pid
SlurmdPidFile=$work/slurmd.pid
SlurmctldLogFile=$work/slurmctld.log
SlurmdLogFile=$work/slurmd.log
NodeName=$host CPUs=$(nproc) RealMemory=$mem_mb State=UNKNOWN
PartitionName=ci Nodes=$host Default=YES MaxTime=INFINITE State=UP
EOF

started_munge=""
if ! munge -n >/dev/null 2>&1; then
    mkdir -p /etc/munge /run/munge /var/lib/munge /var/log/munge
    [ -s /etc/munge/munge.key ] || dd if=/dev/urandom of=/etc/munge/munge.key bs=1024 count=1 status=none
    chown -R munge:munge /etc/munge /run/munge /var/lib/munge /var/log/munge
    chmod 0400 /etc/munge/munge.key
    runuser -u munge -- munged
    started_munge=yes
fi
# A controller left over from another run would take our jobs into a folder that is gone.
if pgrep -x slurmctld >/dev/null || pgrep -x slurmd >/dev/null; then
    fail "a slurmctld or slurmd is already running here: $(pgrep -ax 'slurmctld|slurmd')"
fi
daemons=()
stop() {
    local status=$?
    for pid in "${daemons[@]}"; do kill "$pid" 2>/dev/null || true; done
    # slurmctld saves its state as it shuts down: wait for both daemons to be gone before
    # the folder they write in is removed, or the removal races their last files.
    for _ in $(seq 100); do
        local alive=""
        for pid in "${daemons[@]}"; do kill -0 "$pid" 2>/dev/null && alive=yes; done
        [ -z "$alive" ] && break
        sleep 0.1
    done
    if [ -n "$started_munge" ]; then pkill -x munged || true; fi
    rm -rf "$work" || echo "slurm: could not remove $work" >&2
    exit "$status"
}
trap stop EXIT
slurmctld -f "$SLURM_CONF"
slurmd -f "$SLURM_CONF"
for _ in $(seq 50); do [ -s "$work/slurmctld.pid" ] && [ -s "$work/slurmd.pid" ] && break; sleep 0.1; done
daemons=("$(cat "$work/slurmctld.pid")" "$(cat "$work/slurmd.pid")")
for _ in $(seq 100); do sinfo -h -o %T 2>/dev/null | grep -q idle && break; sleep 0.1; done
sinfo -h -o %T | grep -q idle || fail "the node did not come up: $(sinfo 2>&1)"
say "single-node cluster up on $host"

# --- the experiment ----------------------------------------------------------------------
sed 's|^static st_status read(st_instance \*self, st_sample \*out) {|#include <time.h>\n&\n    struct timespec pace = { 0, (long)(self->period_s * 1e9) };\n    nanosleep(\&pace, NULL);|' \
    "$root/backends/example-plugin/c/linear_plant.c" >"$work/paced.c"
grep -q nanosleep "$work/paced.c" || fail "the read of linear_plant.c moved"
"${CC:-cc}" -shared -fPIC -O2 -I "$root/backends/plugin/include" "$work/paced.c" -o "$work/libpaced.so"
cat >"$work/paced.toml" <<EOF
name = "paced"
[[entries]]
file = "$root/experiments/q1.toml"
set = ["repetitions=16", "trial.duration_s=1.0", "trial.steady_state_window.start_s=0.5",
       "backend.kind=plugin", "backend.path=$work/libpaced.so"]
EOF
softtrack run "$work/paced.toml" --quiet --results "$work/single" >/dev/null
single="$(ls -d "$work"/single/paced/*)"

# --- the array, as the README submits it, from the submission folder ----------------------
cd "$work"
array() { sbatch --parsable --cpus-per-task=1 -o "$work/task-%a.out" \
    --export=ALL,EXPERIMENT="$work/paced.toml",SHARDS=4"$1" "${@:2}" "$root/examples/slurm/sweep.sh"; }
merge() { sbatch --parsable --dependency=afterany:"$1" -o "$work/$2.out" \
    --export=ALL,RUN_ID="$3",SHARDS=4,NAME=paced "$root/examples/slurm/merge.sh"; }
ended() { [ -z "$(squeue -h -j "$1" 2>/dev/null)" ]; }
wait_for() {  # wait_for JOBS SECONDS
    for _ in $(seq $(( $2 * 10 ))); do ended "$1" && return 0; sleep 0.1; done
    fail "jobs $1 still there after $2 s: $(squeue)"
}
running_trials() {  # the shard's journal has a started line: it is in the middle of its trials
    for _ in $(seq 600); do grep -q '"started"' "$1/journal.jsonl" 2>/dev/null && return 0; sleep 0.05; done
    fail "$1 never started a trial"
}

jid="$(array "" --array=1-4)"
mid="$(merge "$jid" merge-1 "$jid")"
results="$work/results/paced"
say "array $jid, merge $mid"

running_trials "$results/$jid-shard-2-of-4"
scontrol requeue "${jid}_2"
# Slurm holds a requeued job back for a while; let it start at once.
scontrol update JobId="${jid}_2" StartTime=now 2>/dev/null || true
say "task 2 requeued while it ran"

running_trials "$results/$jid-shard-3-of-4"
scancel "${jid}_3"
say "task 3 cancelled while it ran"

wait_for "$jid,$mid" 300
grep -q "shard 3/4 .* did not finish; run \`softtrack resume" "$work/merge-1.out" \
    || fail "the first merge did not refuse the cancelled shard: $(cat "$work/merge-1.out")"
say "the first merge ran after the failed task and refused its shard: $(head -1 "$work/merge-1.out")"
[ "$(ls -d "$results"/"$jid"-shard-2-of-4* | wc -l)" = 1 ] || fail "task 2 made a second folder: $(ls "$results")"
resumed="$(python3 -c 'import json,sys; print(len(json.load(open(sys.argv[1])).get("resumed", [])))' "$results/$jid-shard-2-of-4/run.json")"
[ "$resumed" -ge 1 ] || fail "task 2 was requeued but did not resume its folder"
restarts="$(scontrol show job "${jid}_2" 2>/dev/null | grep -o 'Restarts=[0-9]*' || true)"
say "task 2 went on in its own folder after the requeue ($restarts, $resumed resume(s) in its run.json)"

# --- the failed task resubmitted into the same run, and the merge again --------------------
again="$(array ",RUN_ID=$jid" --array=3)"
mid2="$(merge "$again" merge-2 "$jid")"
wait_for "$again,$mid2" 300
merged="$results/$jid-merged"
[ -f "$merged/summary.json" ] || fail "no merged run: $(cat "$work/merge-2.out")"
cmp "$single/summary.json" "$merged/summary.json" || fail "the merged tables differ from the single run's"
[ -f "$merged/report.md" ] || fail "the merged folder has no report.md"
say "resubmitted task 3 finished its shard; the merge equals the single run's summary.json byte for byte"
say "1 passed, 0 failed"

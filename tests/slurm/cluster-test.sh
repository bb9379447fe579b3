#!/usr/bin/env bash
# A real one-node Slurm cluster on this machine, and sweeps/slurm-array.sh run
# on it: the merged outputs of an array of 4 shards must equal a single run byte
# for byte (summary.json's run-dependent keys elapsed_s, points_per_s and
# adapter aside), also after one task is cancelled mid-run with scancel and
# resubmitted (it resumes from its checkpoint).
#
#   tests/slurm/cluster-test.sh [RIDESWEEP_BINARY]
#
# The binary defaults to $RIDESWEEP, else target/release/ridesweep. Run as root
# (.ci/run does, after the tests): it installs Debian's slurm-wlm and munge when
# missing, then starts its own munged, slurmctld and slurmd (no systemd needed)
# with every file, socket, port and log private to one temporary directory, and
# stops exactly those daemons and removes that directory on any exit.
# RIDESWEEP_SLURM_KEEP=1 keeps the directory (logs, outputs) for a look.
#
# GPUs: the array script asks for one GPU per task (--gpus-per-task=1). The
# node gets fake GPUs: a gres.conf whose gpu "devices" are character devices
# made here with mknod (copies of /dev/null: Slurm drops a gpu without File=,
# and logs an error for a File= that is not a device). So the real #SBATCH
# lines are scheduled as on a GPU cluster, one GPU per task, while the tasks
# compute on the CPU (BACKEND=cpu). Where mknod is not allowed, or with
# RIDESWEEP_SLURM_GPUS=none, the node has no GPUs and the submissions add
# --gpus-per-task=0 (through RIDESWEEP_SBATCH_OPTS, which the array script puts
# after its #SBATCH lines, so it wins; Slurm 22.05 accepts 0 and drops the GPU
# request). Either way they add --cpus-per-task=1 so that a 2-core node runs
# two tasks at once.
set -euo pipefail

ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)
BIN=${1:-${RIDESWEEP:-$ROOT/target/release/ridesweep}}
[ -x "$BIN" ] || { echo "cluster-test: no ridesweep binary at $BIN (build it, or pass its path)" >&2; exit 2; }
BIN=$(realpath "$BIN")
ARRAY=$ROOT/sweeps/slurm-array.sh
GRID=$ROOT/tests/slurm/grid.toml
MC=$ROOT/tests/slurm/monte-carlo.toml
# Bounded waits (seconds).
START_WAIT=${RIDESWEEP_SLURM_START_WAIT:-60}
JOB_WAIT=${RIDESWEEP_SLURM_JOB_WAIT:-300}
SECONDS=0

say() { echo "cluster-test: $*"; }

# --- Install ---------------------------------------------------------------
missing=()
for c in munged mungekey slurmctld slurmd sbatch; do
    command -v "$c" >/dev/null || missing=(slurm-wlm munge)
done
command -v python3 >/dev/null || missing+=(python3)
if [ ${#missing[@]} -gt 0 ]; then
    [ "$(id -u)" = 0 ] || { echo "cluster-test: needs root to install ${missing[*]}" >&2; exit 2; }
    say "installing ${missing[*]}"
    # Keep the packages' own init scripts from starting system daemons
    # (this script starts its own): policy-rc.d 101 = "do not start".
    policy=
    if [ ! -e /usr/sbin/policy-rc.d ]; then
        policy=/usr/sbin/policy-rc.d
        printf '#!/bin/sh\nexit 101\n' >"$policy"
        chmod +x "$policy"
    fi
    (
        export DEBIAN_FRONTEND=noninteractive
        apt-get update -qq
        apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
    ) || { [ -z "$policy" ] || rm -f "$policy"; exit 1; }
    [ -z "$policy" ] || rm -f "$policy"
fi
[ "$(id -u)" = 0 ] || { echo "cluster-test: run as root (the daemons run as root here)" >&2; exit 2; }

# --- Private state and cleanup -----------------------------------------------
T=$(mktemp -d /tmp/ridesweep-slurm.XXXXXX)
chmod 755 "$T" # munged wants its socket's directories searchable by all
CONF=$T/etc/slurm.conf
export SLURM_CONF=$CONF
MUNGE_SOCK=$T/run/munge.sock
mkdir -p "$T/etc" "$T/run" "$T/munge" "$T/log" "$T/ctld" "$T/spool" "$T/dev"
chmod 700 "$T/munge"
declare -A DAEMON # name -> pid (started in the foreground, in the background)

# Processes of jobs of this cluster: slurmstepd and the job's own processes
# carry SLURM_CONF=$CONF; the job's also SLURM_JOB_ID.
job_procs() {
    local e p
    for e in /proc/[0-9]*/environ; do
        p=${e#/proc/}
        p=${p%/environ}
        grep -qzxF "SLURM_CONF=$CONF" "$e" 2>/dev/null || continue
        if grep -qzE '^SLURM_JOB_ID=' "$e" 2>/dev/null \
            || [[ "$(tr '\0' ' ' <"/proc/$p/cmdline" 2>/dev/null)" == slurmstepd* ]]; then
            echo "$p"
        fi
    done
}

stop_pid() { # NAME PID: TERM, up to 10 s, then KILL
    local i
    kill -0 "$2" 2>/dev/null || return 0
    kill -TERM "$2" 2>/dev/null || true
    for i in $(seq 50); do
        kill -0 "$2" 2>/dev/null || { wait "$2" 2>/dev/null || true; return 0; }
        sleep 0.2
    done
    say "$1 (pid $2) ignored SIGTERM: SIGKILL"
    kill -KILL "$2" 2>/dev/null || true
    wait "$2" 2>/dev/null || true
}

show_logs() {
    local f
    for f in "$T"/log/*.log "$T"/log/*.stderr "$T"/run*/ridesweep-*.log; do
        [ -s "$f" ] || continue
        # A daemon's stderr repeats its log file; show it when there is no log.
        [[ $f != *.stderr ]] || [ ! -s "${f%.stderr}.log" ] || continue
        echo "----- ${f#"$T"/} (last 40 lines)"
        tail -n 40 "$f"
    done
    echo "-----"
}

cleanup() {
    local rc=$? i p left
    trap - EXIT INT TERM
    set +e
    if [ "$rc" != 0 ]; then
        say "FAILED (exit $rc) after ${SECONDS}s; logs:"
        show_logs
    fi
    if [ -n "${DAEMON[slurmctld]:-}" ] && kill -0 "${DAEMON[slurmctld]}" 2>/dev/null; then
        scancel --quiet --user=root 2>/dev/null
        for i in $(seq 40); do
            [ -z "$(squeue -h -o %i 2>/dev/null)" ] && break
            sleep 0.5
        done
    fi
    mapfile -t left < <(job_procs)
    if [ ${#left[@]} -gt 0 ]; then
        say "killing left-over job processes: ${left[*]}"
        kill -KILL "${left[@]}" 2>/dev/null
    fi
    for p in slurmd slurmctld munged; do
        [ -z "${DAEMON[$p]:-}" ] || stop_pid "$p" "${DAEMON[$p]}"
    done
    for p in slurmd slurmctld munged; do
        if [ -n "${DAEMON[$p]:-}" ] && kill -0 "${DAEMON[$p]}" 2>/dev/null; then
            say "could not stop $p (pid ${DAEMON[$p]})"
            rc=1
        fi
    done
    if [ -n "$(job_procs)" ]; then
        say "job processes remain: $(job_procs)"
        rc=1
    fi
    if [ "${RIDESWEEP_SLURM_KEEP:-0}" = 1 ]; then
        say "kept $T"
    else
        rm -rf "$T"
    fi
    exit "$rc"
}
trap cleanup EXIT
trap 'exit 130' INT
trap 'exit 143' TERM

fail() {
    echo "cluster-test: FAIL: $*" >&2
    exit 1
}

# --- Configuration -----------------------------------------------------------
HOST=$(hostname -s)
# The node as slurmd sees it (CPUs, sockets, cores, threads, RealMemory), so
# that it registers without being drained for a mismatch.
NODE=$(slurmd -C | sed -n '1s/^NodeName=[^ ]*//p')
[ -n "$NODE" ] || fail "slurmd -C printed no node line"
CPUS=$(sed -n 's/.*CPUs=\([0-9]*\).*/\1/p' <<<"$NODE")
read -r CTLD_PORT SLURMD_PORT < <(python3 -c '
import socket
s = [socket.socket() for _ in range(2)]
for x in s: x.bind(("127.0.0.1", 0))
print(*(x.getsockname()[1] for x in s))')

GPUS=$((CPUS < 4 ? CPUS : 4))
if [ "${RIDESWEEP_SLURM_GPUS:-fake}" = fake ]; then
    for i in $(seq 0 $((GPUS - 1))); do
        mknod "$T/dev/gpu$i" c 1 3 2>/dev/null || { GPUS=0; break; }
    done
else
    GPUS=0
fi
SBATCH_OPTS="--cpus-per-task=1"
GRES_CONF=
if [ "$GPUS" -gt 0 ]; then
    NODE="$NODE Gres=gpu:$GPUS"
    GRES_CONF="GresTypes=gpu"
    echo "NodeName=$HOST Name=gpu File=$T/dev/gpu[0-$((GPUS - 1))]" >"$T/etc/gres.conf"
    say "node $HOST:$NODE (fake GPUs: the array's --gpus-per-task=1 is scheduled)"
else
    SBATCH_OPTS="$SBATCH_OPTS --gpus-per-task=0"
    say "node $HOST:$NODE (no GPUs: submitting with --gpus-per-task=0)"
fi

cat >"$CONF" <<EOF
# One-node test cluster of tests/slurm/cluster-test.sh (temporary).
ClusterName=ridesweep-test
SlurmctldHost=$HOST(127.0.0.1)
SlurmctldPort=$CTLD_PORT
SlurmdPort=$SLURMD_PORT
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
AuthInfo=socket=$MUNGE_SOCK
StateSaveLocation=$T/ctld
SlurmdSpoolDir=$T/spool
SlurmctldPidFile=$T/run/slurmctld.pid
SlurmdPidFile=$T/run/slurmd.pid
SlurmctldLogFile=$T/log/slurmctld.log
SlurmdLogFile=$T/log/slurmd.log
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
MpiDefault=none
MailProg=/bin/true
ReturnToService=2
KillWait=5
MinJobAge=3600
$GRES_CONF
NodeName=$HOST$NODE NodeAddr=127.0.0.1 State=UNKNOWN
PartitionName=test Nodes=$HOST Default=YES MaxTime=INFINITE State=UP
EOF

# --- Daemons -------------------------------------------------------------------
# Each runs in the foreground (-F / -D) as a background job of this shell, so
# that $! is the daemon itself.
mungekey --create --keyfile="$T/munge/munge.key" >/dev/null 2>&1 \
    || dd if=/dev/urandom of="$T/munge/munge.key" bs=1024 count=1 status=none
chmod 400 "$T/munge/munge.key"
munged -F --socket="$MUNGE_SOCK" --key-file="$T/munge/munge.key" \
    --pid-file="$T/run/munged.pid" --log-file="$T/log/munged.log" \
    --seed-file="$T/munge/seed" >"$T/log/munged.stderr" 2>&1 &
DAEMON[munged]=$!
for i in $(seq $((START_WAIT * 5))); do
    [ -S "$MUNGE_SOCK" ] && break
    kill -0 "${DAEMON[munged]}" 2>/dev/null || fail "munged exited"
    sleep 0.2
done
munge -n -S "$MUNGE_SOCK" | unmunge -S "$MUNGE_SOCK" >/dev/null \
    || fail "munge does not round-trip a credential"

slurmctld -D -f "$CONF" >"$T/log/slurmctld.stderr" 2>&1 &
DAEMON[slurmctld]=$!
slurmd -D -f "$CONF" >"$T/log/slurmd.stderr" 2>&1 &
DAEMON[slurmd]=$!

alive() {
    local p
    for p in munged slurmctld slurmd; do
        kill -0 "${DAEMON[$p]}" 2>/dev/null || fail "$p (pid ${DAEMON[$p]}) exited"
    done
}

state=
for i in $(seq $((START_WAIT * 2))); do
    alive
    state=$(sinfo -h -n "$HOST" -o %T 2>/dev/null || true)
    [ "$state" = idle ] && break
    sleep 0.5
done
[ "$state" = idle ] || fail "node $HOST not idle after ${START_WAIT}s (state: '${state:-none}')"
say "Slurm $(sinfo --version | awk '{print $2}') up: node $HOST idle after ${SECONDS}s"

# --- Helpers -----------------------------------------------------------------
# "JOBID_TASK STATE REASON" of the given job ids (pending arrays appear as
# JOBID_[a-b]).
jobs_of() { squeue -h -t all -j "$1" -o '%i %T %r' 2>/dev/null; }

# Wait until none of the jobs is pending, running or completing.
wait_done() { # IDS WHAT
    local i s
    for i in $(seq $((JOB_WAIT * 2))); do
        alive
        s=$(jobs_of "$1")
        grep -qE ' (PENDING|CONFIGURING|RUNNING|COMPLETING|SUSPENDED|REQUEUED|REQUEUE_HOLD|REQUEUE_FED|RESIZING|SIGNALING|STAGE_OUT) ' <<<"$s" || return 0
        sleep 0.5
    done
    fail "$2: jobs $1 not done after ${JOB_WAIT}s:
$s"
}

# Submit with the array script from directory DIR; sets JID (array), MID (merge).
submit() { # DIR SWEEP [ENV=VALUE...]
    local dir=$1 sweep=$2 line
    shift 2
    mkdir -p "$dir"
    line=$(cd "$dir" && env BACKEND=cpu PRECISION=f64 RIDESWEEP="$BIN" \
        RIDESWEEP_SBATCH_OPTS="$SBATCH_OPTS" "$@" "$ARRAY" "$sweep" 4 out)
    say "${dir#"$T"/}: $line"
    JID=$(sed -n 's/.* as job \([0-9]*\) and .*/\1/p' <<<"$line")
    MID=$(sed -n 's/.* as job \([0-9]*\)$/\1/p' <<<"$line")
    if [ -z "$JID" ] || [ -z "$MID" ]; then
        fail "could not read the job ids from: $line"
    fi
}

# Every array task and the merge completed.
all_completed() { # IDS WHAT
    local s
    s=$(jobs_of "$1")
    if grep -vq ' COMPLETED ' <<<"$s"; then
        fail "$2: not every job completed:
$s"
    fi
}

# REF (a single run) and OUT (the merge, beside its shards/) hold the same
# files, byte for byte; summary.json line by line without the run-dependent keys.
compare() { # REF OUT WHAT
    python3 - "$1" "$2" "$3" <<'PY'
import json, os, sys
ref, out, what = sys.argv[1:]
timing = ("elapsed_s", "points_per_s", "adapter")
names = lambda d: sorted(n for n in os.listdir(d) if n != "shards")
a, b = names(ref), names(out)
if a != b:
    sys.exit(f"cluster-test: FAIL: {what}: files differ: only in the single run "
             f"{sorted(set(a) - set(b))}, only in the merge {sorted(set(b) - set(a))}")
if not any(n.startswith("points.") for n in a):
    sys.exit(f"cluster-test: FAIL: {what}: no points file in {ref}")
for n in a:
    x = open(os.path.join(ref, n), "rb").read()
    y = open(os.path.join(out, n), "rb").read()
    if n == "summary.json":
        keep = lambda t: [l for l in t.decode().splitlines()
                          if not any(l.lstrip().startswith(f'"{k}"') for k in timing)]
        if keep(x) != keep(y):
            sys.exit(f"cluster-test: FAIL: {what}: {out}/summary.json differs from "
                     f"the single run beyond {', '.join(timing)}")
        if json.loads(y)["interrupted"] is not False:
            sys.exit(f"cluster-test: FAIL: {what}: the merge says interrupted")
    elif x != y:
        sys.exit(f"cluster-test: FAIL: {what}: {out}/{n} differs from the single run")
print(f"cluster-test: {what}: the merge equals the single run: {len(a)} files byte "
      f"for byte (summary.json without {', '.join(timing)})")
PY
}

chunks_in() { find "$1/checkpoint" -maxdepth 1 -name 'chunk-*.bin' 2>/dev/null | wc -l; }

# "DONE TOTAL" chunks of a shard, from its checkpoint/progress.json.
progress() {
    python3 -c '
import json, sys
try:
    p = json.load(open(sys.argv[1] + "/checkpoint/progress.json"))
    print(p["chunks_done"], p["chunks"])
except (OSError, ValueError, KeyError):
    print(0, 0)' "$1"
}

# --- Part 1: four shards and the merge equal a single run --------------------
# The single runs write "out" under their own directory, as the array's merge
# does, from the same sweep file path: even the paths in summary.json agree.
for s in grid:"$GRID" mc:"$MC"; do
    mkdir -p "$T/ref-${s%%:*}"
    (cd "$T/ref-${s%%:*}" && "$BIN" sweep "${s#*:}" --out out --backend cpu --precision f64 \
        >"$T/log/ref-${s%%:*}.log" 2>&1) || { cat "$T/log/ref-${s%%:*}.log"; fail "single run of ${s#*:}"; }
done
say "single runs done (${SECONDS}s)"

submit "$T/run-grid" "$GRID" CHUNK_POINTS=384
wait_done "$JID,$MID" "grid"
all_completed "$JID,$MID" "grid"
for k in 1 2 3 4; do
    n=$(chunks_in "$T/run-grid/out/shards/$k")
    [ "$n" -ge 2 ] || fail "grid: shard $k holds $n chunks (want >= 2)"
done
if [ "$GPUS" -gt 0 ]; then
    tres=$(scontrol show job "${JID}_1" | grep -o 'TresPerTask=[^ ]*' || true)
    [ "$tres" = "TresPerTask=gres:gpu:1" ] || fail "grid: task 1 ran with '${tres:-no TresPerTask}', not one GPU"
    say "grid: each task held one (fake) GPU ($tres)"
fi
compare "$T/ref-grid/out" "$T/run-grid/out" "grid, 4 shards of 2 chunks"

# --- Part 2: cancel one task mid-run, resubmit it, merge ---------------------
# One thread per task, small chunks: a shard takes seconds on any machine and
# checkpoints its first chunk at once.
K=3
submit "$T/run-mc" "$MC" CHUNK_POINTS=1000 RAYON_NUM_THREADS=1
SHARD=$T/run-mc/out/shards/$K
caught=
for i in $(seq $((JOB_WAIT * 20))); do
    st=$(jobs_of "${JID}_$K" | awk '{print $2}')
    read -r ndone total < <(progress "$SHARD")
    if [ "$st" = RUNNING ] && [ "$ndone" -ge 1 ] && [ "$ndone" -lt "$total" ]; then
        scancel "${JID}_$K"
        caught="$ndone of $total"
        break
    fi
    case $st in COMPLETED | FAILED | CANCELLED | TIMEOUT | NODE_FAIL | OUT_OF_MEMORY)
        fail "mc: task $K ended ($st, $ndone of $total chunks) before it could be cancelled mid-run" ;;
    esac
    alive
    sleep 0.05
done
[ -n "$caught" ] || fail "mc: task $K never ran (${JOB_WAIT}s)"
say "mc: cancelled task ${JID}_$K with scancel after it had checkpointed $caught chunks"
wait_done "$JID" "mc array"
s=$(jobs_of "$JID")
grep -q "^${JID}_$K CANCELLED " <<<"$s" || fail "mc: task $K not CANCELLED:
$s"
for k in 1 2 4; do
    grep -q "^${JID}_$k COMPLETED " <<<"$s" || fail "mc: task $k did not complete:
$s"
done
read -r ndone total < <(progress "$SHARD")
[ "$ndone" -lt "$total" ] || fail "mc: the cancelled shard is complete ($ndone of $total chunks)"
# The merge depends on the whole array (afterok): it must stay pending, and
# once the scheduler has looked at it again (within its sched_interval, 60 s)
# say that its dependency can never be satisfied.
for i in $(seq 150); do
    m=$(jobs_of "$MID")
    grep -q "^$MID PENDING " <<<"$m" || fail "mc: the merge should wait on the cancelled task, but: $m"
    grep -q " DependencyNeverSatisfied" <<<"$m" && break
    sleep 0.5
done
grep -q " DependencyNeverSatisfied" <<<"$m" \
    || fail "mc: the merge is not marked DependencyNeverSatisfied after 75 s: $m"
if [ -e "$T/run-mc/out/points.npy" ] || [ -e "$T/run-mc/ridesweep-$MID-merge.log" ]; then
    fail "mc: the merge ran although a shard was cancelled"
fi
say "mc: merge $MID held back (${m#* }); shard $K has $ndone of $total chunks"
scancel "$MID"
# The chunks checkpointed before the cancel must be kept, not recomputed.
before=$(cd "$SHARD/checkpoint" && stat -c '%n %i %Y' chunk-*.bin)

FIRST=$JID
submit "$T/run-mc" "$MC" CHUNK_POINTS=1000 RAYON_NUM_THREADS=1 TASKS=$K
wait_done "$JID,$MID" "mc resubmission"
all_completed "$JID,$MID" "mc resubmission"
after=$(cd "$SHARD/checkpoint" && stat -c '%n %i %Y' chunk-*.bin)
kept=$(comm -12 <(sort <<<"$before") <(sort <<<"$after") | wc -l)
[ "$kept" -eq "$(wc -l <<<"$before")" ] \
    || fail "mc: the resumed task rewrote chunks it had before the cancel"
read -r ndone total < <(progress "$SHARD")
[ "$ndone" = "$total" ] || fail "mc: resumed shard $K has $ndone of $total chunks"
say "mc: resubmitted task $K (job $JID after $FIRST) resumed: kept its $kept chunks, computed the other $((total - kept))"
compare "$T/ref-mc/out" "$T/run-mc/out" "mc, task $K cancelled and resumed"

say "PASS in ${SECONDS}s"

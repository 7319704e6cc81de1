#!/usr/bin/env bash
# Start a local Ray cluster on this machine, loopback only: one head node that runs no
# tasks (--num-cpus=0: it hosts the GCS, the dashboard / job server and job drivers)
# and N worker nodes with 1 CPU each, every node on 127.0.0.1.
#
#   cluster/start-local.sh            # head on 127.0.0.1:6390, dashboard 127.0.0.1:8265
#   cluster/stop-local.sh             # stops exactly this cluster
#
# Environment (defaults in brackets):
#   BGES_HEAD_PORT           GCS port of the head node                         [6390]
#   BGES_DASHBOARD_PORT      dashboard and job-submission port (127.0.0.1)     [8265]
#   BGES_CLIENT_PORT         Ray Client (ray://) server port of the head node  [10001]
#   BGES_NUM_WORKER_NODES    worker nodes to start                                 [2]
#   BGES_CPUS_PER_NODE       CPUs each worker node advertises                      [1]
#   BGES_CLUSTER_DIR         this cluster's folder: Ray's --temp-dir (logs,
#                            sockets, session files) and the recorded process
#                            sessions that stop-local.sh uses     [/tmp/bges-cluster]
#   BGES_START_TIMEOUT       seconds to wait for all nodes to be alive            [90]
#   RAY                      the ray executable                  [ray on the PATH]
#
# Why a temp dir of its own: every `ray start` / `ray.init()` on a machine shares
# /tmp/ray by default, and `ray.init()` without an address would find this cluster
# there (/tmp/ray/ray_current_cluster). With --temp-dir the cluster's address file,
# logs and sockets live under $BGES_CLUSTER_DIR/ray and do not collide with a test
# session's own `ray.init()`. Keep the folder path short: Ray puts Unix sockets in it
# (limit ~107 characters per socket path).
#
# Each `ray start` runs in a new process session (setsid); the session id is recorded
# in $BGES_CLUSTER_DIR/sessions. All daemons a `ray start` launches (gcs_server, raylet,
# dashboard, agents, log monitor) and the worker processes the raylet forks stay in that
# session, so stop-local.sh can stop exactly these processes and no other Ray on the
# machine (unlike `ray stop`, which stops every Ray process of the user).
#
# Network: every node gets --node-ip-address=127.0.0.1 and the dashboard binds 127.0.0.1.
# Note that Ray 2.x on Linux still registers the nodes under the machine's primary
# address (it never advertises a loopback address) and its gRPC servers listen on all
# interfaces; traffic between the nodes stays inside this machine, and Ray's token
# authentication (below) guards the listeners.
#
# The dashboard agents' HTTP ports are chosen by the OS (--dashboard-agent-listen-port=0):
# the fixed default (52365) is shared by every Ray on the machine, and a node whose agent
# loses that race cannot run submitted jobs.
set -euo pipefail

HEAD_PORT="${BGES_HEAD_PORT:-6390}"
DASHBOARD_PORT="${BGES_DASHBOARD_PORT:-8265}"
CLIENT_PORT="${BGES_CLIENT_PORT:-10001}"
NUM_WORKERS="${BGES_NUM_WORKER_NODES:-2}"
CPUS_PER_NODE="${BGES_CPUS_PER_NODE:-1}"
CLUSTER_DIR="${BGES_CLUSTER_DIR:-/tmp/bges-cluster}"
START_TIMEOUT="${BGES_START_TIMEOUT:-90}"
RAY="${RAY:-ray}"
IP=127.0.0.1  # dashboard / job submission
# The nodes' own address. Ray 2.x on Linux replaces 127.0.0.1 (and "localhost") given as
# --node-ip-address by the machine's primary address, so its internal traffic would go to
# that address instead of loopback; any other 127.x.y.z is kept as given and still routes
# over the loopback device. Hence 127.0.0.2 by default.
NODE_IP="${BGES_NODE_IP:-127.0.0.2}"

export RAY_USAGE_STATS_ENABLED=0
# a RAY_ADDRESS inherited from the caller must not redirect the `ray` commands below
unset RAY_ADDRESS

die() {
    echo "start-local.sh: error: $*" >&2
    exit 1
}

for v in HEAD_PORT DASHBOARD_PORT CLIENT_PORT NUM_WORKERS CPUS_PER_NODE START_TIMEOUT; do
    [[ "${!v}" =~ ^[0-9]+$ ]] || die "$v must be a non-negative integer, got '${!v}'"
done
command -v "$RAY" >/dev/null || die "'$RAY' not found; activate the virtualenv with ray[default]"
command -v setsid >/dev/null || die "setsid (util-linux) is needed"

mkdir -p "$CLUSTER_DIR"
CLUSTER_DIR="$(cd "$CLUSTER_DIR" && pwd)"
SESSIONS="$CLUSTER_DIR/sessions"
TEMP_DIR="$CLUSTER_DIR/ray"
LOG="$CLUSTER_DIR/start.log"
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"

# refuse to start twice into the same folder (gcs_server, raylet and the log monitor
# name the temp dir on their command lines)
if grep -qlaF -- "=$TEMP_DIR/" /proc/[0-9]*/cmdline 2>/dev/null; then
    die "a cluster from $CLUSTER_DIR is still running; run cluster/stop-local.sh first"
fi
: >"$SESSIONS"
: >"$LOG"

# Token authentication (Ray's default): every node, driver and client needs the same
# token. Use the caller's RAY_AUTH_TOKEN / RAY_AUTH_TOKEN_PATH if set (a missing token
# file is created), else a token file of this cluster. RAY_AUTH_MODE=disabled turns
# authentication off (then clients need RAY_AUTH_MODE=disabled as well).
TOKEN_NOTE=""
if [[ "${RAY_AUTH_MODE:-token}" != "disabled" && -z "${RAY_AUTH_TOKEN:-}" ]]; then
    if [[ -z "${RAY_AUTH_TOKEN_PATH:-}" ]]; then
        export RAY_AUTH_TOKEN_PATH="$CLUSTER_DIR/auth_token"
        TOKEN_NOTE="export RAY_AUTH_TOKEN_PATH=$RAY_AUTH_TOKEN_PATH"
    fi
    if [[ ! -s "$RAY_AUTH_TOKEN_PATH" ]]; then
        mkdir -p "$(dirname "$RAY_AUTH_TOKEN_PATH")"
        (umask 077 && od -An -tx1 -N32 /dev/urandom | tr -d ' \n' >"$RAY_AUTH_TOKEN_PATH")
    fi
fi

# refuse ports that are taken (bash's /dev/tcp: a connect that succeeds means in use)
for port in "$HEAD_PORT" "$DASHBOARD_PORT" "$CLIENT_PORT"; do
    if (exec 3<>"/dev/tcp/$IP/$port") 2>/dev/null; then
        die "port $port on $IP is in use (set BGES_HEAD_PORT / BGES_DASHBOARD_PORT / BGES_CLIENT_PORT)"
    fi
done

# start_node NAME ARGS...: one `ray start` in a new session whose id is recorded
start_node() {
    local name="$1"
    shift
    echo "== $name: $RAY start $*" >>"$LOG"
    # bash becomes the session leader (its pid is the session id), records it, then
    # execs ray start (bounded by timeout); --wait makes setsid return its exit status.
    if ! setsid --wait bash -c 'echo "$1 $$" >>"$2"; shift 2; exec "$@"' _ \
        "$name" "$SESSIONS" timeout "$START_TIMEOUT" "$RAY" start "$@" \
        >>"$LOG" 2>&1 </dev/null; then
        tail -n 30 "$LOG" >&2
        BGES_CLUSTER_DIR="$CLUSTER_DIR" "$HERE/stop-local.sh" >&2 || true
        die "'ray start' for the $name failed (log: $LOG)"
    fi
}

# --disable-usage-stats is the flag form of RAY_USAGE_STATS_ENABLED=0
common=(--node-ip-address="$NODE_IP" --temp-dir="$TEMP_DIR" --disable-usage-stats
        --dashboard-agent-listen-port=0)

start_node head --head --port="$HEAD_PORT" --num-cpus=0 --num-gpus=0 \
    --include-dashboard=true --dashboard-host="$IP" --dashboard-port="$DASHBOARD_PORT" \
    --ray-client-server-port="$CLIENT_PORT" "${common[@]}"
for ((i = 1; i <= NUM_WORKERS; i++)); do
    start_node "worker-$i" --address="$NODE_IP:$HEAD_PORT" --num-cpus="$CPUS_PER_NODE" \
        --num-gpus=0 "${common[@]}"
done

# wait until the GCS reports all nodes alive and the job server answers
want=$((NUM_WORKERS + 1))
deadline=$((SECONDS + START_TIMEOUT))
alive=0
while :; do
    nodes="$("$RAY" list nodes --address="http://$IP:$DASHBOARD_PORT" --format=json \
        --filter="state=ALIVE" --limit=1000 2>/dev/null || true)"
    alive="$(grep -o "\"node_id\"" <<<"$nodes" | wc -l)"
    if [[ "$alive" -ge "$want" ]] &&
        "$RAY" job list --address="http://$IP:$DASHBOARD_PORT" >/dev/null 2>&1; then
        break
    fi
    if ((SECONDS >= deadline)); then
        BGES_CLUSTER_DIR="$CLUSTER_DIR" "$HERE/stop-local.sh" >&2 || true
        die "only $alive of $want nodes alive after ${START_TIMEOUT}s (log: $LOG, Ray logs: $TEMP_DIR/session_latest/logs)"
    fi
    sleep 1
done

node_ip="$(grep -o '"node_ip": "[^"]*"' <<<"$nodes" | head -n 1 | cut -d '"' -f 4)"
echo "Local Ray cluster up: $want nodes (head with 0 CPUs + $NUM_WORKERS worker nodes x $CPUS_PER_NODE CPU)"
echo "  started with --node-ip-address=$NODE_IP; Ray registered the nodes as ${node_ip:-?}"
echo "  GCS address:        $NODE_IP:$HEAD_PORT        (ray.init(address=...), RAY_ADDRESS)"
echo "  dashboard/jobs:     http://$IP:$DASHBOARD_PORT"
echo "  submit a job:       ray job submit --address http://$IP:$DASHBOARD_PORT --runtime-env cluster/runtime_env.yaml --working-dir . -- bges-train ..."
if [[ -n "$TOKEN_NOTE" ]]; then
    echo "  auth token:         clients (ray job submit, ray.init) need: $TOKEN_NOTE"
fi
echo "  stop:               BGES_CLUSTER_DIR=$CLUSTER_DIR cluster/stop-local.sh"

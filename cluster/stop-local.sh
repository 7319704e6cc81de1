#!/usr/bin/env bash
# Stop the local Ray cluster that cluster/start-local.sh started from $BGES_CLUSTER_DIR
# [/tmp/bges-cluster], and nothing else.
#
#   cluster/stop-local.sh          # only this cluster's processes
#   cluster/stop-local.sh --all    # `ray stop --force`: EVERY Ray process of this user
#                                  # on this machine (other clusters, test sessions too)
#
# How: start-local.sh runs each `ray start` in a new process session and records
# "<node> <session id>" in $BGES_CLUSTER_DIR/sessions. Every daemon of a node
# (gcs_server, raylet, dashboard, agents, monitors) and every worker process its raylet
# forks stays in that session, so the session ids name exactly this cluster's processes.
# Nodes are stopped in reverse start order with SIGTERM (worker nodes first, then the
# head, whose GCS goes last: a raylet or dashboard whose GCS is already gone waits for it
# before exiting), each given up to BGES_STOP_GRACE seconds [10]; whatever is still alive
# then gets SIGKILL. Job drivers started by `ray job submit` run in sessions of their own,
# but Ray fate-shares them with their job supervisor (a worker of the head node): they are
# killed within about a second of it. Logs stay in $BGES_CLUSTER_DIR/ray.
set -euo pipefail

CLUSTER_DIR="${BGES_CLUSTER_DIR:-/tmp/bges-cluster}"
CLUSTER_DIR="$(cd "$CLUSTER_DIR" 2>/dev/null && pwd || echo "$CLUSTER_DIR")"
GRACE="${BGES_STOP_GRACE:-10}"
SESSIONS="$CLUSTER_DIR/sessions"

if [[ "${1:-}" == "--all" ]]; then
    echo "stop-local.sh: ray stop --force (all Ray processes of $(id -un) on this machine)"
    timeout 60 "${RAY:-ray}" stop --force
    rm -f "$SESSIONS"
    exit 0
elif [[ $# -gt 0 ]]; then
    echo "usage: $0 [--all]" >&2
    exit 2
fi

if [[ ! -s "$SESSIONS" ]]; then
    echo "stop-local.sh: no cluster recorded in $CLUSTER_DIR (nothing to stop)"
    exit 0
fi

# members SIDS [gcs|rest|all]: pids of live processes (not zombies, never this script)
# in the given sessions; "gcs" only the GCS servers, "rest" all but them
members() {
    ps -e -o pid=,sid=,stat=,comm= |
        awk -v sids="$1" -v what="${2:-all}" -v self="$$" '
            BEGIN { n = split(sids, a, " "); for (i = 1; i <= n; i++) want[a[i]] = 1 }
            ($2 in want) && $1 != self && $3 !~ /^Z/ {
                if (what == "all" || (what == "gcs") == ($4 == "gcs_server")) print $1
            }'
}

# term_wait SIDS WHAT: SIGTERM those processes, wait up to GRACE seconds for them to exit
term_wait() {
    local pids
    pids="$(members "$1" "$2")"
    [[ -z "$pids" ]] && return 0
    # shellcheck disable=SC2086
    kill -TERM $pids 2>/dev/null || true
    local deadline=$((SECONDS + GRACE))
    while [[ -n "$(members "$1" "$2")" ]] && ((SECONDS < deadline)); do
        sleep 0.25
    done
}

# A recorded session counts only while one of its processes still names this cluster's
# temp dir on its command line (gcs_server, raylet, log monitor do): a session id is a pid,
# and after a reboot or a crash it may belong to some unrelated process.
ours() {
    local pid
    for pid in $(members "$1"); do
        grep -qaF -- "=$CLUSTER_DIR/ray/" "/proc/$pid/cmdline" 2>/dev/null && return 0
    done
    return 1
}
all_sids=""
while read -r _name sid; do
    if ours "$sid"; then all_sids+="$sid "; fi
done <"$SESSIONS"
count="$(members "$all_sids" | wc -l)"
if ((count == 0)); then
    echo "stop-local.sh: the cluster in $CLUSTER_DIR is not running"
    rm -f "$SESSIONS"
    exit 0
fi
echo "stop-local.sh: stopping $count processes of the cluster in $CLUSTER_DIR"

# reverse start order: last worker node first, head node last
tac "$SESSIONS" | while read -r name sid; do
    [[ " $all_sids " == *" $sid "* ]] || continue
    term_wait "$sid" rest
    term_wait "$sid" gcs
    left="$(members "$sid" | wc -l)"
    ((left == 0)) || echo "stop-local.sh: $name: $left processes ignored SIGTERM for ${GRACE}s"
done

left="$(members "$all_sids")"
if [[ -n "$left" ]]; then
    names="$(ps -o comm= -p "$(tr '\n' ',' <<<"$left" | sed 's/,*$//')" 2>/dev/null |
        sort | uniq -c | awk '{printf "%s%s x%s", sep, $2, $1; sep = ", "}')" || true
    echo "stop-local.sh: SIGKILL to $(wc -l <<<"$left") processes: $names"
    # shellcheck disable=SC2086
    kill -KILL $left 2>/dev/null || true
    for _ in $(seq 20); do
        [[ -z "$(members "$all_sids")" ]] && break
        sleep 0.25
    done
fi
left="$(members "$all_sids")"
if [[ -n "$left" ]]; then
    echo "stop-local.sh: error: processes still alive: $(tr '\n' ' ' <<<"$left")" >&2
    exit 1
fi
rm -f "$SESSIONS"
echo "stop-local.sh: stopped"

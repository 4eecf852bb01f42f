#!/usr/bin/env bash
# A two-node Ray cluster on this one machine, standing in for two machines: a head node and a
# worker node (each one CPU, their own ports, on 127.0.0.1 only: scripts/ray_loopback.py), then scripts/train_rllib.py
# connected with --address and 2 EnvRunners, one on each node. train.txt lists the node each
# EnvRunner ran on and the env steps it sampled. On real machines run the same `ray start`
# lines there (the head's address instead of 127.0.0.1) and add --ship-code, or install
# granular-env on every node.
#
#   scripts/ray_two_nodes.sh [TIMESTEPS] [RUN_DIR] [train_rllib.py options, e.g. --ship-code]
#                                                       (default 8192 runs/ray-two-nodes)
#
# Both `ray start --block` processes are this script's children and are stopped by their
# process ids when it exits (no `ray stop`, which would end every Ray on the machine).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
RAY="$PY scripts/ray_loopback.py"  # `ray`, kept on 127.0.0.1
TIMESTEPS=${1:-8192}
RUN_DIR=${2:-runs/ray-two-nodes}
HEAD_PORT=${HEAD_PORT:-6390}
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"
export RAY_USAGE_STATS_ENABLED=0

pids=()
cleanup() { for pid in "${pids[@]}"; do kill "$pid" 2>/dev/null || true; done; wait 2>/dev/null || true; }
trap cleanup EXIT

$RAY start --head --block --node-ip-address=127.0.0.1 --port="$HEAD_PORT" --num-cpus=1 \
    --include-dashboard=false --node-manager-port=6391 --object-manager-port=6392 \
    --runtime-env-agent-port=6393 --dashboard-agent-grpc-port=6394 --dashboard-agent-listen-port=6395 \
    --metrics-export-port=6396 --min-worker-port=20000 --max-worker-port=20999 > "/tmp/ray-head-$$.log" 2>&1 &
pids+=($!)
for _ in $(seq 60); do $RAY status --address="127.0.0.1:$HEAD_PORT" > /dev/null 2>&1 && break; sleep 1; done
$RAY start --block --address="127.0.0.1:$HEAD_PORT" --node-ip-address=127.0.0.1 --num-cpus=1 \
    --node-manager-port=6401 --object-manager-port=6402 --runtime-env-agent-port=6403 \
    --dashboard-agent-grpc-port=6404 --dashboard-agent-listen-port=6405 --metrics-export-port=6406 \
    --min-worker-port=21000 --max-worker-port=21999 > "/tmp/ray-worker-$$.log" 2>&1 &
pids+=($!)
for _ in $(seq 60); do
    nodes=$("$PY" - "$HEAD_PORT" <<'EOF' 2>/dev/null || echo 0
import sys, ray
from agents.rllib import use_loopback_only
use_loopback_only()
ray.init(address=f"127.0.0.1:{sys.argv[1]}", log_to_driver=False, configure_logging=False)
print(sum(1 for n in ray.nodes() if n["Alive"] and n["NodeManagerAddress"] == "127.0.0.1"))
EOF
)
    [ "$nodes" = "2" ] && break
    sleep 2
done
echo "ray cluster: $nodes nodes alive at 127.0.0.1:$HEAD_PORT"
"$PY" scripts/train_rllib.py --task gather --address "127.0.0.1:$HEAD_PORT" --num-env-runners 2 \
    --num-envs-per-env-runner 16 --timesteps "$TIMESTEPS" --eval-episodes 10 --no-video --run-dir "$RUN_DIR" --quiet "${@:3}"

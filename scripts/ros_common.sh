# Shared by scripts/demo_ros.sh and scripts/bench_ros.sh (sourced, not run): the workspace, the
# default model, a private roscore and the node, each started process stopped by PID on exit.
# Expects ROOT and, before ros_start_node, MODEL, SAMPLES and WORKERS; uses TMP for logs.

# Builds if needed, sources the workspace, sets WS and BIN.
ros_workspace() {
  WS="${BAYES_STEREO_WS:-$ROOT/build/.ws}"
  export BAYES_STEREO_WS="$WS"
  "$ROOT/scripts/build.sh"
  set +u  # the catkin / ROS env hooks read unset variables
  # shellcheck disable=SC1091
  source "$WS/devel/setup.bash"
  set -u
  BIN="$WS/devel/lib/bayes_stereo"
}

# Sources an already built workspace (build first: scripts/build.sh), sets WS and BIN.
ros_source_workspace() {
  WS="${BAYES_STEREO_WS:-$ROOT/build/.ws}"
  set +u  # the catkin / ROS env hooks read unset variables
  # shellcheck disable=SC1091
  source "$WS/devel/setup.bash"
  set -u
  BIN="$WS/devel/lib/bayes_stereo"
}

# MODEL defaults to the shipped model, else to random weights of the same architecture; NOTE
# then says so. $1: the script's name for the warning.
ros_default_model() {
  NOTE=""
  [ -z "$MODEL" ] || return 0
  if [ -f "$ROOT/models/fast_probabilistic_guided_window3.pt" ]; then
    MODEL="$ROOT/models/fast_probabilistic_guided_window3.pt"
  else
    MODEL="random:probabilistic:fast"
    NOTE="models/fast_probabilistic_guided_window3.pt is not shipped: this run uses UNTRAINED RANDOM WEIGHTS ($MODEL); the images show the pipeline, not depth quality."
    echo "$1: WARNING: $NOTE" >&2
  fi
}

# A scratch folder TMP and an EXIT trap that stops everything in PIDS (newest first) and
# removes TMP. $1: mktemp name prefix.
ros_scratch() {
  TMP="$(mktemp -d "/tmp/$1.XXXXXX")"
  PIDS=()
  trap ros_cleanup EXIT
}
ros_cleanup() {
  for ((i = ${#PIDS[@]} - 1; i >= 0; i--)); do kill -INT "${PIDS[$i]}" 2>/dev/null || true; done
  for pid in "${PIDS[@]}"; do wait "$pid" 2>/dev/null || true; done
  rm -rf "$TMP"
}

# Our own roscore on a free port (this shell's ROS_MASTER_URI points at it).
ros_start_roscore() {
  local port
  port="$(python3 -c 'import socket; s = socket.socket(); s.bind(("", 0)); print(s.getsockname()[1])')"
  export ROS_MASTER_URI="http://localhost:$port" ROS_LOG_DIR="$TMP/log"
  roscore -p "$port" >"$TMP/roscore.log" 2>&1 &
  PIDS+=($!)
  for _ in $(seq 100); do rosparam list >/dev/null 2>&1 && return 0; sleep 0.2; done
  echo "roscore did not start on port $port (log: $TMP/roscore.log)" >&2
  return 1
}

# bayes_stereo_node as /stereo/bayes_stereo with config/default.yaml plus MODEL, SAMPLES,
# WORKERS and the NAME=VALUE words of NODE_PARAMS; sets NODE_PID, logs to $TMP/node.log.
# OMP_WAIT_POLICY: passive unless the caller's environment sets it.
ros_start_node() {
  rosparam load "$ROOT/config/default.yaml" /stereo/bayes_stereo
  rosparam set /stereo/bayes_stereo/model "$MODEL"
  rosparam set /stereo/bayes_stereo/num_samples "$SAMPLES"
  rosparam set /stereo/bayes_stereo/num_workers "$WORKERS"
  local kv
  for kv in ${NODE_PARAMS:-}; do  # NAME=VALUE words, e.g. NODE_PARAMS="uncertainty_mode=propagation"
    rosparam set "/stereo/bayes_stereo/${kv%%=*}" "${kv#*=}"
  done
  # OpenMP's wait policy as bayes_stereo.launch sets it (its omp_wait_policy argument)
  OMP_WAIT_POLICY="${OMP_WAIT_POLICY:-passive}" \
    "$BIN/bayes_stereo_node" __ns:=/stereo __name:=bayes_stereo >"$TMP/node.log" 2>&1 &
  NODE_PID=$!
  PIDS+=($NODE_PID)
}

# The node's last "received N, processed ..." counters line (empty if none was logged).
ros_node_counters() {
  grep -o 'received [0-9]*, processed .*' "$TMP/node.log" | tail -1 || true
}

#!/usr/bin/env bash
# The user's own ROS 2 commands against this project, with a real ROS 2 Jazzy (not part of CI).
#
#   bench/ros2_interop.sh [ROS_SETUP]      # default: $ROS2_SETUP, /opt/ros/jazzy/setup.bash, ~/ros2/install/setup.bash
#
# Builds the packages the way the README tells a ROS 2 user to (a venv over the sourced ROS 2 with
# --system-site-packages, the requirements in it, colcon run from it), then: ros2 run, ros2 node/param,
# ros2 launch with a Ctrl-C (SIGINT to the process group, as a terminal sends it), launched again (the run
# resumes into bag_1, then from a tmux terminal into bag_2, each ended by Ctrl-C), ros2 bag info and
# ros2 bag play of a bag we wrote with a typed ros2 topic echo receiving it, ros2 action list / info /
# send_goal against the policy node (reached; a goal in a wall rejected), and no rmw warnings.
# All DDS traffic stays on loopback (multicast off, the lo interface, peer 127.0.0.1, its own domain).
# Prints PASS/FAIL per check and exits non-zero if any failed; exits 2 when no ROS 2 is found.
set -uo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD

SETUP=${1:-${ROS2_SETUP:-}}
for candidate in "$SETUP" /opt/ros/jazzy/setup.bash "$HOME/ros2/install/setup.bash"; do
    if [ -n "$candidate" ] && [ -f "$candidate" ]; then SETUP=$candidate; break; fi
    SETUP=""
done
if [ -z "$SETUP" ]; then
    echo "no ROS 2 found: give its setup.bash as the first argument or in ROS2_SETUP (checked /opt/ros/jazzy," \
         "~/ros2/install); nothing was run" >&2
    exit 2
fi

WORK=$(mktemp -d /tmp/goid_ros2_interop.XXXXXX)
LOGS=$WORK/logs
mkdir -p "$LOGS"
VENV=${ROS_VENV:-$ROOT/.venv-ros}
FAILED=0
GROUPS_STARTED=()
# Each command under test in a process group of its own (setsid), signalled as a terminal does:
# SIGINT to the whole group. A script has no job control, so `&` alone would share our group.
start_group() { setsid "$@" & GROUPS_STARTED+=($!); }
cleanup() {
    for group in "${GROUPS_STARTED[@]}"; do kill -KILL -- -"$group" 2> /dev/null; done
    ros2 daemon stop > /dev/null 2>&1
}
trap cleanup EXIT
pass() { echo "PASS $*"; }
manifest_iteration() {  # the iteration of a run directory's last complete checkpoint (0: none yet)
    python3 -c 'import json, sys; print(json.load(open(sys.argv[1]))["iteration"])' "$1/checkpoint/manifest.json" 2> /dev/null || echo 0
}
fail() { echo "FAIL $*"; FAILED=1; }

# A clean shell for ROS 2: no project venv on PATH, then ROS 2 and the loopback DDS settings.
export PATH=$(echo "$PATH" | tr ':' '\n' | grep -v -e '/\.venv' -e '/\.pyenv/' | paste -sd:)
unset VIRTUAL_ENV PYTHONPATH
set +u  # ROS 2's setup scripts read unset variables
# shellcheck disable=SC1090
source "$SETUP"
set -u
export RMW_IMPLEMENTATION=rmw_cyclonedds_cpp ROS_DISTRO=${ROS_DISTRO:-jazzy}
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-231}
export CYCLONEDDS_URI='<CycloneDDS><Domain Id="any"><General><Interfaces><NetworkInterface name="lo"/></Interfaces><AllowMulticast>false</AllowMulticast></General><Discovery><ParticipantIndex>auto</ParticipantIndex><MaxAutoParticipantIndex>64</MaxAutoParticipantIndex><Peers><Peer address="127.0.0.1"/></Peers></Discovery></Domain></CycloneDDS>'
echo "ROS 2 from $SETUP, domain $ROS_DOMAIN_ID, logs in $LOGS"

# --- build as the README says -------------------------------------------------------------------
# The venv's Python must be the one ROS 2 runs on (its rclpy, colcon and launch live there).
ROS_PYTHON=$(head -1 "$(command -v ros2)" | sed 's/^#! *//; s/ .*//')
echo "ROS 2's Python: $ROS_PYTHON"
if [ ! -x "$VENV/bin/python" ]; then
    "$ROS_PYTHON" -m venv --system-site-packages "$VENV" || { echo "cannot make $VENV"; exit 1; }
fi
"$VENV/bin/python" -m pip install -q -r requirements.txt > "$LOGS/pip.log" 2>&1 || { cat "$LOGS/pip.log"; exit 1; }
if "$VENV/bin/python" -m colcon build --base-paths . interfaces > "$LOGS/colcon.log" 2>&1; then
    pass "colcon build from the venv ($(tail -1 "$LOGS/colcon.log"))"
else
    fail "colcon build: $(tail -3 "$LOGS/colcon.log")"; exit 1
fi
set +u
# shellcheck disable=SC1091
source install/setup.bash
set -u
SHEBANG=$(head -1 "$(ros2 pkg prefix goid_curriculum)/lib/goid_curriculum/curriculum_node")
[[ $SHEBANG == "#!$VENV/bin/python"* ]] && pass "installed scripts run the venv's python ($SHEBANG)" \
    || fail "installed scripts' shebang is $SHEBANG, not the venv's python"

# --- ros2 run ------------------------------------------------------------------------------------
start_group ros2 run goid_curriculum curriculum_node --ros-args -p generator:=goalgan > "$LOGS/run.log" 2>&1
RUN_PID=$!
NODES=""
for _ in $(seq 30); do NODES=$(ros2 node list 2> "$LOGS/node_list.err"); [[ $NODES == *"/curriculum"* ]] && break; sleep 1; done
[[ $NODES == *"/curriculum"* ]] && pass "ros2 run curriculum_node: ros2 node list shows /curriculum" \
    || fail "ros2 run: /curriculum not in ros2 node list ($(tail -2 "$LOGS/run.log"))"
GENERATOR=$(ros2 param get /curriculum generator 2>&1)
[[ $GENERATOR == *goalgan* ]] && pass "ros2 param get /curriculum generator: $GENERATOR" || fail "ros2 param get: $GENERATOR"
kill -INT -- -"$RUN_PID"; START=$(date +%s.%N)  # the terminal's Ctrl-C: the whole process group
for _ in $(seq 100); do pgrep -g "$RUN_PID" > /dev/null || break; sleep 0.05; done  # the node too, not just ros2 run
wait $RUN_PID; STOPPED=$(awk "BEGIN{printf \"%.2f\", $(date +%s.%N) - $START}")
awk "BEGIN{exit !($STOPPED < 2.5)}" && pass "curriculum_node stopped ${STOPPED}s after SIGINT" \
    || fail "curriculum_node took ${STOPPED}s to stop"

# --- ros2 launch, Ctrl-C after the first complete iteration ----------------------------------------
OUT=$WORK/launch_run
start_group ros2 launch goid_curriculum goid_launch.py env:=point_mass_multipath iterations:=50 out:="$OUT" \
    > "$LOGS/launch.log" 2>&1
LAUNCH_PID=$!
for _ in $(seq 240); do
    [ -f "$OUT/checkpoint/manifest.json" ] && break
    sleep 1
done
if [ -f "$OUT/checkpoint/manifest.json" ]; then
    pass "ros2 launch: a checkpoint after the first iteration"
    sleep 3
    kill -INT -- -"$LAUNCH_PID"; sleep 0.05; kill -INT "$LAUNCH_PID"  # the tty's SIGINT, then launch's own
    START=$(date +%s.%N)
    for _ in $(seq 200); do pgrep -g "$LAUNCH_PID" > /dev/null || break; sleep 0.05; done
    wait $LAUNCH_PID; STOPPED=$(awk "BEGIN{printf \"%.2f\", $(date +%s.%N) - $START}")
    awk "BEGIN{exit !($STOPPED < 4)}" && pass "ros2 launch ended ${STOPPED}s after Ctrl-C" \
        || fail "ros2 launch took ${STOPPED}s after Ctrl-C"
    grep -q "SIGTERM\|SIGKILL" "$LOGS/launch.log" && fail "a node was escalated: $(grep -m2 'SIGTERM\|SIGKILL' "$LOGS/launch.log")" \
        || pass "no node needed SIGTERM or SIGKILL"
    ls "$OUT"/checkpoint/*.tmp > /dev/null 2>&1 && fail "a .tmp checkpoint was left" || pass "no .tmp left in the checkpoint"
    grep -q "not written" "$LOGS/launch.log" && fail "$(grep -m1 'not written' "$LOGS/launch.log")" \
        || pass "the last complete iteration's checkpoint was written"
    BAG=$(dirname "$(find "$OUT" -name metadata.yaml | head -1)")
    [ -f "$BAG/metadata.yaml" ] && pass "the recorder finished its bag ($BAG)" || fail "no metadata.yaml under $OUT"
    [ -f "$OUT/run.json" ] && pass "the launch wrote run.json" || fail "no run.json in $OUT"
    grep -q "process has died" "$LOGS/launch.log" && fail "a node exited non-zero: $(grep -m2 'process has died' "$LOGS/launch.log")" \
        || pass "every node exited 0 after Ctrl-C"
    FIRST_ITERATION=$(manifest_iteration "$OUT")
    # The same launch again continues the run: a second bag, the learner from its checkpoint.
    start_group ros2 launch goid_curriculum goid_launch.py out:="$OUT" iterations:=50 > "$LOGS/relaunch.log" 2>&1
    RELAUNCH_PID=$!
    for _ in $(seq 120); do [ -d "$OUT/bag_1" ] && grep -q "resum" "$LOGS/relaunch.log" && break; sleep 1; done
    [ -d "$OUT/bag_1" ] && grep -q "resum" "$LOGS/relaunch.log" && pass "ros2 launch again: the run resumes into bag_1" \
        || fail "ros2 launch again: $(tail -3 "$LOGS/relaunch.log")"
    for _ in $(seq 240); do [ "$(manifest_iteration "$OUT")" -gt "$FIRST_ITERATION" ] && break; sleep 1; done
    SECOND_ITERATION=$(manifest_iteration "$OUT")
    [ "$SECOND_ITERATION" -gt "$FIRST_ITERATION" ] \
        && pass "the resumed run's checkpoint moves on (iteration $FIRST_ITERATION, then $SECOND_ITERATION)" \
        || fail "the resumed run wrote no later checkpoint than iteration $FIRST_ITERATION"
    kill -INT -- -"$RELAUNCH_PID"; sleep 0.05; kill -INT "$RELAUNCH_PID"; wait $RELAUNCH_PID
    grep -q "process has died" "$LOGS/relaunch.log" && fail "a node exited non-zero: $(grep -m2 'process has died' "$LOGS/relaunch.log")" \
        || pass "every node exited 0 after the second Ctrl-C"
    # From a terminal (a tmux pane: ros2 launch runs interactive) the same Ctrl-C, then a third bag.
    TMUX_SOCKET=goid_interop_$$
    tmux -L "$TMUX_SOCKET" new-session -d -x 200 -y 50 \
        "ros2 launch goid_curriculum goid_launch.py out:='$OUT' iterations:=50 > '$LOGS/tty_launch.log' 2>&1; echo \$? > '$WORK/tty_launch.rc'"
    for _ in $(seq 240); do [ "$(manifest_iteration "$OUT")" -gt "$SECOND_ITERATION" ] && break; sleep 1; done
    tmux -L "$TMUX_SOCKET" send-keys C-c
    for _ in $(seq 200); do [ -f "$WORK/tty_launch.rc" ] && break; sleep 0.05; done
    tmux -L "$TMUX_SOCKET" kill-server 2> /dev/null
    [ -d "$OUT/bag_2" ] && [ "$(manifest_iteration "$OUT")" -gt "$SECOND_ITERATION" ] \
        && pass "ros2 launch from a terminal resumes into bag_2 (checkpoint at iteration $(manifest_iteration "$OUT"))" \
        || fail "ros2 launch from a terminal: $(tail -3 "$LOGS/tty_launch.log")"
    [ -f "$WORK/tty_launch.rc" ] && ! grep -q "process has died" "$LOGS/tty_launch.log" \
        && pass "Ctrl-C in the terminal: every node exited 0 within 10 s (ros2 launch exit $(cat "$WORK/tty_launch.rc"))" \
        || fail "Ctrl-C in the terminal: $(grep -m2 'process has died' "$LOGS/tty_launch.log" || echo 'still running after 10 s')"
    # A directory that cannot be used that way is refused in one line, before any node starts.
    timeout 60 ros2 launch goid_curriculum goid_launch.py out:="$OUT" resume:=false > "$LOGS/refused.log" 2>&1
    grep -q "goid_curriculum: out:=$OUT already holds a run" "$LOGS/refused.log" \
        && ! grep -q "process started" "$LOGS/refused.log" \
        && pass "resume:=false on a run refused in one line, no node started: $(grep -o 'goid_curriculum: .*' "$LOGS/refused.log" | head -1 | cut -c1-90)…" \
        || fail "resume:=false on a run: $(tail -3 "$LOGS/refused.log")"
else
    fail "ros2 launch wrote no checkpoint in 240 s: $(tail -5 "$LOGS/launch.log")"
    kill -INT -- -"$LAUNCH_PID" 2> /dev/null; wait $LAUNCH_PID
    BAG=""
fi

# --- ros2 bag info / play of a bag we wrote -----------------------------------------------------------
if [ -n "$BAG" ] && [ -d "$BAG" ]; then
    ros2 bag info "$BAG" > "$LOGS/bag_info.log" 2>&1 && pass "ros2 bag info: $(grep -m1 'Messages' "$LOGS/bag_info.log")" \
        || fail "ros2 bag info: $(tail -2 "$LOGS/bag_info.log")"
    MCAP=$(ls "$BAG"/*.mcap | head -1)
    ros2 bag info "$MCAP" > "$LOGS/bag_info_mcap.log" 2>&1 && pass "ros2 bag info of the bare .mcap" \
        || fail "ros2 bag info $MCAP: $(tail -2 "$LOGS/bag_info_mcap.log")"
    timeout 60 ros2 topic echo --once /curriculum/stats diagnostic_msgs/msg/DiagnosticArray > "$LOGS/echo.log" 2>&1 &
    ECHO_PID=$!
    sleep 2
    timeout 120 ros2 bag play "$BAG" > "$LOGS/play.log" 2>&1
    PLAY=$?
    wait $ECHO_PID; ECHO=$?
    [ $PLAY -eq 0 ] && pass "ros2 bag play" || fail "ros2 bag play exited $PLAY: $(tail -2 "$LOGS/play.log")"
    [ $ECHO -eq 0 ] && grep -q "coverage\|iteration" "$LOGS/echo.log" \
        && pass "ros2 topic echo received /curriculum/stats from the played bag" \
        || fail "ros2 topic echo got nothing from the played bag: $(tail -2 "$LOGS/echo.log")"
fi

# --- ros2 action against the policy node ------------------------------------------------------------
start_group ros2 run goid_curriculum policy_node --ros-args -p policy:=straight -p env:=point_mass_multipath \
    > "$LOGS/policy_node.log" 2>&1
POLICY_PID=$!
ACTIONS=""
for _ in $(seq 30); do ACTIONS=$(ros2 action list -t 2> "$LOGS/action_list.err"); [[ $ACTIONS == *"/reach_goal"* ]] && break; sleep 1; done
[[ $ACTIONS == *"/reach_goal [goid_interfaces/action/ReachGoal]"* ]] && pass "ros2 action list -t: $ACTIONS" \
    || fail "ros2 action list: $ACTIONS ($(tail -2 "$LOGS/policy_node.log"))"
INFO=$(ros2 action info /reach_goal 2>&1)
[[ $INFO == *"Action servers: 1"* ]] && pass "ros2 action info /reach_goal: one server" || fail "ros2 action info: $INFO"
timeout 60 ros2 action send_goal /reach_goal goid_interfaces/action/ReachGoal "{goal: [4.0, 0.0]}" --feedback \
    > "$LOGS/send_goal.log" 2>&1
grep -q "SUCCEEDED" "$LOGS/send_goal.log" && grep -q "reached: true" "$LOGS/send_goal.log" \
    && pass "ros2 action send_goal: reached, with $(grep -c 'Feedback:' "$LOGS/send_goal.log") feedback messages" \
    || fail "ros2 action send_goal: $(tail -4 "$LOGS/send_goal.log")"
timeout 30 ros2 action send_goal /reach_goal goid_interfaces/action/ReachGoal "{goal: [0.0, 2.0]}" \
    > "$LOGS/send_goal_wall.log" 2>&1
grep -q "rejected" "$LOGS/send_goal_wall.log" && pass "ros2 action send_goal into a wall: rejected" \
    || fail "a goal in a wall: $(tail -3 "$LOGS/send_goal_wall.log")"
kill -INT -- -"$POLICY_PID"; wait $POLICY_PID

# --- no rmw warnings anywhere ---------------------------------------------------------------------
if grep -rh "rmw_cyclonedds_cpp\]\|Failed to parse type hash" "$LOGS" > "$WORK/rmw_warnings.txt"; then
    fail "rmw warnings: $(sort -u "$WORK/rmw_warnings.txt" | head -3)"
else
    pass "no rmw_cyclonedds warnings in any log"
fi

echo "logs: $LOGS"
exit $FAILED

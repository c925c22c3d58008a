#!/usr/bin/env bash
# Bring the robot's SocketCAN interfaces up with the bus config's link settings.
#
#   deploy/can-up.sh [--config FILE] [--dry-run] [--vcan]
#
# The command list comes from `hil buses --ip-commands` (or `--vcan`), so the bus
# config stays the one place the bitrate, sample point, FD data rate, restart-ms and
# txqueuelen are written. Each command is printed, then run (unless --dry-run). The
# list is idempotent (down, type, up; vcan creation guarded), so running it twice is
# harmless. Needs root (CAP_NET_ADMIN) unless --dry-run.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(dirname "$here")"
python="${HUBO_HIL_PYTHON:-$root/.venv/bin/python}"
config="$root/config/buses_robot.toml"
mode="--ip-commands"
dry_run=0

usage() {
    echo "usage: deploy/can-up.sh [--config FILE] [--dry-run] [--vcan]" >&2
    exit 2
}

while [ $# -gt 0 ]; do
    case "$1" in
        --config) [ $# -ge 2 ] || { echo "can-up.sh: --config needs a FILE" >&2; usage; }
                  config="$2"; shift 2 ;;
        --config=*) config="${1#--config=}"; shift ;;
        --dry-run) dry_run=1; shift ;;
        --vcan) mode="--vcan"; shift ;;
        -h|--help) echo "usage: deploy/can-up.sh [--config FILE] [--dry-run] [--vcan]"; exit 0 ;;
        *) echo "can-up.sh: unknown option: $1" >&2; usage ;;
    esac
done

if [ ! -x "$python" ]; then
    echo "can-up.sh: no project python at $python (run deploy/install.sh, or set HUBO_HIL_PYTHON)" >&2
    exit 2
fi

# the list first, in full: a bad config changes nothing
commands="$(PYTHONPATH="$root${PYTHONPATH:+:$PYTHONPATH}" \
            "$python" -m hil.buses_cli --config "$config" "$mode")"

if [ "$dry_run" -eq 0 ] && [ "$(id -u)" -ne 0 ]; then
    echo "can-up.sh: needs root to configure network interfaces (sudo deploy/can-up.sh ...)," \
         "or --dry-run to print the commands" >&2
    exit 2
fi

# the lines name only interfaces the bus config loader accepted (interface-name
# syntax, no shell characters), so handing them to bash is safe
while IFS= read -r cmd; do
    [ -n "$cmd" ] || continue
    echo "+ $cmd"
    if [ "$dry_run" -eq 0 ]; then
        bash -c "$cmd" || {
            echo "can-up.sh: failed: $cmd (adapter plugged in and its driver loaded?" \
                 "ip -details link show; for vcan: modprobe vcan)" >&2
            exit 1
        }
    fi
done <<< "$commands"

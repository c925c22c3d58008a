#!/usr/bin/env bash
# `hil log` with size-based rotation (run by hubo-hil-logger.service).
#
#   deploy/hil-log-rotate.sh [--dir DIR] [--config PROCESS.toml] [--lcm-url URL]
#                            [--max-mb N] [--max-files N] [--poll S]
#
# Records to DIR/hil-YYYYmmdd-HHMMSS-K.lcmlog; when the file reaches --max-mb it stops
# that recorder (SIGINT: the log is closed cleanly) and starts the next file; only the
# newest --max-files files are kept. The LCM URL is --lcm-url, else the [lcm] url of
# --config (the controller's), else hil log's default ($LCM_DEFAULT_URL).
# SIGINT / SIGTERM: the current file is closed, then exit 0.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
prefix="${HUBO_HIL_PREFIX:-$(dirname "$here")}"
python="${HUBO_HIL_PYTHON:-$prefix/.venv/bin/python}"
hil="${HUBO_HIL_HIL:-$prefix/.venv/bin/hil}"
dir="/var/log/hubo-hil"
config=""
url=""
max_mb=256
max_files=20
poll=5

die() { echo "hil-log-rotate.sh: $*" >&2; exit 2; }
int_in() {  # NAME VALUE LO HI: VALUE an integer in [LO, HI], else exit 2 naming NAME
    [[ "$2" =~ ^[0-9]+$ ]] && [ "$2" -ge "$3" ] && [ "$2" -le "$4" ] ||
        die "$1: must be an integer in [$3, $4], got '$2'"
}

while [ $# -gt 0 ]; do
    case "$1" in
        --dir|--config|--lcm-url|--max-mb|--max-files|--poll)
            [ $# -ge 2 ] || die "$1: needs a value"
            case "$1" in
                --dir) dir="$2" ;; --config) config="$2" ;; --lcm-url) url="$2" ;;
                --max-mb) max_mb="$2" ;; --max-files) max_files="$2" ;; --poll) poll="$2" ;;
            esac
            shift 2 ;;
        -h|--help) sed -n '2,11p' "$0"; exit 0 ;;
        *) die "unknown option: $1" ;;
    esac
done
int_in --max-mb "$max_mb" 1 100000
int_in --max-files "$max_files" 1 10000
int_in --poll "$poll" 1 3600
[ -d "$dir" ] && [ -w "$dir" ] || die "--dir: not a writable directory: '$dir'"

if [ -z "$url" ] && [ -n "$config" ]; then
    [ -r "$config" ] || die "--config: no such readable file: '$config'"
    url="$(PYTHONPATH="$prefix${PYTHONPATH:+:$PYTHONPATH}" "$python" -c '
import sys
from robot.config import ConfigError, read_toml
try:
    print(read_toml(sys.argv[1]).get("lcm", {}).get("url", ""))
except ConfigError as e:
    sys.exit(f"hil-log-rotate.sh: --config: {e}")' "$config")" || exit 2
fi
url_args=()
[ -z "$url" ] || url_args=(--lcm-url "$url")
max_bytes=$((max_mb * 1024 * 1024))

stop=0
pid=""
on_signal() { stop=1; [ -z "$pid" ] || kill -INT "$pid" 2>/dev/null || true; }
trap on_signal INT TERM

prune() {  # keep the newest $max_files logs (names sort by time)
    local old
    old="$(find "$dir" -maxdepth 1 -name 'hil-*.lcmlog' -printf '%f\n' | sort | head -n "-$max_files")"
    while IFS= read -r f; do
        [ -z "$f" ] || { rm -f -- "$dir/$f"; echo "removed $dir/$f (more than $max_files logs)"; }
    done <<< "$old"
}

k=0
while [ "$stop" -eq 0 ]; do
    k=$((k + 1))
    file="$dir/hil-$(date -u +%Y%m%d-%H%M%S)-$k.lcmlog"
    echo "recording $file${url:+ from $url}"
    "$hil" log -o "$file" "${url_args[@]}" &
    pid=$!
    rotated=0
    while kill -0 "$pid" 2>/dev/null; do
        size="$(stat -c %s "$file" 2>/dev/null || echo 0)"
        if [ "$size" -ge "$max_bytes" ]; then
            rotated=1
            kill -INT "$pid" 2>/dev/null || true
            break
        fi
        sleep "$poll" & wait $! || true    # a signal interrupts the wait, not the sleep
    done
    rc=0
    wait "$pid" || rc=$?
    pid=""
    prune
    if [ "$stop" -eq 0 ] && [ "$rotated" -eq 0 ]; then
        echo "hil-log-rotate.sh: hil log exited by itself (status $rc)" >&2
        exit $(( rc == 0 ? 1 : rc ))
    fi
done
exit 0

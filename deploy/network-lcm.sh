#!/usr/bin/env bash
# LCM to the operator's machine on the robot's LAN.
#
#   deploy/network-lcm.sh IFACE [--dry-run] [--apply] [--config FILE] [--url URL]
#
# 1. routes the LCM multicast groups 239.255.76.0/24 on IFACE
#    (`ip route replace`, idempotent; --dry-run prints it only, with or without
#    --apply);
# 2. shows the change that points the robot config's [lcm] url at a group of that
#    range with ttl=1 (one hop: the LAN, never beyond a router). The config file is
#    edited only with --apply; by default the change is printed.
# Needs root for the route unless --dry-run.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(dirname "$here")"
python="${HUBO_HIL_PYTHON:-$root/.venv/bin/python}"
config="$root/config/controller_process_robot.toml"
url="udpm://239.255.76.68:7668?ttl=1"
route="239.255.76.0/24"
iface=""
dry_run=0
apply=0

die() { echo "network-lcm.sh: $*" >&2; exit 2; }
usage="usage: deploy/network-lcm.sh IFACE [--dry-run] [--apply] [--config FILE] [--url URL]"

while [ $# -gt 0 ]; do
    case "$1" in
        --dry-run) dry_run=1; shift ;;
        --apply) apply=1; shift ;;
        --config|--url)
            [ $# -ge 2 ] || die "$1: needs a value"
            if [ "$1" = --config ]; then config="$2"; else url="$2"; fi
            shift 2 ;;
        -h|--help) echo "$usage"; exit 0 ;;
        -*) die "unknown option: $1 ($usage)" ;;
        *) [ -z "$iface" ] || die "one IFACE only, got '$iface' and '$1'"; iface="$1"; shift ;;
    esac
done
[ -n "$iface" ] || die "IFACE missing ($usage)"
[[ "$iface" =~ ^[A-Za-z][A-Za-z0-9_.-]{0,14}$ ]] || die "IFACE: not a network interface name: '$iface'"
[[ "$url" =~ ^udpm://239\.255\.76\.[0-9]{1,3}:[0-9]{1,5}\?ttl=1$ ]] ||
    die "--url: must be udpm://239.255.76.X:PORT?ttl=1 (inside the routed $route), got '$url'"
[ -r "$config" ] || die "--config: no such readable file: '$config'"

cmd="ip route replace $route dev $iface"
echo "+ $cmd"
if [ "$dry_run" -eq 0 ]; then
    [ "$(id -u)" -eq 0 ] || die "needs root for the route (sudo ...), or --dry-run to print it"
    ip link show dev "$iface" >/dev/null 2>&1 || die "IFACE: no such interface: '$iface' (ip link)"
    $cmd
fi

# the [lcm] url line of the config, comments and layout kept; checked by the project's
# own loader afterwards
PYTHONPATH="$root${PYTHONPATH:+:$PYTHONPATH}" "$python" - "$config" "$url" "$apply" <<'PY'
import difflib, re, sys
from robot.config import ConfigError, read_toml

path, url, apply = sys.argv[1], sys.argv[2], sys.argv[3] == "1"
try:
    doc = read_toml(path)
except ConfigError as e:
    sys.exit(f"network-lcm.sh: --config: {e}")
old = open(path, encoding="utf-8").read()
section = re.search(r"(?ms)^\[lcm\][^\n]*\n(.*?)(?=^\[|\Z)", old)
if section is None:
    sys.exit(f"network-lcm.sh: {path}: no [lcm] table")
body = section.group(1)
line = re.compile(r'(?m)^(url\s*=\s*)"[^"]*"')
new_body = line.sub(lambda m: f'{m.group(1)}"{url}"', body, count=1) if line.search(body) \
    else f'url = "{url}"\n' + body
new = old[:section.start(1)] + new_body + old[section.end(1):]
max_ttl = doc.get("lcm", {}).get("max_ttl", 0)
if max_ttl < 1:
    print(f"network-lcm.sh: warning: {path}: lcm.max_ttl = {max_ttl}: the controller refuses "
          "ttl=1 until it is 1 (and lcm.hmac_key_file is set)", file=sys.stderr)
if new == old:
    print(f"{path}: lcm.url is already {url!r}")
    sys.exit(0)
sys.stdout.writelines(difflib.unified_diff(old.splitlines(True), new.splitlines(True),
                                           path, path + " (new)"))
if not apply:
    print(f"(not changed: run again with --apply to write {path})")
    sys.exit(0)
with open(path, "w", encoding="utf-8") as fh:
    fh.write(new)
got = read_toml(path).get("lcm", {}).get("url")
if got != url:
    sys.exit(f"network-lcm.sh: {path}: lcm.url is {got!r} after the edit, expected {url!r}")
print(f"{path}: lcm.url = {url!r}")
PY

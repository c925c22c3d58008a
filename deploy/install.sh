#!/usr/bin/env bash
# Install hubo-hil on a robot PC running Debian or Ubuntu.
#
#   sudo deploy/install.sh [--prefix DIR] [--dry-run]
#
# apt packages (can-utils, iproute2, python3-venv), the system user `hubo`, a copy of
# this project at PREFIX (default /opt/hubo-hil) with its venv (PREFIX/.venv, the
# project installed editable so its config/ stays next to it), the real-time limits,
# the udev rule for /dev/cpu_dma_latency, the operator key, and the systemd units
# (@PREFIX@ replaced) installed and enabled. Running it again updates the copy and the
# units. --dry-run prints every command and runs none.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
src="$(dirname "$here")"
prefix="/opt/hubo-hil"
dry_run=0
user="hubo"
units="hubo-hil-can.service hubo-hil.service hubo-hil-logger.service"
etc="/etc/hubo-hil"

die() { echo "install.sh: $*" >&2; exit 2; }
while [ $# -gt 0 ]; do
    case "$1" in
        --dry-run) dry_run=1; shift ;;
        --prefix) [ $# -ge 2 ] || die "--prefix: needs a DIR"; prefix="$2"; shift 2 ;;
        --prefix=*) prefix="${1#--prefix=}"; shift ;;
        -h|--help) sed -n '2,11p' "$0"; exit 0 ;;
        *) die "unknown option: $1 (usage: deploy/install.sh [--prefix DIR] [--dry-run])" ;;
    esac
done
# the prefix goes into unit files and sed expressions: a plain absolute path only
[[ "$prefix" =~ ^/[A-Za-z0-9._/-]+$ ]] && [[ "$prefix" != *..* ]] ||
    die "--prefix: must be an absolute path of letters, digits and ._-/, got '$prefix'"
prefix="${prefix%/}"

run() {  # print a command, run it unless --dry-run
    echo "+ $*"
    [ "$dry_run" -eq 1 ] || "$@"
}
run_sh() {  # the same for a shell line (redirections, guards)
    echo "+ $1"
    [ "$dry_run" -eq 1 ] || bash -c "$1"
}

if [ "$dry_run" -eq 0 ]; then
    [ "$(id -u)" -eq 0 ] || die "needs root (sudo deploy/install.sh), or --dry-run to print the commands"
    command -v apt-get >/dev/null || die "apt-get not found: this script is for Debian / Ubuntu"
fi

# 1. packages
run apt-get update
run env DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends \
    can-utils iproute2 python3 python3-venv python3-pip
# 2. the user the controller and the logger run as
run_sh "getent passwd $user >/dev/null || useradd --system --user-group --home-dir /var/lib/$user --create-home --shell /usr/sbin/nologin $user"
# 3. the project at PREFIX and its venv
run install -d -m 0755 "$prefix"
run_sh "tar -C '$src' --exclude=./.venv --exclude=./.git --exclude='*.pyc' --exclude=__pycache__ -cf - . | tar -C '$prefix' -xf -"
run python3 -m venv "$prefix/.venv"
run "$prefix/.venv/bin/pip" install --upgrade pip
run "$prefix/.venv/bin/pip" install -e "$prefix"
# 4. real-time limits and the PM QoS device for the hubo user
run install -m 0644 "$here/limits.conf" /etc/security/limits.d/hubo-hil.conf
run install -m 0644 "$here/99-hubo-hil.rules" /etc/udev/rules.d/99-hubo-hil.rules
run_sh "udevadm control --reload && udevadm trigger --subsystem-match=misc --sysname-match=cpu_dma_latency || true"
# 5. the operator key the robot config requires with max_ttl > 0 (kept if present)
run install -d -m 0750 -o root -g "$user" "$etc"
run_sh "[ -e $etc/operator.key ] || (umask 037; python3 -c 'import secrets; print(secrets.token_hex(32))' > $etc/operator.key && chgrp $user $etc/operator.key)"
# 6. the units, prefix substituted
for unit in $units; do
    run_sh "sed 's|@PREFIX@|$prefix|g' '$here/$unit' > /etc/systemd/system/$unit && chmod 0644 /etc/systemd/system/$unit"
done
run systemctl daemon-reload
# shellcheck disable=SC2086  # the unit names are one word each
run systemctl enable $units

echo "installed at $prefix; next: sudo systemctl start hubo-hil-can hubo-hil-logger," \
     "then $prefix/.venv/bin/hil doctor --config $prefix/config/controller_process_robot.toml"

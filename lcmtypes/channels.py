"""LCM channel names and URLs of the project (one place, imported everywhere).

URLs: HIL runs use UDP multicast with ``ttl=0`` so no datagram leaves the machine
(inside the test launcher's private network namespace, the route 224.0.0.0/4 goes
via ``lo``); unit tests use ``memq://`` (in-process only: one LCM instance is one
bus, two ``LCM("memq://")`` objects do not see each other).
"""
from __future__ import annotations

import os

# controller -> monitoring
TELEMETRY = "HUBO_TELEMETRY"          # controller_telemetry_t, decimated control rate
STATUS = "HUBO_STATUS"                # controller_status_t, ~10 Hz
# operator console -> controller, and the reply
OPERATOR_COMMAND = "HUBO_CMD"         # operator_command_t
OPERATOR_ACK = "HUBO_CMD_ACK"         # command_ack_t
# e-stops also on a channel of their own (operator_command_t, command "estop"): the
# controller reads it through an LCM instance subscribed to nothing else, whose
# messages liblcm keeps apart from the command channel's, so a flood of commands
# cannot queue ahead of an e-stop
ESTOP = "HUBO_ESTOP"
# operator / test harness -> simulator, and the reply
SIM_COMMAND = "HUBO_SIM_CMD"          # sim_command_t
SIM_ACK = "HUBO_SIM_ACK"              # command_ack_t
# simulator -> evaluation
GROUND_TRUTH = "HUBO_SIM_TRUTH"       # sim_ground_truth_t
# recorder barrier (hil.monitoring.LcmLogger.sync); plots ignore it
LOG_SYNC = "HUBO_LOG_SYNC"

ALL_CHANNELS = (TELEMETRY, STATUS, OPERATOR_COMMAND, OPERATOR_ACK, ESTOP, SIM_COMMAND,
                SIM_ACK, GROUND_TRUTH)

MULTICAST_GROUP = "239.255.76.67"
DEFAULT_PORT = 7667


def udpm_url(port: int = DEFAULT_PORT, group: str = MULTICAST_GROUP) -> str:
    """UDP multicast URL confined to this host (``ttl=0``)."""
    if not 0 < int(port) < 65536:
        raise ValueError(f"port must be in 1..65535, got {port}")
    return f"udpm://{group}:{int(port)}?ttl=0"


DEFAULT_HIL_URL = udpm_url()
MEMQ_URL = "memq://"


def resolve_url(url: str | None = None) -> str:
    """Explicit URL > ``$LCM_DEFAULT_URL`` > :data:`DEFAULT_HIL_URL`."""
    if url:
        return url
    return os.environ.get("LCM_DEFAULT_URL") or DEFAULT_HIL_URL

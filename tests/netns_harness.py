"""Shared machinery of the cross-process fault tests (``tests/test_faults_netns.py``,
``tests/test_second_host.py``): the fake robot (``hil sim``) and the controller
(``hil controller``) as separate processes inside a private network namespace, an
operator on LCM, and a tap on every CAN bus.

Four parts, one module each, all reached through this one (``from tests import
netns_harness as h``):

- :mod:`tests.netns_processes`: the pytest side -- :func:`run_driver` runs ``python -m
  MODULE SCENARIO WORKDIR`` inside a fresh namespace (``hil.netns.wrap``: its own
  ports, nothing leaves the machine) and returns the JSON object of its last stdout
  line; :func:`phase` fails the test with the scenario's error and the processes'
  last lines when a phase is missing -- and, inside the namespace, :func:`driver_main`
  and :class:`Rig`, which starts, signals and restarts the processes;
- :mod:`tests.netns_operator`: :class:`Operator` is what an operator sees on LCM (every
  status, the fake robot's ground truth, every ack) and :func:`command` sends the
  operator's commands;
- :mod:`tests.can_transport`: the CAN transport (udp_multicast, or SocketCAN vcan0..5
  where the kernel has vcan), the ``can_transport`` fixture; ``run_driver(...,
  transport=)`` creates its interfaces in the namespace and ``Rig`` (``rig.tap()``)
  runs on it;
- :mod:`tests.netns_can_tap`: :class:`CanTap` records every datagram on every bus and
  can send SYNCs of its own. The emulated drivers answer only on SYNC, so once the
  controller is gone, a SYNC from the tap is the only way to hear what state the
  fake robot's drivers are in; in lock-step each such SYNC is also one control
  period of the fake robot's clock (its watchdog counts those periods).

The outcome of a test is read from the fake robot -- its ground truth on LCM, its
drivers' own feedback frames on the wire, its stdout -- not from the controller's
belief. Every wait is for a condition and bounded; every child process is killed
with its process group when a scenario ends, however it ends.
"""
from __future__ import annotations

from tests.netns_can_tap import (DAMPING, FB_FAULT, FB_TIMEOUT, IMPEDANCE, CanTap, driver_modes,
                                 listen_on_buses, motor_feedback)
from tests.netns_operator import Operator, ack_dict, command, describe
from tests.netns_processes import (CONFIG, PERIOD_S, ROOT, SIM_FIFO, HarnessError, Rig, driver_main,
                                   namespace_problem, phase, run_driver, ticks_of)

__all__ = ["CONFIG", "DAMPING", "FB_FAULT", "FB_TIMEOUT", "IMPEDANCE", "PERIOD_S", "ROOT", "SIM_FIFO",
           "CanTap", "HarnessError", "Operator", "Rig", "ack_dict", "command", "describe",
           "driver_main", "driver_modes", "listen_on_buses", "motor_feedback", "namespace_problem",
           "phase", "run_driver", "ticks_of"]

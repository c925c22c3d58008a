"""The controller process of the operator-command tests (``tests/test_operator_*.py``),
in memory: ``Proc`` runs ``ControllerProcess`` over memq LCM with a stand-in for the
control core (commands within every limit, a walk of a fixed number of ticks), so
thousands of command sequences stay fast, and records what the process sent to the
robot (the ``RobotIO``'s writes and e-stops); ``Proc.raw`` publishes raw
``operator_command_t`` bytes on the command channel, as an attacker would.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import lcm
import numpy as np

from robot.types import (JointCommands, JointMode, Telemetry)
from hil.controller_loop import ControllerProcess
from hil.process_config import load_process_config
from hil.state_machine import State
from lcmtypes import auth, channels, codec
from lcmtypes.hubo_lcm import command_ack_t, operator_command_t
from tests.test_hil_realtime import MemoryRobot as RealtimeMemoryRobot

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "controller_process.toml"
KEY = b"0123456789abcdef-test-key"


class FakeCore:
    """The control core's interface: safe impedance commands within every limit; a
    walk lasts ``walk_ticks`` ticks (or until stop)."""

    def __init__(self, params, walk_ticks=300):
        from types import SimpleNamespace
        self.kin = SimpleNamespace(q_lo=np.full(12, -3.0), q_hi=np.full(12, 3.0))
        self.telemetry = Telemetry()
        self.telemetry.foot_l = np.array([0.0, 0.1])
        self.telemetry.foot_r = np.array([0.0, -0.1])
        self.fall_state = self.telemetry       # what the fall check reads: cp, foot_l, foot_r
        self.support = self.telemetry.support
        self.steps_completed = 0
        self.walk_ticks = walk_ticks
        self._left = 0
        self.walking = False
        self.cmd = JointCommands.safe()
        self.cmd.mode[:] = int(JointMode.IMPEDANCE)

    def reinitialize(self):
        self._left, self.walking = 0, False

    def step(self, s, intent):
        if intent.gait.name == "WALK" and not self.walking and self._left == 0 and not intent.stop:
            self._left = self.walk_ticks if intent.steps else 10**9
        if intent.stop:
            self._left = min(self._left, 5)
        self.walking = self._left > 0
        if self._left:
            self._left -= 1
        return self.cmd


class MemoryRobot(RealtimeMemoryRobot):
    """The loop tests' RobotIO that answers at once; records what the process sends
    the robot."""

    def __init__(self):
        super().__init__()
        self.modes: list[int] = []          # per tick: mode of joint 0 as sent
        self.estops = 0
        self.clears = 0

    def write(self, cmd): self.modes.append(int(cmd.mode[0]))
    def estop(self): self.estops += 1
    def clear_faults(self, joints=None): self.clears += 1

    def powered(self) -> bool:
        """The last commands sent drive the motors. (Commands are drained after the
        tick's write: an e-stop received in tick k sends the CAN e-stop frame in tick
        k and safe commands from tick k + 1 on.)"""
        return self.modes[-1] == int(JointMode.IMPEDANCE)


_LOADED = []
# Each memq LCM holds a pipe, and the binding waits on it with select(): past fd 1023
# that corrupts memory. The instances of the (thousands of) processes made here are
# therefore reused, drained, from a pool instead of piling up until the garbage
# collector frees them.
_POOL: list = []


def _lcm_set():
    if _POOL:
        return _POOL.pop()
    return tuple(lcm.LCM("memq://") for _ in range(3))


def _loaded():
    if not _LOADED:
        _LOADED.append(load_process_config(CONFIG))
    return _LOADED[0]


class Proc:
    def __init__(self, hmac_key=None, on_lease_loss="stop", clock="lockstep", **lcm_kw):
        L = _loaded()
        cfg = dataclasses.replace(
            L.process, operator=dataclasses.replace(L.process.operator, on_lease_loss=on_lease_loss),
            loop=dataclasses.replace(L.process.loop, clock=clock),
            realtime=dataclasses.replace(L.process.realtime, enabled=False),
            lcm=dataclasses.replace(L.process.lcm, **lcm_kw))
        self._lcms = _lcm_set()
        self.lc, self.estop_lc, pub_lc = self._lcms   # (memq: an instance is one bus)
        self.robot = MemoryRobot()
        self.lines: list[str] = []
        self.p = ControllerProcess(cfg, L.params, self.robot, self.lc,
                                   controller=FakeCore(L.params), out=self.lines.append,
                                   lease_clock=lambda: self.p.t, hmac_key=hmac_key,
                                   estop_lc=self.estop_lc)
        # liblcm's memq provider is not safe for a publish from the publisher thread
        # while this thread handles (udpm is): status and telemetry go to an instance
        # of their own here (thousands of ticks per test would race)
        self.p.publisher._lc = pub_lc
        self.acks: list = []
        self._ack_sub = self.lc.subscribe(channels.OPERATOR_ACK, self._on_ack)

    def _on_ack(self, ch, data):
        self.acks.append(codec.ack_from_lcm(command_ack_t.decode(data)))

    @property
    def state(self) -> State:
        return self.p.sm.state

    def __enter__(self) -> "Proc":
        return self

    def __exit__(self, *exc) -> None:
        self.p.close()
        self.lc.unsubscribe(self._ack_sub)
        for lc in self._lcms:
            while lc.handle_timeout(0) > 0:
                pass
        _POOL.append(self._lcms)

    def ticks(self, n: int) -> None:
        for _ in range(n):
            self.p.tick()

    def raw(self, kind: str, lease: int = 0, rid: int = 0, key: bytes | None = None,
            **fields) -> None:
        """An attacker's (or anyone's) message, straight onto the command channel."""
        m = operator_command_t()
        m.command, m.lease_id, m.request_id = kind, lease, rid
        for k, v in fields.items():
            setattr(m, k, v)
        if key is not None:
            auth.sign(m, key)
        self.lc.publish(channels.OPERATOR_COMMAND, m.encode())

    def ack_of(self, rid: int, lease: int = 0):
        found = [a for a in self.acks if a.request_id == rid and a.lease_id == lease]
        assert found, f"no ack for {rid}/{lease}; acks {self.acks}\n" + "\n".join(self.lines[-10:])
        return found[-1]

    def to_stand(self, lease=11, key=None) -> None:
        self.raw("take", lease, 1, key=key, operator_name="alice")
        self.raw("stand", lease, 2, key=key)
        for _ in range(200):
            self.p.tick()
            if self.state is State.STAND:
                return
        raise AssertionError(f"not STAND: {self.state}\n" + "\n".join(self.lines[-10:]))

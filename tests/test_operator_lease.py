"""Who may command the robot: the operator lease, the dead-man, de-duplication,
anti-replay, HMAC authentication and the e-stop that is never lost.

Attacks are made as an attacker would make them: raw ``operator_command_t`` bytes
published on the command channel by a second publisher. The outcome is read from
what the process sent to the robot (the ``RobotIO``'s writes and e-stops), not from
the controller's belief. The process runs with a stand-in for the control core
(commands within every limit, a walk of a fixed number of ticks), so thousands of
command sequences stay fast; the real core over CAN is in tests/test_hil_loop.py.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import lcm
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from robot.types import (JointCommands, JointMode, Telemetry)
from hil.controller_loop import ControllerProcess
from lcmtypes.command_channel import CommandClient
from hil.operator_lease import ID_WINDOW, LeaseGate
from hil.process_config import load_process_config
from hil.state_machine import State
from lcmtypes import auth, channels, codec
from lcmtypes.hubo_lcm import command_ack_t, operator_command_t
from lcmtypes.messages import OperatorCommand, OperatorCommandKind as K
from tests.test_hil_realtime import MemoryRobot as RealtimeMemoryRobot

pytestmark = pytest.mark.timeout(120)
ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "controller_process.toml"
KEY = b"0123456789abcdef-test-key"


# ------------------------------------------------------------------ the gate alone
class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def oc(kind, lease=0, rid=0, **kw):
    return OperatorCommand(kind, request_id=rid, lease_id=lease, **kw)


def test_one_lease_at_a_time_and_only_its_holder_commands():
    c = Clock()
    g = LeaseGate(0.5, c)
    assert not g.admit(oc(K.STAND, 0, 1)).ok                    # nobody holds it
    assert g.admit(oc(K.TAKE, 11, 1, operator="alice")).ok
    v = g.admit(oc(K.TAKE, 22, 1, operator="mallory"))
    assert not v.ok and "held by alice (lease 11" in v.reason
    for k in (K.STAND, K.WALK, K.CLEAR, K.PUSH, K.STOP, K.RELEASE, K.HEARTBEAT):
        v = g.admit(oc(k, 22, 5))
        assert not v.ok and "does not hold control; alice does" in v.reason
    assert g.admit(oc(K.ESTOP, 22, 5)).ok and g.admit(oc(K.ESTOP)).ok   # anyone, always
    assert g.admit(oc(K.STAND, 11, 2)).ok


def test_the_lease_expires_without_heartbeat_and_is_reported_once():
    c = Clock()
    g = LeaseGate(0.5, c)
    g.admit(oc(K.TAKE, 11, 1))
    c.t = 0.4
    assert g.admit(oc(K.HEARTBEAT, 11, 2)).ok and g.expire() is None
    c.t = 0.89
    assert g.expire() is None
    c.t = 0.91
    lost = g.expire()
    assert lost is not None and lost.lease_id == 11 and g.expire() is None
    v = g.admit(oc(K.STAND, 11, 3))
    assert not v.ok and "no operator holds the lease" in v.reason
    assert g.admit(oc(K.TAKE, 22, 1)).ok                        # free again


def test_a_take_over_an_expired_lease_still_reports_its_loss():
    c = Clock()
    g = LeaseGate(0.5, c)
    g.admit(oc(K.TAKE, 11, 1))
    c.t = 0.6                                  # expired, expire() not asked yet
    assert g.admit(oc(K.TAKE, 22, 1)).ok
    assert g.expire().lease_id == 11 and g.holder.lease_id == 22


def test_request_ids_replays_and_the_window():
    c = Clock()
    g = LeaseGate(0.5, c)
    g.admit(oc(K.TAKE, 11, 100))
    assert g.admit(oc(K.STAND, 11, 200)).ok
    v = g.admit(oc(K.STAND, 11, 200))
    assert not v.ok and "already used" in v.reason                 # a replay
    assert g.admit(oc(K.HEARTBEAT, 11, 300)).ok
    assert g.admit(oc(K.WALK, 11, 250)).ok     # resent after a loss, inside the window
    assert g.admit(oc(K.HEARTBEAT, 11, 300 + ID_WINDOW + 1)).ok
    v = g.admit(oc(K.STOP, 11, 260))
    assert not v.ok and "older than the lease's window" in v.reason


# ------------------------------------------------------------------ the process
class FakeCore:
    """The control core's interface: safe impedance commands within every limit; a
    walk lasts ``walk_ticks`` ticks (or until stop)."""

    def __init__(self, params, walk_ticks=300):
        from types import SimpleNamespace
        self.kin = SimpleNamespace(q_lo=np.full(12, -3.0), q_hi=np.full(12, 3.0))
        self.telemetry = Telemetry()
        self.telemetry.foot_l = np.array([0.0, 0.1])
        self.telemetry.foot_r = np.array([0.0, -0.1])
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


def test_a_second_publisher_without_the_lease_cannot_stand_walk_or_clear():
    r = Proc()
    r.to_stand()
    r.ticks(5)
    n = len(r.robot.modes)
    r.raw("walk", 99, 5, steps=4)            # another lease
    r.raw("walk", 0, 6, steps=4)             # no lease
    r.raw("take", 99, 7)                     # cannot take it from alice
    r.ticks(50)
    assert r.state is State.STAND and r.p.ctrl.walking is False
    for rid, lease in ((5, 99), (6, 0), (7, 99)):
        a = r.ack_of(rid, lease)
        assert not a.accepted and "alice" in a.reason
    # e-stop: anyone; then the attacker cannot clear it, the holder can
    r.raw("estop", 99, 8)
    r.ticks(1)
    assert r.state is State.ESTOP and r.robot.estops == 1
    r.ticks(1)
    assert not r.robot.powered()
    r.raw("clear", 99, 9)
    r.ticks(20)
    assert r.state is State.ESTOP and r.robot.clears == 0
    assert not any(m == int(JointMode.IMPEDANCE) for m in r.robot.modes[n + 51:])
    r.raw("clear", 11, 10)
    r.ticks(1)
    assert r.state is State.INIT and r.robot.clears == 1


def test_stand_then_estop_with_the_same_request_id_estops():
    """A restarted console reused its ids: STAND and ESTOP with one id. The e-stop
    is acted on (it used to be acked 'already standing' and dropped)."""
    r = Proc()
    r.to_stand()
    r.raw("stand", 11, 40)
    r.ticks(1)
    r.raw("estop", 11, 40)
    r.ticks(2)
    assert r.state is State.ESTOP and r.robot.estops == 1 and not r.robot.powered()
    r.raw("estop", 0, 40)                    # again, and from anyone: acted on again
    r.ticks(1)
    assert r.robot.estops == 2


def test_a_replayed_walk_is_refused_after_many_other_commands():
    r = Proc()
    r.to_stand()
    r.raw("walk", 11, 50, steps=2)
    for k in range(16):                       # the walk is over, back to stand
        r.raw("heartbeat", 11, 60 + k)
        r.ticks(25)
    assert r.state is State.STAND and r.p.sm.transitions[-1].reason == "walk completed"
    for i in range(100):                      # more than the receiver remembers
        r.raw("heartbeat", 11, 1000 + i)
        r.ticks(1)
    r.raw("walk", 11, 50, steps=2)            # the old walk, replayed byte for byte
    r.ticks(20)
    a = r.ack_of(50, 11)
    assert not a.accepted and "replayed" in a.reason
    assert r.state is State.STAND and not r.p.ctrl.walking


def test_losing_the_heartbeat_while_walking_stops_and_stands():
    r = Proc()
    r.to_stand()
    r.raw("walk", 11, 3, steps=0)             # until stop
    for k in range(100):                      # heartbeats at 10 Hz: walking on
        if k % 5 == 0:
            r.raw("heartbeat", 11, 100 + k)
        r.ticks(10)
    assert r.state is State.WALK
    r.ticks(260)                              # 0.52 s without a heartbeat
    assert r.state in (State.STOPPING, State.STAND)
    st = r.p.status()                         # what the operators see
    assert "WALK -> STOPPING: operator lease lost" in st.last_transition or \
        "STOPPING -> STAND" in st.last_transition
    r.ticks(50)
    assert r.state is State.STAND and r.robot.powered()
    why = [t.reason for t in r.p.sm.transitions if t.dst is State.STOPPING]
    assert why and "operator lease lost: no heartbeat from alice (lease 11)" in why[0]
    assert r.p.status().lease_id == 0


def test_lease_loss_with_the_damping_option_faults_at_once():
    r = Proc(on_lease_loss="damping")
    r.to_stand()
    r.raw("walk", 11, 3, steps=0)
    r.ticks(10)
    assert r.state is State.WALK
    r.ticks(255)
    assert r.state is State.FAULT and not r.robot.powered()
    assert "operator lease lost" in r.p.sm.fault_reason


def test_hmac_required_refuses_unsigned_and_wrong_tags_but_never_an_estop():
    r = Proc(hmac_key=KEY)
    r.raw("take", 11, 1)                      # unsigned
    r.raw("take", 12, 1, key=b"another-key-of-16-bytes")
    r.ticks(2)
    assert not r.ack_of(1, 11).accepted and "no HMAC tag" in r.ack_of(1, 11).reason
    assert "wrong HMAC tag" in r.ack_of(1, 12).reason
    assert r.p.receiver.stats.auth_failures == 2 and r.p.status().auth_failures == 2
    r.to_stand(key=KEY)                        # signed: accepted
    m = operator_command_t()                   # a signed walk, altered after signing
    m.command, m.lease_id, m.request_id, m.steps = "walk", 11, 3, 2
    auth.sign(m, KEY)
    m.step_length = 0.3
    r.lc.publish(channels.OPERATOR_COMMAND, m.encode())
    r.ticks(2)
    assert not r.ack_of(3, 11).accepted and r.state is State.STAND
    r.raw("estop", 0, 4)                       # unsigned e-stop: acted on
    r.ticks(2)
    assert r.state is State.ESTOP and r.robot.estops == 1


def test_the_client_signs_takes_and_heartbeats():
    r = Proc(hmac_key=KEY)
    client = CommandClient(r.lc, hmac_key=KEY, operator="bob", first_request_id=10)
    client.take = client.take                  # (the real method, over memq below)
    client.lease_id = 77
    client._stamp(OperatorCommand(K.TAKE))
    r.lc.publish(channels.OPERATOR_COMMAND, client._encode(client._stamp(
        OperatorCommand(K.TAKE, lease_id=77))))
    client.heartbeat()
    r.ticks(2)
    assert r.p.lease.live().operator == "bob" and r.p.receiver.stats.auth_failures == 0
    client.close()


def test_a_flood_of_commands_never_hides_an_estop():
    """10,000 commands (garbage, non-holders, replays, oversized names) and then an
    e-stop, queued at once; the loop in real-time mode drains at most
    max_commands_per_tick commands per tick (a flood must not stall the tick). The
    e-stop sent on the command channel alone waits behind the flood; the e-stop
    sent as the console sends it (its own channel too) is acted on in the next tick."""
    r = Proc(clock="realtime")
    r.to_stand()
    rng = np.random.default_rng(5)
    for i in range(10_000):
        kind = ("walk", "stand", "clear", "take", "heartbeat", "push", "dance")[i % 7]
        if i % 11 == 0:
            r.lc.publish(channels.OPERATOR_COMMAND, bytes(rng.integers(0, 256, 40, dtype=np.uint8)))
        else:
            r.raw(kind, int(rng.integers(1, 1000)), int(rng.integers(1, 10**6)),
                  operator_name="x" * int(rng.integers(0, 100)))
    r.raw("estop", 0, 123)                    # on the command channel only: behind the flood
    per_tick = r.p.cfg.lcm.max_commands_per_tick
    start = r.p.tick_index
    r.ticks(10)
    assert r.state is State.STAND              # the flood is still being worked off
    m = operator_command_t()                   # the console's e-stop: both channels
    m.command, m.request_id = "estop", 124
    r.estop_lc.publish(channels.ESTOP, m.encode())
    r.lc.publish(channels.OPERATOR_COMMAND, m.encode())
    r.ticks(1)
    assert r.state is State.ESTOP
    r.ticks(1)
    assert not r.robot.powered()
    fast = next(tr.tick for tr in r.p.sm.transitions if tr.dst is State.ESTOP) - start
    r.p.run(max_ticks=10_002 // per_tick + 50)     # the rest in real time, overruns counted
    assert r.p.receiver.stats.received == 10_000 + 2 + 2    # flood, take, stand, 2 e-stops
    assert r.robot.estops == 3                  # each e-stop acted on, none lost
    t = r.p.timer
    from tests.conftest import record_figure
    record_figure(f"flood: 10,002 commands queued at once, {per_tick} drained per tick: the "
              f"e-stop on its own channel acted on in tick {fast} of the flood; the one behind "
              f"the flood after {10_002 // per_tick} ticks; real-time loop overruns "
              f"{t.overruns} of {t.ticks} ticks; refused {r.p.commands_refused}, decode errors "
              f"{r.p.receiver.stats.decode_errors}")


# ------------------------------------------------------------------ random sequences
KINDS = ("stand", "walk", "stop", "estop", "clear", "push", "take", "release", "heartbeat",
         "dance", "")
step = st.tuples(st.sampled_from(KINDS), st.sampled_from((0, 11, 22)),
                 st.integers(min_value=-3, max_value=60),
                 st.integers(min_value=0, max_value=40),      # ticks after it
                 st.sampled_from((0.0, 0.1, float("nan"), 9.0)))


@settings(max_examples=1000, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(step, min_size=1, max_size=12))
def test_random_operator_sequences(seq):
    """Any sequence of commands from two operators and strangers: no exception
    escapes, every refusal has a reason, nothing is ever commanded outside the safe
    or the core's commands, and an e-stop in any state gives ESTOP within one tick."""
    with Proc() as r:
        _random_sequence(r, seq)


class _Tally:
    def __init__(self):
        self.sequences = self.commands = 0

    def __str__(self) -> str:
        return (f"random operator sequences: {self.sequences} sequences, {self.commands} "
                "commands, no exception, every refusal with a reason, e-stop -> ESTOP in 1 tick")


TALLY = _Tally()


def _random_sequence(r: Proc, seq) -> None:
    if TALLY.sequences == 0:
        from tests.conftest import record_figure
        record_figure(TALLY)
    TALLY.sequences += 1
    TALLY.commands += len(seq)
    for i, (kind, lease, rid, wait, length) in enumerate(seq):
        r.raw(kind, lease, rid, steps=2, step_length=length,
              impulse_ns=10.0, push_direction="left", push_duration_s=0.1)
        before = r.state
        r.ticks(1)
        if kind == "estop" and before not in (State.SHUTDOWN, State.DAMPING, State.EXIT):
            assert r.state is State.ESTOP, (before, r.state)
            r.ticks(1)
            assert not r.robot.powered()
        r.ticks(wait)
    assert all(a.accepted or a.reason for a in r.acks)
    assert set(r.robot.modes) <= {int(JointMode.DAMPING), int(JointMode.IMPEDANCE)}
    if r.state in (State.FAULT, State.ESTOP, State.INIT, State.READY):
        assert not r.robot.powered()


def test_a_lease_that_did_not_command_the_walk_does_not_stop_it():
    """A walk of the controller's --script (a file on this machine) goes on when an
    operator takes the lease and lets it go: only the walk of a lost lease stops."""
    with Proc() as r:
        r.to_stand()
        r.raw("release", 11, 3)
        r.ticks(2)
        r.p.handle_command(OperatorCommand(K.WALK, steps=0), source="script")
        r.ticks(5)
        r.raw("take", 33, 1, operator_name="bob")
        r.ticks(2)
        r.raw("release", 33, 2, operator_name="bob")
        r.ticks(300)                       # and nobody heartbeats either
        assert r.state is State.WALK
        assert any("released by bob" in e and "no change" in e for e in r.p.lease_events)


def test_a_lan_reachable_config_requires_the_hmac_key(tmp_path, capsys, write_toml):
    from robot.config import ConfigError, read_toml
    from hil.controller_process import main
    d = read_toml(CONFIG)
    d["controller"] = str(ROOT / "config" / "controller.toml")
    d["buses"] = str(ROOT / "config" / "buses.toml")
    d["lcm"]["max_ttl"] = 1
    lan = write_toml("lan.toml", d)
    with pytest.raises(ConfigError, match="lcm.max_ttl = 1 .* lcm.hmac_key_file is required"):
        load_process_config(lan)
    short = tmp_path / "short.key"
    short.write_bytes(b"too short")
    d["lcm"]["hmac_key_file"] = str(short)
    keyed = write_toml("keyed.toml", d)
    assert load_process_config(keyed).process.lcm.hmac_key_file == str(short)
    assert main(["--config", str(keyed)]) == 2            # read at start: refused, nothing opened
    assert "lcm.hmac_key_file" in capsys.readouterr().err

"""Which operator command is believed: de-duplication and anti-replay of request ids,
and HMAC authentication (required on a LAN-reachable configuration), through the
controller process of ``tests/operator_process.py``. Attacks are raw
``operator_command_t`` bytes from a second publisher; the outcome is read from what
the process sent to the robot. An e-stop is never refused, signed or not.
"""
from __future__ import annotations

import pytest

from lcmtypes.command_channel import CommandClient
from hil.process_config import load_process_config
from hil.state_machine import State
from lcmtypes import auth, channels
from lcmtypes.hubo_lcm import operator_command_t
from lcmtypes.messages import OperatorCommand, OperatorCommandKind as K
from tests.operator_process import CONFIG, KEY, ROOT, Proc

pytestmark = pytest.mark.timeout(120)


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

"""The grouped CAN FD layout's frames (BOARD_CMD, BOARD_FB, FT_WRENCH, IMU_ALL): in
the DBC as CAN FD messages, their id layout, and the codec bit-exact with the DBC
through cantools (random values, any payload, saturation, NaN/inf, wrong lengths),
each slot bit for bit its per-device frame."""
from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers import codec, dbc
from drivers import grouped_codec as gc
from drivers import protocol as p
from tests.test_can_dbc import DB, SETTINGS, field_strategy

GROUPED_MESSAGE = {"board_cmd": "BOARD_CMD_L_SHANK", "board_fb": "BOARD_FB_R_HIP",
                   "ft_wrench": "FT_WRENCH_RIGHT", "imu_all": "IMU_ALL_PELVIS"}
VEC3 = ("ft_force", "ft_torque", "imu_gyro", "imu_accel")


def slot_args(spec: p.FrameSpec, values: dict) -> list[tuple]:
    """DBC signal values (``<field>_<i>``) -> the codec's per-slot argument tuples."""
    out = []
    for i, s in enumerate(spec.slots):
        out.append(tuple(values[f"{f.name}_{i}"] for f in s.fields))
    return out


def encode(kind: str, values: dict) -> bytes:
    slots = slot_args(p.GROUPED_BY_KIND[kind], values)
    enc = gc.GROUPED_ENCODERS[kind]
    return enc(slots) if kind.startswith("board") else enc(*slots)


def as_signals(kind: str, decoded: tuple) -> dict:
    """The codec's per-slot NamedTuples -> DBC signal values."""
    spec = p.GROUPED_BY_KIND[kind]
    out = {}
    for i, (s, v) in enumerate(zip(spec.slots, decoded)):
        d = v._asdict()
        if s.kind in VEC3:
            n = [f.name for f in s.fields]
            d = {n[0]: d["x"], n[1]: d["y"], n[2]: d["z"], "saturation": d["saturation"],
                 "counter": d["counter"]}
        out.update({f"{k}_{i}": x for k, x in d.items()})
    return out


def values_strategy(kind: str):
    spec = p.GROUPED_BY_KIND[kind]
    return st.fixed_dictionaries({
        f"{f.name}_{i}": field_strategy(s.kind, f)
        for i, s in enumerate(spec.slots) for f in s.fields})


# ------------------------------------------------------------- contract
def test_grouped_messages_are_can_fd_with_the_protocol_ids_and_lengths():
    msgs = {m.name: m for m in DB.messages}
    grouped = [m for m in DB.messages if m.is_fd]
    assert len(grouped) == 2 * len(p.BOARD_NODES) + len(p.FT_NODES) + len(p.IMU_NODES)
    for m in grouped:
        kind = codec.kind_of(m.frame_id)
        spec = p.GROUPED_BY_KIND[kind]
        assert m.length == spec.dlc == sum(s.dlc for s in spec.slots) and m.length in (16, 24)
        assert not m.is_extended_frame
        assert p.is_feedback_id(m.frame_id) == (spec.sender == "device"), m.name
        assert (m.senders == ["HOST"]) == (spec.sender == "host"), m.name
    assert not any(m.is_fd for m in DB.messages if m.length <= 8)
    # commands above all feedback in arbitration, SYNC / ESTOP above everything
    assert max(msgs[f"BOARD_CMD_{b.upper()}"].frame_id for b in p.BOARD_NODES) < 0x400
    assert min(m.frame_id for m in grouped) > p.SYNC_ID
    assert set(p.BOARD_NODES.values()).isdisjoint(
        set(p.MOTOR_NODES.values()) | set(p.FT_NODES.values()) | set(p.IMU_NODES.values()))
    for board, joints in p.BOARD_SLOTS.items():
        assert msgs[f"BOARD_FB_{board.upper()}"].senders == [f"BOARD_{board.upper()}"]
        assert len(joints) == 3 and all(j in p.MOTOR_NODES for j in joints)
    assert sorted(j for js in p.BOARD_SLOTS.values() for j in js) == sorted(p.MOTOR_NODES)


def test_each_slot_is_its_per_device_frame_bit_for_bit():
    for spec in p.GROUPED_FRAMES:
        at = 0
        for i, s in enumerate(spec.slots):
            for f in s.fields:
                g = p.field(spec, f"{f.name}_{i}")
                assert (g.start, g.length, g.signed, g.scale) == \
                    (at + f.start, f.length, f.signed, f.scale)
            at += 64
    cmds = [(0.1 * k, -0.5, 100.0 * k, 2.0, -3.0 + k, k) for k in range(3)]
    assert gc.encode_board_cmd(cmds) == b"".join(codec.encode_motor_cmd(*c) for c in cmds)
    fbs = [(0.1 * k, -0.5, 3.0, 2, 77) for k in range(3)]
    assert gc.encode_board_fb(fbs) == b"".join(codec.encode_motor_fb(*f) for f in fbs)
    f, t = (1.0, 2.0, 3.0, 0, 9), (0.1, 0.2, 0.3, 1, 9)
    assert gc.encode_ft_wrench(f, t) == codec.encode_ft_force(*f) + codec.encode_ft_torque(*t)
    q, g, a = (1.0, 0.0, 0.0, 0.0, 5), (0.1, 0.2, 0.3, 0, 5), (0.0, 0.0, 9.81, 0, 5)
    assert gc.encode_imu_all(q, g, a) == (codec.encode_imu_quat(*q) + codec.encode_imu_gyro(*g)
                                             + codec.encode_imu_accel(*a))


def test_protocol_doc_describes_the_grouped_layout():
    doc = (dbc.DBC_PATH.parent / "PROTOCOL.md").read_text()
    assert dbc.frame_tables() in doc
    assert "## Grouped layout (CAN FD)" in doc
    assert doc.index("## Grouped layout (CAN FD)") < doc.index("## Frames")
    for spec in p.GROUPED_FRAMES:
        assert f"### `{spec.kind}`" in doc


# ---------------------------------------------------- codec == DBC (random)
@pytest.mark.parametrize("kind", sorted(GROUPED_MESSAGE))
def test_grouped_codec_encode_equals_dbc(kind):
    msg = DB.get_message_by_name(GROUPED_MESSAGE[kind])

    @SETTINGS
    @given(values_strategy(kind))
    def check(values):
        ours = encode(kind, values)
        assert ours == msg.encode(values, scaling=True, strict=True)
        back = as_signals(kind, gc.GROUPED_DECODERS[kind](ours))
        assert back == msg.decode(ours, decode_choices=False, scaling=True)
        if kind in gc.GROUPED_UNPACKERS:
            assert gc.GROUPED_UNPACKERS[kind](ours) == tuple(
                tuple(v) for v in gc.GROUPED_DECODERS[kind](ours))
        # the generic decode by id
        d = codec.decode(msg.frame_id, ours)
        assert (d.kind, d.node) == (kind, msg.frame_id & p.NODE_MASK)

    check()


@pytest.mark.parametrize("kind", sorted(GROUPED_MESSAGE))
def test_grouped_codec_decode_equals_dbc_for_any_payload(kind):
    msg = DB.get_message_by_name(GROUPED_MESSAGE[kind])
    n = p.GROUPED_BY_KIND[kind].dlc

    @SETTINGS
    @given(st.binary(min_size=n, max_size=n))
    def check(data):
        assert as_signals(kind, gc.GROUPED_DECODERS[kind](data)) == \
            msg.decode(data, decode_choices=False, scaling=True)

    check()


@pytest.mark.parametrize("kind", sorted(GROUPED_MESSAGE))
def test_grouped_saturation_equals_dbc_of_clipped(kind):
    msg = DB.get_message_by_name(GROUPED_MESSAGE[kind])
    floats = [f for f in p.GROUPED_BY_KIND[kind].fields if f.scale != 1.0]

    @SETTINGS
    @given(values_strategy(kind), st.data())
    def check(values, data):
        over, clipped = dict(values), dict(values)
        for f in floats:
            span = f.maximum - f.minimum
            v = data.draw(st.one_of(st.floats(f.maximum + 1e-9, f.maximum + 100 * span),
                                    st.floats(f.minimum - 100 * span, f.minimum - 1e-9)))
            over[f.name] = v
            clipped[f.name] = f.maximum if v > f.maximum else f.minimum
        assert encode(kind, over) == msg.encode(clipped, scaling=True, strict=True)

    check()


@pytest.mark.parametrize("kind", sorted(GROUPED_MESSAGE))
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_grouped_non_finite_refused_naming_slot_and_field(kind, bad):
    spec = p.GROUPED_BY_KIND[kind]
    good = {f.name: 0 for f in spec.fields}
    last = len(spec.slots) - 1
    s = spec.slots[last]
    f = next(x for x in s.fields if x.scale != 1.0)
    with pytest.raises(ValueError, match=rf"{kind} slot {last}: {s.kind}\.{f.name} is not finite"):
        encode(kind, dict(good, **{f"{f.name}_{last}": bad}))


@pytest.mark.parametrize("kind", sorted(GROUPED_MESSAGE))
def test_grouped_wrong_length_refused(kind):
    n = p.GROUPED_BY_KIND[kind].dlc
    for bad in (0, 8, n - 1, n + 1, 64):
        with pytest.raises(codec.FrameError, match=rf"{kind}: expected dlc {n}, got {bad}"):
            gc.GROUPED_DECODERS[kind](bytes(bad))
        if kind in gc.GROUPED_UNPACKERS:
            with pytest.raises(codec.FrameError, match=rf"{kind}: expected dlc {n}"):
                gc.GROUPED_UNPACKERS[kind](bytes(bad))
    with pytest.raises(ValueError, match="slots, expected"):
        gc.encode_board_cmd([(0, 0, 0, 0, 0, 0)] * 2)


def test_grouped_ids_resolve_by_node_and_free_ids_stay_unknown():
    assert codec.kind_of(p.frame_id(p.Func.GROUPED_FB, p.BOARD_NODES["l_hip"])) == "board_fb"
    assert codec.kind_of(p.frame_id(p.Func.GROUPED_FB, p.FT_NODES["left"])) == "ft_wrench"
    assert codec.kind_of(p.frame_id(p.Func.GROUPED_FB, p.IMU_NODES["pelvis"])) == "imu_all"
    assert codec.kind_of(p.frame_id(p.Func.BOARD_CMD, p.BOARD_NODES["r_shank"])) == "board_cmd"
    for arb in (p.frame_id(p.Func.GROUPED_FB, 1), p.frame_id(p.Func.BOARD_CMD, 0x20),
                p.frame_id(6, 0x40), p.frame_id(p.Func.GROUPED_FB, 0x44)):
        with pytest.raises(codec.FrameError, match="unknown function code"):
            codec.decode(arb, bytes(24))

"""The DBC is the contract: it is up to date, its id layout follows the protocol
principles, and the struct codec is bit-exact with it (through cantools) for random
valid values, saturation, NaN/inf rejection and malformed frames."""
from __future__ import annotations

import math

import cantools
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers import codec, dbc
from drivers import protocol as p

SETTINGS = settings(derandomize=True, max_examples=150, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])

DB = dbc.load()
# one representative DBC message per frame kind (node ids differ only in the id)
KIND_MESSAGE = {
    "sync": "SYNC", "estop": "ESTOP", "motor_cmd": "MOTOR_CMD_L_KNEE",
    "motor_mode": "MOTOR_MODE_L_KNEE", "clear_fault": "CLEAR_FAULT_L_KNEE",
    "ft_tare": "FT_TARE_LEFT", "motor_fb": "MOTOR_FB_R_ANKLE_ROLL",
    "motor_status": "MOTOR_STATUS_R_HIP_YAW", "ft_force": "FT_FORCE_RIGHT",
    "ft_torque": "FT_TORQUE_LEFT", "imu_quat": "IMU_QUAT_PELVIS",
    "imu_gyro": "IMU_GYRO_PELVIS", "imu_accel": "IMU_ACCEL_PELVIS",
}
KEYS = {"estop": p.ESTOP_KEY, "clear_fault": p.CLEAR_FAULT_KEY, "ft_tare": p.TARE_KEY}
VEC3 = ("ft_force", "ft_torque", "imu_gyro", "imu_accel")


def codec_kwargs(kind: str, values: dict) -> dict:
    """DBC signal values -> codec encoder keyword arguments."""
    if kind in VEC3:
        names = [f.name for f in p.FRAME_BY_KIND[kind].fields]
        return {"x": values[names[0]], "y": values[names[1]], "z": values[names[2]],
                "saturation": values["saturation"], "counter": values["counter"]}
    return dict(values)


def decoded_as_signals(kind: str, value) -> dict:
    d = value._asdict()
    if kind in VEC3:
        names = [f.name for f in p.FRAME_BY_KIND[kind].fields]
        d = {names[0]: d["x"], names[1]: d["y"], names[2]: d["z"],
             "saturation": d["saturation"], "counter": d["counter"]}
    return d


def field_strategy(kind: str, f: p.FieldSpec):
    if kind in KEYS and f.name == "key":
        return st.just(KEYS[kind])
    if kind == "motor_mode" and f.name == "mode":
        return st.sampled_from([0, 1, 2])
    if f.scale == 1.0:
        return st.integers(f.raw_min, f.raw_max)
    return st.floats(f.minimum, f.maximum, allow_nan=False, allow_infinity=False)


def frame_values(kind: str):
    spec = p.FRAME_BY_KIND[kind]
    return st.fixed_dictionaries({f.name: field_strategy(kind, f) for f in spec.fields})


# ------------------------------------------------------------- contract
def test_dbc_file_is_up_to_date():
    assert dbc.DBC_PATH.read_bytes().decode() == dbc.render(), \
        "drivers/hubo.dbc is stale: run python -m drivers.dbc"
    assert dbc.main(["--check"]) == 0


def test_dbc_loads_and_describes_every_frame_of_every_device():
    assert {m.name for m in DB.messages} >= set(KIND_MESSAGE.values())
    n_devices = len(p.MOTOR_NODES) * len(p.MOTOR_FRAMES) + len(p.FT_NODES) * len(p.FT_FRAMES) \
        + len(p.IMU_NODES) * len(p.IMU_FRAMES)
    per_device = [m for m in DB.messages if not m.is_fd]    # the grouped layout's are FD
    assert len(per_device) == n_devices + 2
    for m in per_device:
        spec = p.FRAME_BY_KIND[m.name.split("_")[0].lower() if m.name in ("SYNC", "ESTOP")
                               else codec.kind_of(m.frame_id)]
        assert m.length == spec.dlc, m.name
        assert not m.is_extended_frame


def test_id_layout_commands_and_feedback_disjoint_sync_estop_highest_priority():
    ids = {m.name: m.frame_id for m in DB.messages}
    assert ids["ESTOP"] == 0 and ids["SYNC"] == 1
    assert min(v for k, v in ids.items() if k not in ("ESTOP", "SYNC")) > ids["SYNC"]
    for m in DB.messages:
        if m.name in ("SYNC", "ESTOP"):
            continue
        kind = codec.kind_of(m.frame_id)
        sender = (p.FRAME_BY_KIND.get(kind) or p.GROUPED_BY_KIND[kind]).sender
        assert p.is_feedback_id(m.frame_id) == (sender == "device"), m.name
        assert (m.senders == ["HOST"]) == (sender == "host"), m.name
    assert len(set(ids.values())) == len(ids)


# ---------------------------------------------------- codec == DBC (random)
@pytest.mark.parametrize("kind", sorted(KIND_MESSAGE))
def test_codec_encode_equals_dbc(kind):
    msg = DB.get_message_by_name(KIND_MESSAGE[kind])

    @SETTINGS
    @given(frame_values(kind))
    def check(values):
        ours = codec.ENCODERS[kind](**codec_kwargs(kind, values))
        theirs = msg.encode(values, scaling=True, strict=True)
        assert ours == theirs, (values, ours.hex(), theirs.hex())
        back = decoded_as_signals(kind, codec.DECODERS[kind](ours))
        assert back == msg.decode(ours, decode_choices=False, scaling=True)

    check()


@pytest.mark.parametrize("kind", sorted(KIND_MESSAGE))
def test_codec_decode_equals_dbc_for_any_payload(kind):
    msg = DB.get_message_by_name(KIND_MESSAGE[kind])
    spec = p.FRAME_BY_KIND[kind]

    @SETTINGS
    @given(st.binary(min_size=spec.dlc, max_size=spec.dlc))
    def check(data):
        if kind in KEYS:
            data = bytes([KEYS[kind]]) + data[1:]
        ours = decoded_as_signals(kind, codec.DECODERS[kind](data))
        assert ours == msg.decode(data, decode_choices=False, scaling=True)

    check()


def test_generic_encode_decode_round_trip_with_ids():
    arb, data = codec.encode("motor_fb", p.MOTOR_NODES["r_knee"], position=0.5, velocity=-1.0,
                             torque=12.0, status=2, counter=77)
    assert arb == DB.get_message_by_name("MOTOR_FB_R_KNEE").frame_id
    d = codec.decode(arb, data)
    assert (d.kind, d.node) == ("motor_fb", p.MOTOR_NODES["r_knee"])
    assert d.value == codec.MotorFb(0.5, -1.0, 12.0, 2, 77)
    assert DB.decode_message(arb, data, decode_choices=False) == d.value._asdict()


# ------------------------------------------------------------ saturation
def _float_fields(kind):
    return [f for f in p.FRAME_BY_KIND[kind].fields if f.scale != 1.0]


@pytest.mark.parametrize("kind", sorted(k for k in KIND_MESSAGE if _float_fields(k)))
def test_saturation_at_range_limits_equals_dbc_of_clipped(kind):
    msg = DB.get_message_by_name(KIND_MESSAGE[kind])
    spec = p.FRAME_BY_KIND[kind]

    @SETTINGS
    @given(frame_values(kind), st.data())
    def check(values, data):
        over = dict(values)
        clipped = dict(values)
        for f in _float_fields(kind):
            span = f.maximum - f.minimum
            v = data.draw(st.one_of(st.floats(f.maximum + 1e-9, f.maximum + 100 * span),
                                    st.floats(f.minimum - 100 * span, f.minimum - 1e-9),
                                    st.sampled_from([1e300, -1e300])))
            over[f.name] = v
            clipped[f.name] = f.maximum if v > f.maximum else f.minimum
        ours = codec.ENCODERS[kind](**codec_kwargs(kind, over))
        assert ours == msg.encode(clipped, scaling=True, strict=True)
        back = decoded_as_signals(kind, codec.DECODERS[kind](ours))
        for f in _float_fields(kind):
            assert back[f.name] == clipped[f.name]

    check()
    assert spec.dlc == msg.length


def test_saturation_bits_flag_axes_at_limit():
    lim = codec.VEC3_LIMITS["ft_force"][2]
    assert codec.saturation_bits("ft_force", 0.0, 5000.0, -5000.0) == 0b110
    assert codec.saturation_bits("ft_force", 0.0, 3000.0, -3000.0) == 0
    assert codec.saturation_bits("ft_force", lim, 0.0, 0.0) == 0b001
    assert codec.saturation_bits("ft_torque", 1.0, 2.0, 3.0) == 0


def test_stated_ranges_and_resolutions():
    """The figures PROTOCOL.md states."""
    f = {(k.kind, x.name): x for k in p.FRAMES for x in k.fields}
    assert f[("ft_force", "fz")].scale == 1 / 8 and f[("ft_force", "fz")].minimum == -4096
    assert f[("ft_torque", "tz")].scale == 1 / 128 and f[("ft_torque", "tz")].minimum == -256
    assert f[("motor_cmd", "position")].minimum == -4.0
    # the controller's gains and the model's torque limits are representable exactly
    for kp in (5000.0, 1500.0, 60.0):
        assert f[("motor_cmd", "kp")].maximum >= kp and (kp / f[("motor_cmd", "kp")].scale) % 1 == 0
    for kd in (40.0, 15.0, 3.0):
        assert f[("motor_cmd", "kd")].maximum >= kd and (kd / f[("motor_cmd", "kd")].scale) % 1 == 0
    assert f[("motor_cmd", "torque_ff")].minimum <= -300 and f[("motor_fb", "torque")].maximum >= 300
    assert f[("motor_fb", "position")].maximum >= 2.4 and f[("motor_fb", "position")].minimum <= -1.8
    assert f[("motor_cmd", "counter")].length == 4
    assert sum(x.length for x in p.MOTOR_CMD.fields) == 64


# ---------------------------------------------------------- NaN / inf
@pytest.mark.parametrize("kind", sorted(k for k in KIND_MESSAGE if _float_fields(k)))
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_rejected_naming_the_field(kind, bad):
    spec = p.FRAME_BY_KIND[kind]
    good = {f.name: (KEYS.get(kind, 0) if f.name == "key" else 0) for f in spec.fields}
    for f in _float_fields(kind):
        values = dict(good, **{f.name: bad})
        kw = codec_kwargs(kind, values)
        with pytest.raises(ValueError, match=rf"{kind}\.{f.name} is not finite"):
            codec.ENCODERS[kind](**kw)


def test_integer_fields_out_of_range_rejected_counters_roll():
    with pytest.raises(ValueError, match=r"motor_mode\.mode"):
        codec.encode_motor_mode(256, 0)
    with pytest.raises(ValueError, match=r"motor_fb\.status"):
        codec.encode_motor_fb(0, 0, 0, -1, 0)
    with pytest.raises(ValueError, match=r"motor_status\.state"):
        codec.encode_motor_status(16, 0, 0, 0, 0, 0)
    assert codec.decode_motor_cmd(codec.encode_motor_cmd(0, 0, 0, 0, 0, 17)).counter == 1
    assert codec.decode_sync(codec.encode_sync(257)).counter == 1


# ----------------------------------------------------------- malformed
@pytest.mark.parametrize("kind", sorted(KIND_MESSAGE))
def test_wrong_dlc_rejected(kind):
    dlc = p.FRAME_BY_KIND[kind].dlc
    for n in (0, dlc - 1, dlc + 1):
        if n < 0 or n == dlc:
            continue
        with pytest.raises(codec.FrameError, match=rf"{kind}: expected dlc {dlc}, got {n}"):
            codec.DECODERS[kind](bytes(n))


def test_wrong_or_unknown_id_rejected():
    for arb in (0x280, 0x300, 0x780, 0x002, p.frame_id(p.Func.MOTOR_FB, 0)):
        with pytest.raises(codec.FrameError, match="unknown function code"):
            codec.decode(arb, bytes(8))
    with pytest.raises(codec.FrameError, match="11-bit"):
        codec.decode(0x800, bytes(8))
    with pytest.raises(codec.FrameError, match="extended"):
        codec.decode(0x401, bytes(8), is_extended_id=True)
    with pytest.raises(codec.FrameError, match="remote"):
        codec.decode(0x401, bytes(8), is_remote_frame=True)
    # right id, wrong length for that id
    with pytest.raises(codec.FrameError, match="motor_status: expected dlc 7"):
        codec.decode(p.frame_id(p.Func.MOTOR_STATUS, 3), bytes(8))


def test_bad_key_rejected():
    with pytest.raises(codec.FrameError, match="estop: bad key"):
        codec.decode_estop(bytes([0x00, 1]))
    with pytest.raises(codec.FrameError, match="clear_fault: bad key"):
        codec.decode(p.frame_id(p.Func.CLEAR_FAULT, 1), bytes([0xC0, 1]))
    assert codec.decode_ft_tare(codec.encode_ft_tare(9)).counter == 9


def test_cantools_rejects_what_codec_saturates_strict_contract():
    """Sanity: the DBC's [min|max] are the codec's saturation limits."""
    msg = DB.get_message_by_name("MOTOR_CMD_L_KNEE")
    with pytest.raises(cantools.database.EncodeError):
        msg.encode({"position": 5.0, "velocity": 0, "kp": 0, "kd": 0, "torque_ff": 0,
                    "counter": 0}, strict=True)
    assert codec.decode_motor_cmd(codec.encode_motor_cmd(5.0, 0, 0, 0, 0, 0)).position == \
        msg.get_signal_by_name("position").maximum


def test_protocol_doc_frame_tables_match_the_protocol():
    doc = (dbc.DBC_PATH.parent / "PROTOCOL.md").read_text()
    assert dbc.frame_tables() in doc, "drivers/PROTOCOL.md frame tables are stale"
    for code in p.Fault:
        assert f"| {int(code)} | {code.name} |" in doc


# ------------------------------------------------- hot paths of the codec
FEEDBACK = sorted(codec.UNPACKERS)


def test_unpackers_cover_every_device_frame():
    assert set(FEEDBACK) == {f.kind for f in p.FRAMES if f.sender == "device"}


@pytest.mark.parametrize("kind", FEEDBACK)
def test_unpacker_equals_decoder_and_dbc_for_any_payload(kind):
    """The plain-tuple decoders the host's receive path uses are the NamedTuple
    decoders' fields in order (counter last) and cantools' signal values."""
    msg = DB.get_message_by_name(KIND_MESSAGE[kind])
    spec = p.FRAME_BY_KIND[kind]
    unpack = codec.UNPACKERS[kind]

    @SETTINGS
    @given(st.binary(min_size=spec.dlc, max_size=spec.dlc))
    def check(data):
        t = unpack(data)
        assert type(t) is tuple
        nt = codec.DECODERS[kind](data)
        assert t == tuple(nt) and t[-1] == nt.counter
        assert decoded_as_signals(kind, nt) == msg.decode(data, decode_choices=False, scaling=True)

    check()


@pytest.mark.parametrize("kind", FEEDBACK)
def test_unpacker_round_trips_the_encoder(kind):
    rng = __import__("random").Random(3)
    spec = p.FRAME_BY_KIND[kind]
    for _ in range(200):
        values = {}
        for f in spec.fields:
            if f.scale == 1.0:
                values[f.name] = rng.randint(f.raw_min, f.raw_max)
            else:      # a multiple of the resolution: exact both ways
                values[f.name] = rng.randint(f.raw_min, f.raw_max) * f.scale
        kw = codec_kwargs(kind, values)
        data = codec.ENCODERS[kind](**kw)
        back = codec.UNPACKERS[kind](data)
        names = type(codec.DECODERS[kind](data))._fields
        assert back == tuple(kw[n] for n in names), (kind, values, back)


@pytest.mark.parametrize("kind", FEEDBACK)
def test_unpacker_rejects_wrong_dlc_naming_the_frame(kind):
    dlc = p.FRAME_BY_KIND[kind].dlc
    for n in (0, 1, dlc - 1, dlc + 1, 64):
        if n == dlc:
            continue
        with pytest.raises(codec.FrameError, match=rf"^{kind}: expected dlc {dlc}, got {n}$"):
            codec.UNPACKERS[kind](bytes(n))


ENCODED_FLOAT_KINDS = ("motor_cmd", "motor_fb", "ft_force", "ft_torque", "imu_gyro",
                       "imu_accel", "imu_quat")


@pytest.mark.parametrize("kind", ENCODED_FLOAT_KINDS)
def test_in_range_fast_path_equals_the_checked_path_for_numpy_and_limits(kind):
    """The in-range path (one comparison chain, inline rounding) gives the bytes of
    the per-field path (``_fixed``: float(), saturate, round) -- for Python and numpy
    floats, ints, values exactly at the limits, just inside them and -0.0 -- and both
    equal the DBC."""
    import numpy as np
    msg = DB.get_message_by_name(KIND_MESSAGE[kind])
    spec = p.FRAME_BY_KIND[kind]
    floats = _float_fields(kind)

    def reference(values: dict) -> bytes:
        """The frame through the per-field checked path, field by field."""
        raw = 0
        for f in spec.fields:
            v = values[f.name]
            if f.scale != 1.0:
                r = codec._fixed(kind, f.name, v, 1.0 / f.scale, f.minimum, f.maximum)
            else:
                r = int(v)
            raw |= (r & ((1 << f.length) - 1)) << f.start
        return raw.to_bytes(spec.dlc, "little")

    rng = __import__("random").Random(11)
    def specials(f):
        """The limits, half a resolution inside them (ties round to even), zeros."""
        vs = [f.minimum, f.maximum, f.minimum + f.scale / 2, f.maximum - f.scale / 2, -0.0,
              0.0, f.scale * 0.5, f.scale * 1.5, -f.scale * 0.5, -f.scale * 1.5]
        return [v for v in vs if f.minimum <= v <= f.maximum]
    for trial in range(300):
        values = {}
        for f in spec.fields:
            if f.scale == 1.0:
                values[f.name] = KEYS.get(kind, rng.randint(0, f.raw_max)) if f.name == "key" \
                    else rng.randint(0, min(f.raw_max, 255))
            elif trial % 3 == 0:
                values[f.name] = rng.choice(specials(f))
            else:
                values[f.name] = rng.uniform(f.minimum, f.maximum)
        ref = reference(values)
        assert ref == msg.encode(values, scaling=True, strict=True)
        for conv in (float, np.float64, np.float32):
            vv = dict(values)
            for f in floats:
                if conv is np.float32 and float(np.float32(vv[f.name])) != vv[f.name]:
                    continue            # float32 changes the value: not the same frame
                vv[f.name] = conv(vv[f.name])
            assert codec.ENCODERS[kind](**codec_kwargs(kind, vv)) == ref, (kind, conv, values)
        ints = {k: (int(v) if isinstance(v, float) and v.is_integer() else v)
                for k, v in values.items()}
        assert codec.ENCODERS[kind](**codec_kwargs(kind, ints)) == reference(ints)

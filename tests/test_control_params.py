"""The dataclass defaults of the control core's parameters are the shipped
config/controller.toml: `ControllerParams()` is the production controller, so a test
that builds it tests the limits production uses."""
import dataclasses

import pytest

from hil.control.params import ControllerParams, ServoGains
from hil.control.step_adjustment import AdjustorLimits
from hil.controller_config import load_controller_params


def differences(a, b, prefix=""):
    """Dotted names (with both values) of the fields where dataclasses a and b differ,
    recursing into nested dataclasses."""
    out = []
    for f in dataclasses.fields(a):
        u, v = getattr(a, f.name), getattr(b, f.name)
        if dataclasses.is_dataclass(u):
            out += differences(u, v, f"{prefix}{f.name}.")
        elif u != v or type(u) is not type(v):
            out.append(f"{prefix}{f.name}: {u!r} != {v!r}")
    return out


def test_every_default_is_the_shipped_toml():
    assert differences(load_controller_params(), ControllerParams()) == []


def test_the_comparison_names_a_differing_field_also_when_nested():
    p = ControllerParams()
    q = dataclasses.replace(p, com_k_per_m=45.0,
                            adjust=dataclasses.replace(p.adjust, deadband=0.01),
                            servo=dataclasses.replace(p.servo, swing_ankle_kp=60.0))
    assert differences(p, q) == ["com_k_per_m: 46.5 != 45.0", "adjust.deadband: 0.02 != 0.01",
                                 "servo.swing_ankle_kp: 150.0 != 60.0"]


@pytest.mark.parametrize("cls", [ControllerParams, AdjustorLimits, ServoGains])
def test_every_field_has_a_default(cls):
    missing = [f.name for f in dataclasses.fields(cls)
               if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
    assert missing == []

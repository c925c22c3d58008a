"""Typed configuration: missing, mistyped and out-of-range fields are named."""
import copy
import math
import re
import tomllib

import pytest

from robot.config import ConfigError, config_path
from hil.controller_config import load_controller_params


def _shipped() -> dict:
    with open(config_path("controller.toml"), "rb") as f:
        return tomllib.load(f)


def _set(d: dict, dotted: str, value) -> None:
    *tables, key = dotted.split(".")
    for t in tables:
        d = d[t]
    d[key] = value


def _drop(d: dict, dotted: str) -> None:
    *tables, key = dotted.split(".")
    for t in tables:
        d = d[t]
    del d[key]


def test_default_config_loads():
    p = load_controller_params()
    assert p.rate_hz == 500.0 and p.gait.step_time > p.gait.dsp_time


@pytest.mark.parametrize("edit, needle", [
    (lambda d: _set(d, "dT_cpt", 0.0), "dT_cpt"),
    (lambda d: _set(d, "com_height", "tall"), "com_height"),
    (lambda d: _drop(d, "kf"), "missing field kf"),
    (lambda d: _set(d, "gait.bogus", 1), "gait.bogus"),
    (lambda d: _set(d, "gait.step_time", math.nan), "gait.step_time"),
    (lambda d: _set(d, "gait.dsp_time", 0.9), "dsp_time"),
])
def test_bad_config_names_the_field(write_toml, edit, needle):
    d = copy.deepcopy(_shipped())
    edit(d)
    with pytest.raises(ConfigError, match=re.escape(needle)):
        load_controller_params(str(write_toml("c.toml", d)))


def test_the_shipped_values_written_back_load_unchanged(write_toml):
    assert load_controller_params(str(write_toml("c.toml", _shipped()))) == load_controller_params()


def test_not_toml(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text("rate_hz = = 3")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_controller_params(str(f))

"""Typed configuration: missing, mistyped and out-of-range fields are named."""
import re

import pytest

from robot.config import ConfigError, config_path
from hil.controller_config import load_controller_params


def _write(tmp_path, text):
    f = tmp_path / "c.toml"
    f.write_text(text)
    return str(f)


def _base():
    return open(config_path("controller.toml")).read()


def test_default_config_loads():
    p = load_controller_params()
    assert p.rate_hz == 500.0 and p.gait.step_time > p.gait.dsp_time


@pytest.mark.parametrize("edit, needle", [
    (lambda s: s.replace("dT_cpt = 0.10", "dT_cpt = 0.0"), "dT_cpt"),
    (lambda s: s.replace("com_height = 0.90", 'com_height = "tall"'), "com_height"),
    (lambda s: re.sub(r"(?m)^kf = .*$", "", s), "missing field kf"),
    (lambda s: s.replace("[gait]", "[gait]\nbogus = 1"), "gait.bogus"),
    (lambda s: re.sub(r"(?m)^step_time = [0-9.]+", "step_time = nan", s), "gait.step_time"),
    (lambda s: re.sub(r"(?m)^dsp_time = [0-9.]+", "dsp_time = 0.9", s), "dsp_time"),
])
def test_bad_config_names_the_field(tmp_path, edit, needle):
    with pytest.raises(ConfigError, match=re.escape(needle)):
        load_controller_params(_write(tmp_path, edit(_base())))


def test_not_toml(tmp_path):
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_controller_params(_write(tmp_path, "rate_hz = = 3"))

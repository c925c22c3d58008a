"""The shared fixtures and markers of tests/conftest.py do what they say."""
from __future__ import annotations

import dataclasses

import pytest

from robot.config import read_toml


def test_write_toml_round_trips_through_the_loader(write_toml):
    data = {"period_ms": 2.0, "lcm": {"url": "udpm://239.255.76.67:7667?ttl=0"}, "names": ["a", "b"]}
    path = write_toml("x.toml", data)
    assert read_toml(path) == data


def test_shipped_params_are_frozen_and_vary_by_replace(shipped_params):
    with pytest.raises(dataclasses.FrozenInstanceError):
        shipped_params.com_height = 1.0
    variant = dataclasses.replace(shipped_params, com_height=shipped_params.com_height + 0.01)
    assert variant.com_height != shipped_params.com_height and variant.gait == shipped_params.gait


def test_markers_are_given_by_module(request):
    from tests import conftest
    assert conftest.HIL_MODULES <= conftest.SLOW_MODULES
    assert request.node.get_closest_marker("slow") is None     # this module is in the short loop
    assert "test_hil_acceptance" in conftest.HIL_MODULES

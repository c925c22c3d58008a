"""The .lcm files, the committed generated Python and the regeneration check."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from lcmtypes import channels, regen, tools
from lcmtypes import hubo_lcm

ROOT = Path(__file__).resolve().parent.parent
TYPE_NAMES = ["command_ack_t", "controller_status_t", "controller_telemetry_t",
              "operator_command_t", "sim_command_t", "sim_ground_truth_t"]


def test_regen_check_passes_on_committed_bindings():
    res = subprocess.run([sys.executable, "-m", "lcmtypes.regen", "--check"], cwd=ROOT,
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stdout + res.stderr


def test_regen_check_detects_a_stale_or_edited_file(tmp_path):
    gen = regen.generate(tmp_path / "gen")
    assert regen.compare(gen, tools.GENERATED_DIR) == []
    # an edited file, a missing file and a stray file are all reported
    committed = tmp_path / "committed"
    committed.mkdir()
    for f in gen.glob("*.py"):
        (committed / f.name).write_text(f.read_text())
    p = committed / "command_ack_t.py"
    p.write_text(p.read_text().replace("self.accepted = False", "self.accepted = True"))
    (committed / "sim_command_t.py").unlink()
    (committed / "old_t.py").write_text("# stale\n")
    problems = "\n".join(regen.compare(gen, committed))
    assert "differs: command_ack_t.py" in problems
    assert "missing from" in problems and "sim_command_t.py" in problems
    assert "stale file" in problems and "old_t.py" in problems


def test_regen_check_ignores_only_the_lcm_gen_version_banner(tmp_path):
    gen = regen.generate(tmp_path / "gen")
    committed = tmp_path / "committed"
    committed.mkdir()
    for f in gen.glob("*.py"):
        text = f.read_text()
        if f.name == "__init__.py":
            assert "lcm-gen 1.5." in text
            text = text.replace("lcm-gen 1.5.", "lcm-gen 1.4.")
        (committed / f.name).write_text(text)
    assert regen.compare(gen, committed) == []


def test_generate_refuses_a_non_empty_directory(tmp_path):
    (tmp_path / "x").write_text("")
    with pytest.raises(RuntimeError, match="not empty"):
        regen.generate(tmp_path)


def test_every_lcm_file_has_its_generated_module():
    lcm_names = sorted(p.stem for p in tools.lcm_sources())
    assert lcm_names == TYPE_NAMES
    py_names = sorted(p.stem for p in tools.GENERATED_DIR.glob("*_t.py"))
    assert py_names == TYPE_NAMES
    for p in tools.lcm_sources():
        assert p.read_text().lstrip().startswith("package hubo_lcm;"), p


@pytest.mark.parametrize("name", TYPE_NAMES)
def test_every_type_has_utime_and_seq_and_round_trips(name):
    cls = getattr(hubo_lcm, name)
    assert cls.__slots__[:2] == ["utime", "seq"]
    assert cls.__typenames__[:2] == ["int64_t", "int64_t"]
    m = cls()
    m.utime, m.seq = 1_700_000_000_000_000, 42
    back = cls.decode(m.encode())
    assert (back.utime, back.seq) == (m.utime, m.seq)


def test_fingerprints_are_distinct():
    fps = {getattr(hubo_lcm, n)._get_packed_fingerprint() for n in TYPE_NAMES}
    assert len(fps) == len(TYPE_NAMES)


def test_telemetry_type_carries_the_fig8_quantities():
    t = hubo_lcm.controller_telemetry_t
    dims = dict(zip(t.__slots__, t.__dimensions__))
    for f, n in {"czmp_raw": 2, "czmp": 2, "zmp": 2, "cp": 2, "cp_ref": 2, "com": 3,
                 "com_vel": 2, "dp_czmp": 2, "delta_xi_eos": 2, "xi_eos": 2,
                 "foot_l": 3, "foot_r": 3, "foot_l_des": 3, "foot_r_des": 3,
                 "ankle_tau_des": 4, "ankle_tau_meas": 4, "q": 12, "qd": 12, "tau": 12}.items():
        assert dims[f] == [n], f
    for f in ("delta_t", "support", "step_index", "steps_completed", "zmp_alpha",
              "lateness_us", "compute_us", "overruns", "t", "tick", "phase"):
        assert dims[f] is None, f


def test_channels_and_urls():
    assert channels.DEFAULT_HIL_URL == "udpm://239.255.76.67:7667?ttl=0"
    assert channels.udpm_url(7701) == "udpm://239.255.76.67:7701?ttl=0"
    assert channels.MEMQ_URL == "memq://"
    assert len(set(channels.ALL_CHANNELS)) == len(channels.ALL_CHANNELS)
    with pytest.raises(ValueError):
        channels.udpm_url(0)
    assert channels.resolve_url("memq://") == "memq://"


def test_resolve_url_prefers_env_over_default(monkeypatch):
    monkeypatch.delenv("LCM_DEFAULT_URL", raising=False)
    assert channels.resolve_url() == channels.DEFAULT_HIL_URL
    monkeypatch.setenv("LCM_DEFAULT_URL", "memq://")
    assert channels.resolve_url() == "memq://"

"""Fig. 8 plot: series container, figure, LCM log reader and the CLI."""
from __future__ import annotations

import lcm
import numpy as np
import pytest

from robot.types import Telemetry
from hil.plot import Fig8Series, main, plot_fig8, series_from_log
from lcmtypes import channels, codec
from lcmtypes.messages import PushParams, SimCommand, SimCommandKind

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def walking_in_place(n: int = 400, dt: float = 0.01, push_t: float = 2.0) -> list[Telemetry]:
    """A synthetic lateral push while walking in place (shapes like Fig. 8-(a))."""
    out = []
    for i in range(n):
        t = i * dt
        k = int(t / 0.8)
        y_sup = 0.1 if k % 2 == 0 else -0.1
        push = 0.0 if t < push_t else 0.08 * np.exp(-(t - push_t) / 0.6)
        raw = np.array([0.0, y_sup + 2.5 * push])
        czmp = np.array([0.0, np.clip(raw[1], y_sup - 0.07, y_sup + 0.07)])
        cp = np.array([0.0, 0.6 * y_sup * np.sin(np.pi * (t % 0.8) / 0.8) + push])
        out.append(Telemetry(t=t, cp=cp, cp_ref=0.8 * cp, czmp_raw=raw, czmp=czmp, zmp=czmp,
                             dp_czmp=czmp - raw, delta_xi_eos=np.array([0.0, 0.5 * push]),
                             delta_t=-0.5 * push, foot_l=np.array([0.0, 0.1, 0.0]),
                             foot_r=np.array([0.0, -0.1, 0.0]),
                             foot_l_des=np.array([0.0, 0.1 + push, 0.0]),
                             foot_r_des=np.array([0.0, -0.1, 0.0])))
    return out


def assert_png(path, min_bytes=20_000):
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC and len(data) > min_bytes
    import matplotlib.image as mpimg
    img = mpimg.imread(str(path))
    assert img.shape[0] > 600 and img.shape[1] > 800
    assert img[..., :3].std() > 0.05          # not a blank canvas


def write_log(path, samples, push_at_index=None):
    log = lcm.EventLog(str(path), "w", overwrite=True)
    t0 = 1_700_000_000_000_000
    for i, s in enumerate(samples):
        ts = t0 + int(s.t * 1e6)
        log.write_event(ts, channels.TELEMETRY, codec.telemetry_to_lcm(s, seq=i).encode())
        if i == push_at_index:
            cmd = SimCommand(SimCommandKind.PUSH, 1, push=PushParams(30.0, "left", 0.1))
            log.write_event(ts + 1, channels.SIM_COMMAND, codec.encode(cmd))
        if i % 50 == 0:
            log.write_event(ts, channels.LOG_SYNC, b"HUBO_LOG_SYNC:x")      # ignored
            log.write_event(ts, "OTHER", b"\x01\x02")                         # ignored
    log.close()


def test_series_validates_shapes():
    s = Fig8Series.from_telemetry(walking_in_place(10))
    assert len(s) == 10 and s.czmp.shape == (10, 2) and s.foot_l.shape == (10, 3)
    with pytest.raises(ValueError, match=r"Fig8Series.cp: expected shape \(10, 2\)"):
        Fig8Series(**{**s.__dict__, "cp": np.zeros((10, 3))})
    with pytest.raises(ValueError, match="delta_t"):
        Fig8Series(**{**s.__dict__, "delta_t": np.zeros(9)})


def test_window():
    s = Fig8Series.from_telemetry(walking_in_place(400), push_times=[2.0])
    w = s.window(1.0, 2.5)
    assert w.t[0] >= 1.0 and w.t[-1] <= 2.5 and len(w) == 151
    assert list(w.push_times) == [2.0] and len(s.window(3.0).push_times) == 0


def test_plot_fig8_writes_a_readable_png(tmp_path):
    s = Fig8Series.from_telemetry(walking_in_place(), push_times=[2.0])
    out = plot_fig8(s, tmp_path / "sub" / "fig8.png", title="lateral push 30 Ns")
    assert_png(out)


def test_plot_rejects_an_empty_series(tmp_path):
    with pytest.raises(ValueError, match="empty"):
        plot_fig8(Fig8Series.from_telemetry([]), tmp_path / "x.png")


def test_series_from_log_reads_telemetry_and_push_markers(tmp_path):
    samples = walking_in_place(300)
    log = tmp_path / "run.lcmlog"
    write_log(log, samples, push_at_index=200)
    s = series_from_log(log)
    assert len(s) == 300
    np.testing.assert_allclose(s.t, [x.t for x in samples])
    np.testing.assert_allclose(s.dp_czmp, [x.dp_czmp for x in samples])
    np.testing.assert_allclose(s.foot_l_des, [x.foot_l_des for x in samples])
    assert s.push_times == pytest.approx([2.0], abs=1e-5)
    assert len(series_from_log(log, channel=channels.TELEMETRY)) == 300
    with pytest.raises(ValueError, match="no controller_telemetry_t"):
        series_from_log(log, channel="NOPE")


def test_cli(tmp_path, capsys):
    log = tmp_path / "run.lcmlog"
    write_log(log, walking_in_place(300), push_at_index=200)
    out = tmp_path / "run.png"
    assert main([str(log), "-o", str(out), "--t0", "0.5"]) == 0
    assert_png(out)
    msg = capsys.readouterr().out
    assert "250 samples" in msg and "1 push(es)" in msg


def test_cli_errors(tmp_path, capsys):
    assert main([str(tmp_path / "missing.lcmlog"), "-o", str(tmp_path / "x.png")]) == 2
    empty = tmp_path / "empty.lcmlog"
    lcm.EventLog(str(empty), "w").close()
    assert main([str(empty)]) == 2
    assert "no controller_telemetry_t" in capsys.readouterr().err

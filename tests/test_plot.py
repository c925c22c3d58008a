"""Fig. 8 plot: series container, figure, LCM log reader and the CLI."""
from __future__ import annotations

import lcm
import numpy as np
import pytest

from robot.types import SUPPORT_DOUBLE, SUPPORT_LEFT, SUPPORT_RIGHT, Telemetry
from hil.plot import (Fig8Series, default_window, fig8_figure, log_title, main, plot_fig8, run_title,
                      series_from_log, support_spans)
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
        # 0.8 s steps: double support for the first 0.2 s, then a left stance / right stance
        support = SUPPORT_DOUBLE if (t % 0.8) < 0.2 else (SUPPORT_LEFT if k % 2 == 0 else SUPPORT_RIGHT)
        out.append(Telemetry(t=t, support=support, cp=cp, cp_ref=0.8 * cp, czmp_raw=raw, czmp=czmp, zmp=czmp,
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
    """Telemetry, and a 30 Ns push to the left over 0.1 s at `push_at_index`."""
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
    np.testing.assert_array_equal(w.support, s.support[100:251])


def test_support_from_telemetry_and_its_single_support_spans():
    s = Fig8Series.from_telemetry(walking_in_place(160))
    assert s.support.dtype.kind == "i" and set(s.support) == {SUPPORT_DOUBLE, SUPPORT_LEFT, SUPPORT_RIGHT}
    spans = support_spans(s.t, s.support)
    # left stance first (right foot swings), from 0.2 s to the next double support at 0.8 s
    assert [sw for _, _, sw in spans] == ["right", "left"]
    assert spans[0][:2] == pytest.approx((0.2, 0.8), abs=0.011) and spans[1][:2] == pytest.approx((1.0, 1.59), abs=0.011)
    assert support_spans(s.t, None) == []
    with pytest.raises(ValueError, match="Fig8Series.support"):
        Fig8Series(**{**s.__dict__, "support": np.zeros(3)})


def test_default_window_is_around_the_first_push_or_the_whole_run():
    s = Fig8Series.from_telemetry(walking_in_place(800), push_times=[2.5, 6.0])
    assert default_window(s) == pytest.approx((1.5, 5.5))
    w = s.window(*default_window(s))
    assert w.t[0] == pytest.approx(1.5) and w.t[-1] == pytest.approx(5.5) and list(w.push_times) == [2.5]
    early = Fig8Series.from_telemetry(walking_in_place(800), push_times=[0.3])
    assert default_window(early) == pytest.approx((0.0, 3.3))     # clipped to the run
    assert default_window(Fig8Series.from_telemetry(walking_in_place(50))) == (None, None)


def test_run_title_names_the_parameters_given():
    t = run_title({"scenario": "push", "direction": "left", "impulse_ns": 30.0, "support": "single",
                   "phase": 0.5, "seed": 3, "ablation": "none", "survived": False})
    assert t == "push, direction left, 30 Ns, single support, phase 0.5, seed 3, survived=False"
    assert run_title({"scenario": "walk", "phase": None, "survived": True}) == "walk, survived=True"
    assert "ablation no-adjustors" in run_title({"ablation": "no-adjustors"})


def test_figure_layout_legend_off_the_data_and_aligned_time_axes():
    s = Fig8Series.from_telemetry(walking_in_place(), push_times=[2.0])
    fig = fig8_figure(s, title="push, direction left, 30 Ns")
    fig.canvas.draw()
    axes = fig.axes
    assert len(axes) == 8 and fig._suptitle.get_text() == "push, direction left, 30 Ns"
    assert all(a.get_legend() is None for a in axes) and len(fig.legends) == 1
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert "push" in labels and "single support, left foot swings" in labels
    top_l, top_r, dt, sup = axes[0], axes[1], axes[-2], axes[-1]
    assert dt.get_ylabel() == "Δt [s]" and sup.get_ylabel() == "swing foot"
    for a, ref in ((dt, top_l), (sup, top_r)):          # one column each, as wide as the panels above
        pa, pr = a.get_position(), ref.get_position()
        assert pa.x0 == pytest.approx(pr.x0, abs=0.01) and pa.width == pytest.approx(pr.width, abs=0.01)
        assert a.get_xlim() == pytest.approx(top_l.get_xlim())
    legend_box = fig.legends[0].get_window_extent()
    for a in axes:                                      # the legend covers no panel
        assert not legend_box.overlaps(a.get_window_extent())
    swing_text = [t.get_text() for t in top_l.texts]
    assert "L swing" in swing_text and "R swing" in swing_text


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
    assert s.push_params == [(30.0, "left", pytest.approx(0.1))]
    np.testing.assert_array_equal(s.support, [x.support for x in samples])
    assert log_title("run.lcmlog", s) == "Fig. 8: run.lcmlog: direction left, 30 Ns, over 0.1 s, at 2.00 s"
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
    # by default: 1 s before the push to 3 s after it, clipped to the log's end (the push
    # is logged 1 us after the sample at 2.0 s, so the window starts just after 1.0 s)
    assert main([str(log), "-o", str(out)]) == 0
    msg = capsys.readouterr().out
    assert "199 samples, t = 1.010 .. 2.990 s" in msg and "1 push(es)" in msg
    nopush = tmp_path / "nopush.lcmlog"
    write_log(nopush, walking_in_place(300))
    assert main([str(nopush), "-o", str(out)]) == 0
    assert "300 samples" in capsys.readouterr().out


def test_cli_errors(tmp_path, capsys):
    assert main([str(tmp_path / "missing.lcmlog"), "-o", str(tmp_path / "x.png")]) == 2
    empty = tmp_path / "empty.lcmlog"
    lcm.EventLog(str(empty), "w").close()
    assert main([str(empty)]) == 2
    assert "no controller_telemetry_t" in capsys.readouterr().err

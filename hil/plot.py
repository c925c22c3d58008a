"""Fig. 8 of Jeong et al. ("Simulation data plot") from our telemetry.

For x (sagittal) and y (lateral): cZMP before and after the projection onto the
support polygon, measured ZMP, measured and desired CP, feet; the projection
amount dP_cZMP; the landing adjustment delta_xi_eos; and the step-time change
delta_t (eq. 13-19). Pushes are marked with vertical lines, single supports shaded
and named by their swing foot; the legend sits above the panels, off the data. By
default the figure shows 1 s before to 3 s after the first push (the whole run when there
is none: `default_window`); the title carries the run's parameters (`run_title`).

    hil plot LOGFILE -o FILE.png          # LOGFILE: an LCM log (lcm-logger / hil log)
    hil plot LOGFILE --t0 0 --t1 30       # another window

Uses matplotlib's Agg canvas directly (no pyplot, no global backend change), so
it is safe in headless processes and threads.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from robot.types import SUPPORT_LEFT, SUPPORT_RIGHT, Telemetry

__all__ = ["Fig8Series", "plot_fig8", "series_from_log", "default_window", "run_title", "log_title",
           "fig8_figure", "support_spans", "main"]

WINDOW_BEFORE_S, WINDOW_AFTER_S = 1.0, 3.0    # default window around the first push

_VEC = {"czmp_raw": 2, "czmp": 2, "zmp": 2, "cp": 2, "cp_ref": 2, "dp_czmp": 2,
        "delta_xi_eos": 2, "foot_l": 3, "foot_r": 3}
_OPT_VEC = {"foot_l_des": 3, "foot_r_des": 3}


@dataclass
class Fig8Series:
    t: np.ndarray               # (N,) s
    czmp_raw: np.ndarray        # (N, 2) m
    czmp: np.ndarray            # (N, 2) m, projected
    zmp: np.ndarray             # (N, 2) m, measured
    cp: np.ndarray              # (N, 2) m, measured
    cp_ref: np.ndarray          # (N, 2) m, desired
    dp_czmp: np.ndarray         # (N, 2) m
    delta_xi_eos: np.ndarray    # (N, 2) m
    delta_t: np.ndarray         # (N,) s
    foot_l: np.ndarray          # (N, 3) m, measured
    foot_r: np.ndarray          # (N, 3) m, measured
    push_times: np.ndarray = field(default_factory=lambda: np.zeros(0))  # s
    foot_l_des: np.ndarray | None = None   # (N, 3) m, targets (optional)
    foot_r_des: np.ndarray | None = None
    support: np.ndarray | None = None      # (N,) SUPPORT_DOUBLE / SUPPORT_LEFT / SUPPORT_RIGHT
    push_params: list = field(default_factory=list)   # per push: (impulse Ns, direction, duration s) or None

    def __post_init__(self) -> None:
        self.t = np.asarray(self.t, dtype=float).reshape(-1)
        n = self.t.size
        for name, k in {**_VEC, **_OPT_VEC}.items():
            v = getattr(self, name)
            if v is None:
                continue
            v = np.asarray(v, dtype=float)
            if v.shape != (n, k):
                raise ValueError(f"Fig8Series.{name}: expected shape ({n}, {k}), got {v.shape}")
            setattr(self, name, v)
        self.delta_t = np.asarray(self.delta_t, dtype=float).reshape(-1)
        if self.delta_t.shape != (n,):
            raise ValueError(f"Fig8Series.delta_t: expected shape ({n},), got {self.delta_t.shape}")
        self.push_times = np.asarray(self.push_times, dtype=float).reshape(-1)
        if self.support is not None:
            self.support = np.asarray(self.support, dtype=int).reshape(-1)
            if self.support.shape != (n,):
                raise ValueError(f"Fig8Series.support: expected shape ({n},), got {self.support.shape}")
        self.push_params = list(self.push_params)
        if self.push_params and len(self.push_params) != self.push_times.size:
            raise ValueError(f"Fig8Series.push_params: one per push ({self.push_times.size}), "
                             f"got {len(self.push_params)}")

    def __len__(self) -> int:
        return int(self.t.size)

    @classmethod
    def from_telemetry(cls, samples: Iterable[Telemetry],
                       push_times: Sequence[float] = ()) -> "Fig8Series":
        """From the control core's Telemetry objects (direct mode / scenarios)."""
        samples = list(samples)
        cols: dict[str, list] = {k: [] for k in ("t", "delta_t", "support", *_VEC, *_OPT_VEC)}
        for s in samples:
            for k in cols:
                cols[k].append(getattr(s, k))

        def arr(k: str, width: int | None) -> np.ndarray:
            if not samples:
                return np.zeros((0,) if width is None else (0, width))
            return np.asarray(cols[k], dtype=float)

        return cls(t=arr("t", None), delta_t=arr("delta_t", None), support=arr("support", None).astype(int),
                   **{k: arr(k, w) for k, w in {**_VEC, **_OPT_VEC}.items()},
                   push_times=np.asarray(push_times, dtype=float))

    def window(self, t0: float | None = None, t1: float | None = None) -> "Fig8Series":
        """The samples with t0 <= t <= t1."""
        lo = -np.inf if t0 is None else t0
        hi = np.inf if t1 is None else t1
        m = (self.t >= lo) & (self.t <= hi)
        kw = {k: getattr(self, k)[m] for k in ("t", "delta_t", *_VEC)}
        for k in (*_OPT_VEC, "support"):
            v = getattr(self, k)
            kw[k] = None if v is None else v[m]
        p = self.push_times
        keep = (p >= lo) & (p <= hi)
        params = [x for x, k in zip(self.push_params, keep) if k]
        return Fig8Series(**kw, push_times=p[keep], push_params=params)


def default_window(s: Fig8Series, before: float = WINDOW_BEFORE_S,
                   after: float = WINDOW_AFTER_S) -> tuple[float | None, float | None]:
    """1 s before to 3 s after the first push (clipped to the run), or the whole run."""
    if s.push_times.size == 0 or len(s) == 0:
        return None, None
    tp = float(s.push_times.min())
    return max(float(s.t[0]), tp - before), min(float(s.t[-1]), tp + after)


def run_title(params: dict) -> str:
    """A title line from a run's parameters (those given, in a fixed order)."""
    fmt = {"scenario": "{}", "direction": "direction {}", "impulse_ns": "{:g} Ns", "duration_s": "over {:g} s",
           "support": "{} support", "phase": "phase {:g}", "block_height_m": "blocks {:g} m",
           "drop_m": "{:g} m down", "seed": "seed {}", "ablation": "ablation {}",
           "survived": "survived={}"}
    out = []
    for k, f in fmt.items():
        v = params.get(k)
        if v is None or (k == "ablation" and v == "none"):
            continue
        out.append(f.format(v))
    return ", ".join(out)


# ---------------------------------------------------------------- figure
_C = {"czmp_raw": "#9e9e9e", "czmp": "#d62728", "zmp": "#9467bd", "cp": "#1f77b4",
      "cp_ref": "#17becf", "foot_l": "#2ca02c", "foot_r": "#8c564b", "push": "#e377c2"}
# the swing foot of a support value (double support: none)
_SWING = {SUPPORT_LEFT: "right", SUPPORT_RIGHT: "left"}
_SWING_C = {"left": _C["foot_l"], "right": _C["foot_r"]}


def support_spans(t: np.ndarray, support: np.ndarray | None) -> list[tuple[float, float, str]]:
    """The single supports as (t start, t end, swing foot "left"/"right")."""
    if support is None or len(t) == 0:
        return []
    cut = np.flatnonzero(np.diff(support)) + 1
    starts, ends = np.r_[0, cut], np.r_[cut, len(t)]
    out = []
    for a, b in zip(starts, ends):
        swing = _SWING.get(int(support[a]))
        if swing is not None:
            out.append((float(t[a]), float(t[min(b, len(t) - 1)]), swing))
    return out


def _shade(axes, spans, top) -> None:
    for a in axes:
        for t0, t1, swing in spans:
            a.axvspan(t0, t1, color=_SWING_C[swing], alpha=0.08, lw=0)
    whole = (spans[-1][1] - spans[0][0]) if spans else 0.0
    for a in top:
        for t0, t1, swing in spans:
            name = f"{swing[0].upper()} swing" if t1 - t0 > 0.05 * whole else swing[0].upper()   # no overlaps
            a.text((t0 + t1) / 2, 0.99, name, transform=a.get_xaxis_transform(),
                   ha="center", va="top", fontsize=6.5, color=_SWING_C[swing], clip_on=True)


def plot_fig8(series: Fig8Series, path: str | Path, title: str = "Fig. 8: simulation data",
              dpi: int = 110) -> Path:
    """Draw the Fig. 8-style figure to ``path`` (PNG, or any format by suffix)."""
    fig = fig8_figure(series, title, dpi)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    return path


def fig8_figure(series: Fig8Series, title: str = "Fig. 8: simulation data", dpi: int = 110):
    """The figure (an Agg-backed matplotlib Figure): the rows share the time axis and the
    column width; the bottom row is delta_t and the support (which foot swings)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    s = series
    if len(s) == 0:
        raise ValueError("plot_fig8: the series is empty")
    fig = Figure(figsize=(13, 11.5), dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    gs = fig.add_gridspec(4, 2, height_ratios=[2.2, 1, 1, 1])
    ax_pos = [fig.add_subplot(gs[0, 0])]
    ax_pos.append(fig.add_subplot(gs[0, 1], sharex=ax_pos[0]))
    ax_dp = [fig.add_subplot(gs[1, j], sharex=ax_pos[0]) for j in range(2)]
    ax_dx = [fig.add_subplot(gs[2, j], sharex=ax_pos[0]) for j in range(2)]
    ax_dt = fig.add_subplot(gs[3, 0], sharex=ax_pos[0])
    ax_sup = fig.add_subplot(gs[3, 1], sharex=ax_pos[0])
    t = s.t
    for j, axis in enumerate("xy"):
        a = ax_pos[j]
        a.plot(t, s.foot_l[:, j], color=_C["foot_l"], lw=2.0, alpha=0.55, label="left foot")
        a.plot(t, s.foot_r[:, j], color=_C["foot_r"], lw=2.0, alpha=0.55, label="right foot")
        if s.foot_l_des is not None:
            a.plot(t, s.foot_l_des[:, j], color=_C["foot_l"], lw=0.9, ls=":",
                   label="left foot target")
        if s.foot_r_des is not None:
            a.plot(t, s.foot_r_des[:, j], color=_C["foot_r"], lw=0.9, ls=":",
                   label="right foot target")
        a.plot(t, s.czmp_raw[:, j], color=_C["czmp_raw"], lw=0.9, ls="--", label="cZMP (raw)")
        a.plot(t, s.czmp[:, j], color=_C["czmp"], lw=1.3, label="cZMP (projected)")
        a.plot(t, s.zmp[:, j], color=_C["zmp"], lw=0.9, alpha=0.8, label="ZMP (measured)")
        a.plot(t, s.cp_ref[:, j], color=_C["cp_ref"], lw=1.0, ls="-.", label="CP (desired)")
        a.plot(t, s.cp[:, j], color=_C["cp"], lw=1.4, label="CP (measured)")
        a.set_title(f"{axis}: {'sagittal' if axis == 'x' else 'lateral'}")
        a.set_ylabel(f"{axis} [m]")
        ax_dp[j].plot(t, s.dp_czmp[:, j], color=_C["czmp"], lw=1.2)
        ax_dp[j].set_ylabel(f"dP_cZMP,{axis} [m]")
        ax_dx[j].plot(t, s.delta_xi_eos[:, j], color=_C["cp"], lw=1.2)
        ax_dx[j].set_ylabel(f"Δξ_eos,{axis} [m]")
    ax_dt.plot(t, s.delta_t, color="k", lw=1.2)
    ax_dt.set_ylabel("Δt [s]")
    spans = support_spans(t, s.support)
    _support_panel(ax_sup, t, s.support)
    for a in (ax_dt, ax_sup):
        a.set_xlabel("time [s]")
    axes = [*ax_pos, *ax_dp, *ax_dx, ax_dt, ax_sup]
    _shade(axes, spans, ax_pos)
    for a in axes:
        a.grid(True, alpha=0.3)
        for k, tp in enumerate(s.push_times):
            a.axvline(tp, color=_C["push"], lw=1.2, ls="--",
                      label="push" if (k == 0 and a is ax_pos[0]) else None)
    handles, labels = ax_pos[0].get_legend_handles_labels()
    for swing in ("left", "right"):
        if any(sp[2] == swing for sp in spans):
            handles.append(Patch(color=_SWING_C[swing], alpha=0.25))
            labels.append(f"single support, {swing} foot swings")
    fig.legend(handles, labels, loc="outside lower center", ncol=6, fontsize=7.5, frameon=False)
    ax_pos[0].set_xlim(t[0], t[-1] if t[-1] > t[0] else t[0] + 1e-3)
    fig.suptitle(title)
    return fig


def _support_panel(a, t: np.ndarray, support: np.ndarray | None) -> None:
    """The swing foot over time: left swing +1, double support (SUPPORT_DOUBLE) 0, right swing -1."""
    a.set_ylabel("swing foot")
    a.set_yticks([-1, 0, 1], ["right", "none (DS)", "left"])
    a.set_ylim(-1.5, 1.5)
    if support is None:
        a.text(0.5, 0.5, "no support data", transform=a.transAxes, ha="center", va="center", fontsize=8)
        return
    level = np.select([support == SUPPORT_RIGHT, support == SUPPORT_LEFT], [1, -1], 0)
    a.step(t, level, where="post", color="k", lw=1.0)


# ---------------------------------------------------------------- logs
def series_from_log(path: str | Path, channel: str | None = None) -> Fig8Series:
    """Read controller_telemetry_t events (any channel unless ``channel`` is
    given; recognised by fingerprint) from an LCM log. Push commands found in
    the log (sim_command_t or operator_command_t "push") become push markers,
    placed on the controller time axis through the log's receive timestamps, with
    their parameters (impulse, direction, duration) in ``push_params``."""
    import lcm

    from lcmtypes.hubo_lcm import controller_telemetry_t, operator_command_t, sim_command_t

    fp_tel = controller_telemetry_t._get_packed_fingerprint()
    fp_push = {sim_command_t._get_packed_fingerprint(): sim_command_t,
               operator_command_t._get_packed_fingerprint(): operator_command_t}
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no such log file: {path}")
    ev_ts, tel_t, push_ts, push_params = [], [], [], []
    cols: dict[str, list] = {k: [] for k in ("delta_t", "support", *_VEC, *_OPT_VEC)}
    log = lcm.EventLog(str(path), "r")
    try:
        for ev in log:
            head = ev.data[:8]
            if head == fp_tel:
                if channel is not None and ev.channel != channel:
                    continue
                try:
                    m = controller_telemetry_t.decode(ev.data)
                except Exception:
                    continue
                ev_ts.append(ev.timestamp)
                tel_t.append(m.t)
                for k in cols:
                    cols[k].append(getattr(m, k))
            elif head in fp_push:
                try:
                    m = fp_push[head].decode(ev.data)
                except Exception:
                    continue
                if m.command == "push":
                    push_ts.append(ev.timestamp)
                    push_params.append(_push_params(m))
    finally:
        log.close()
    if not tel_t:
        raise ValueError(f"{path}: no controller_telemetry_t messages"
                         + (f" on channel {channel}" if channel else ""))
    order = np.argsort(np.asarray(tel_t), kind="stable")
    ts = np.asarray(ev_ts, dtype=float)[order]
    t = np.asarray(tel_t, dtype=float)[order]
    pushes = np.zeros(0)
    if push_ts:
        ts_sorted = np.argsort(ts, kind="stable")
        pushes = np.interp(np.asarray(push_ts, dtype=float), ts[ts_sorted], t[ts_sorted])
    kw = {k: np.asarray(v, dtype=float)[order] for k, v in cols.items()}
    return Fig8Series(t=t, push_times=pushes, push_params=push_params if push_ts else [], **kw)


def _push_params(m) -> tuple[float, str, float]:
    """(impulse Ns, direction, duration s) of a sim_command_t or operator_command_t push."""
    if hasattr(m, "push_direction"):
        return float(m.impulse_ns), str(m.push_direction), float(m.push_duration_s)
    return float(m.impulse_ns), str(m.direction), float(m.duration_s)


def log_title(name: str, s: Fig8Series) -> str:
    """What a log tells of its run: its name and the first push's parameters and time."""
    if not s.push_params:
        return f"Fig. 8: {name}" + ("" if s.push_times.size == 0 else f", push at {s.push_times[0]:.2f} s")
    impulse, direction, duration = s.push_params[0]
    more = f" (+{len(s.push_params) - 1} more)" if len(s.push_params) > 1 else ""
    return (f"Fig. 8: {name}: " + run_title({"direction": direction, "impulse_ns": impulse, "duration_s": duration})
            + f", at {s.push_times[0]:.2f} s{more}")


def main(argv: Sequence[str] | None = None) -> int:
    from robot.options import IMAGE_SUFFIXES, ArgParser, float_arg, out_path_arg, path_arg, text_arg
    ap = ArgParser(prog="hil plot", description="Plot a Fig. 8-style figure from an LCM log "
                   "(exit status 0 written, 2 bad arguments or an unreadable log).")
    ap.add_argument("logfile", type=path_arg("file"),
                    help="LCM log file (from `hil log` / lcm-logger)")
    ap.add_argument("-o", "--output", type=out_path_arg(IMAGE_SUFFIXES), default=None,
                    help="output image (default LOGFILE.png)")
    ap.add_argument("--title", type=text_arg(200), default=None)
    ap.add_argument("--channel", type=text_arg(200), default=None,
                    help="only telemetry on this channel (default: any channel)")
    ap.add_argument("--t0", type=float_arg(0.0, 1e7, "s"), default=None,
                    help=f"start time [s] (default: {WINDOW_BEFORE_S:g} s before the first push, "
                         "or the start)")
    ap.add_argument("--t1", type=float_arg(0.0, 1e7, "s"), default=None,
                    help=f"end time [s] (default: {WINDOW_AFTER_S:g} s after the first push, or the end)")
    try:
        args = ap.parse_args(argv)
    except SystemExit as e:            # bad option: argparse said which and why
        return int(e.code or 0)
    if args.t0 is not None and args.t1 is not None and not args.t1 > args.t0:
        ap.error(f"--t1: must be > --t0 ({args.t0:g}), got {args.t1:g}")
    try:
        whole = series_from_log(args.logfile, channel=args.channel)
        s = whole
        t0, t1 = (args.t0, args.t1) if (args.t0 is not None or args.t1 is not None) else default_window(whole)
        if t0 is not None or t1 is not None:
            s = whole.window(t0, t1)
            if not len(s):
                raise ValueError(f"--t0/--t1: no telemetry between {args.t0} and {args.t1} s "
                                 f"(the log has t = {whole.t[0]:.3f} .. {whole.t[-1]:.3f} s)")
        out = Path(args.output) if args.output else Path(args.logfile).with_suffix(".png")
        title = args.title or log_title(Path(args.logfile).name, whole)
        plot_fig8(s, out, title=title)
    except (OSError, ValueError) as e:
        print(f"hil plot: error: {e}", file=sys.stderr)
        return 2
    print(f"{out}: {len(s)} samples, t = {s.t[0]:.3f} .. {s.t[-1]:.3f} s, "
          f"{len(s.push_times)} push(es)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""``mavhealth plot RUN.mcap|RUN.summary.json``: the picture of a run — each motor's LOE over vehicle time
with its ±σ band, the warning and critical levels, the alerts marked where they were raised, and the
spans where a motor was not judged shaded — as a PNG (:func:`plot_run`, which ``replay --plot`` calls).

What is drawn comes from the run's MCAP (:mod:`mavhealth.sinks.mcap.schemas`): ``/mavhealth/loe``
gives ``loeN`` (left out where motor N is not judged: a gap in its line), ``loeN_std`` (the band),
``loeN_judged`` and ``gate``; ``/mavhealth/alert`` the alerts (``name`` ``mavhealth/motorN``, level 2 ok,
3 warning, 4 critical) and the link's notices (``mavhealth/link``, drawn as dotted lines on every motor).
The summary (the one given, else the one stored in the MCAP, else the JSON beside it) gives the title's
verdicts and the levels when it records them (``levels``: ``{"warning", "critical"}``); a run that does
not record them is drawn at the defaults 0.2 / 0.5, which the legend says, and ``--warning`` /
``--critical`` draw others.

Shading: grey where the vehicle was not airborne (the filter does not run there), amber where it was
airborne but the motor was not judged (the filter settling after a start, the stream paused, …: the
summary's ``not_judged`` reasons). One subplot per motor (two columns above four motors), shared axes,
1400 × 900 px. matplotlib is imported here only, with its Agg canvas (no pyplot, no display).
"""

from __future__ import annotations

import json
import math
import os
import re
import textwrap
from array import array
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import InputError
from ..sinks.mcap.schemas import ALERT_TOPIC, LOE_TOPIC
from .export import HEALTH_PREFIX, MCAP_MAGIC, McapScan, read_head, run_stem

DEFAULT_WARNING = 0.2
DEFAULT_CRITICAL = 0.5
FIGSIZE_IN = (14.0, 9.0)
DPI = 100  # 1400 x 900 px
LEVEL_OF_FOXGLOVE = {2: "ok", 3: "warning", 4: "critical"}  # the MCAP sink's map, reversed
LEVEL_COLOURS = {"ok": "#2ca02c", "warning": "#ff7f0e", "critical": "#d62728"}
LOE_COLOUR = "#1f4e9c"  # one colour for every motor (each has its own axes); not a level's colour
NOT_AIRBORNE_COLOUR = "#d9d9d9"
NOT_JUDGED_COLOUR = "#fdd49e"
_MOTOR_RE = re.compile(r"mavhealth/motor(\d+)")
_JUDGED_RE = re.compile(r"loe(\d+)_judged")


@dataclass
class RunSeries:
    """A run's time series as the plot needs them: per step ``t_s``, per motor ``loe`` / ``std`` (NaN
    where left out) and ``judged``, ``airborne``; the alerts ``(t_s, motor, level, text)``, the link's
    notices ``(t_s, text)``, the summary, the levels drawn and where they came from, and why reading the
    MCAP stopped early ("" if it did not)."""

    mcap: Path
    n_motors: int
    t_s: list[float]
    loe: list[list[float]]
    std: list[list[float]]
    judged: list[list[bool]]
    airborne: list[bool]
    alerts: list[tuple[float, int, str, str]] = field(default_factory=list)
    notices: list[tuple[float, str]] = field(default_factory=list)
    summary: dict | None = None
    warning: float = DEFAULT_WARNING
    critical: float = DEFAULT_CRITICAL
    levels_from: str = "default"
    stopped: str = ""


def _n_motors(scan: McapScan) -> int | None:
    for ch in scan.channels.values():
        if ch.topic == LOE_TOPIC:
            n = sum(1 for p in ch.properties if _JUDGED_RE.fullmatch(p))
            if n:
                return n
    try:
        return int(scan.metadata.get("mavhealth", {}).get("n_motors", ""))
    except ValueError:
        return None


def _num(d: dict, key: str) -> float:
    v = d.get(key)
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else math.nan


def read_series(mcap_path: str | os.PathLike, summary: dict | str | os.PathLike | None = None) -> RunSeries:
    """The run in the MCAP at ``mcap_path`` (see the module doc); ``summary`` a dict, the path of a
    summary JSON, or None (the one stored in the MCAP, else ``<stem>.summary.json`` beside it)."""
    scan = McapScan(Path(os.fspath(mcap_path)))
    t_s, airborne = array("d"), []
    loe: list[array] = []
    std: list[array] = []
    judged: list[list[bool]] = []
    alerts, notices = [], []
    n = None
    for m in scan.messages(lambda topic: topic in (LOE_TOPIC, ALERT_TOPIC)):
        d = m.data
        if m.topic == LOE_TOPIC:
            if n is None:
                n = _n_motors(scan) or sum(1 for k in d if _JUDGED_RE.fullmatch(k))
                if not n:
                    raise InputError(f"{scan.path}: its {LOE_TOPIC} messages name no motor")
                loe, std = [array("d") for _ in range(n)], [array("d") for _ in range(n)]
                judged = [[] for _ in range(n)]
            t_s.append(m.t_s)
            airborne.append(d.get("gate") == "airborne")
            for i in range(n):
                loe[i].append(_num(d, f"loe{i + 1}"))
                std[i].append(_num(d, f"loe{i + 1}_std"))
                judged[i].append(d.get(f"loe{i + 1}_judged") is True)
        else:
            name, level = str(d.get("name", "")), LEVEL_OF_FOXGLOVE.get(d.get("level"))
            motor = _MOTOR_RE.fullmatch(name)
            if motor is not None and level is not None:
                alerts.append((m.t_s, int(motor.group(1)), level, str(d.get("message", ""))))
            elif name == "mavhealth/link":
                notices.append((m.t_s, str(d.get("message", ""))))
    if LOE_TOPIC not in scan.topics:
        have = ", ".join(t for t in scan.topics if t.startswith(HEALTH_PREFIX)) or "none"
        raise InputError(f"{scan.path}: no {LOE_TOPIC} channel: not the MCAP of a mavhealth run "
                         f"(its mavhealth topics: {have})")
    if n is None:
        why = f" ({scan.stopped})" if scan.stopped else ""
        raise InputError(f"{scan.path}: no estimate in it: the run never judged a step{why}")
    run_summary = _summary(summary, scan)
    series = RunSeries(scan.path, n, t_s.tolist(), [a.tolist() for a in loe], [a.tolist() for a in std],
                       judged, airborne, alerts, notices, run_summary, stopped=scan.stopped)
    series.warning, series.critical, series.levels_from = levels_of(run_summary, scan.metadata)
    return series


def _summary(summary, scan: McapScan) -> dict | None:
    if isinstance(summary, dict):
        return summary
    if summary is not None:
        return read_summary(Path(os.fspath(summary)))
    stored = scan.summary()
    if stored is not None:
        return stored
    beside = run_stem(scan.path).with_name(run_stem(scan.path).name + ".summary.json")
    try:
        return read_summary(beside)
    except InputError:
        return None


def read_summary(path: Path) -> dict:
    """The summary JSON at ``path``; an :class:`~mavhealth.errors.InputError` if it is not one."""
    if path.is_dir():
        raise InputError(f"{path}: is a directory, not a summary JSON")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except (UnicodeDecodeError, ValueError) as exc:
        raise InputError(f"{path}: not a summary JSON (not JSON: {exc})") from None
    if not isinstance(data, dict):
        raise InputError(f"{path}: not a summary JSON (a {type(data).__name__}, not an object)")
    return data


def levels_of(summary: dict | None, metadata: dict | None = None) -> tuple[float, float, str]:
    """(warning, critical, where they come from): the summary's ``levels``, else the MCAP's ``mavhealth``
    metadata ``warning`` / ``critical``, else the defaults (0.2, 0.5, "default")."""
    for where, d in (("summary", (summary or {}).get("levels")),
                     ("mcap", (metadata or {}).get("mavhealth"))):
        if not isinstance(d, dict):
            continue
        try:
            w, c = float(d["warning"]), float(d["critical"])
        except (KeyError, TypeError, ValueError):
            continue
        if math.isfinite(w) and math.isfinite(c):
            return w, c, where
    return DEFAULT_WARNING, DEFAULT_CRITICAL, "default"


def mcap_of_summary(path: Path, summary: dict) -> Path:
    """The MCAP of the run whose summary is at ``path``: the one it names (``mcap``), else the file
    beside it with its stem (``x.summary.json`` → ``x.mcap``); an InputError saying which is missing."""
    named = summary.get("mcap")
    if isinstance(named, str) and named:
        mcap = Path(named)
        if not mcap.is_absolute() and not mcap.exists():
            mcap = path.parent / mcap
        how = "the MCAP it names"
    else:
        stem = run_stem(path)
        mcap = stem.with_name(stem.name + ".mcap")
        how = "its MCAP"
    if not mcap.is_file():
        raise InputError(f"{path}: {how}, {mcap}, is not there: the plot is drawn from the run's MCAP "
                         "(give it instead, or replay the log again)")
    return mcap


def _spans(t: list[float], mask: list[bool]) -> list[tuple[float, float]]:
    """(start, width) of each run of True in ``mask``, each step lasting until the next one."""
    out, start = [], None
    for k, on in enumerate(mask):
        if on and start is None:
            start = t[k]
        elif not on and start is not None:
            out.append((start, t[k] - start))
            start = None
    if start is not None:
        out.append((start, max(t[-1] - start, 0.0)))
    return out


class _AlertLabels:
    """Where an alert's label goes on its motor's axes: at the top, one row lower when the previous label
    is closer than ``LABEL_GAP`` of the time span (up to ``LABEL_ROWS`` rows; beyond that the marker goes
    unlabelled), to the left of a marker near the right edge."""

    LABEL_GAP = 0.12
    LABEL_ROWS = 3

    def __init__(self, t) -> None:
        self.t0 = float(t[0]) if len(t) else 0.0
        self.span = max(float(t[-1]) - self.t0, 1e-9) if len(t) else 1.0
        self.rows: list[float] = []  # the time of the last label in each row

    def place(self, t_s: float) -> tuple[float, str] | None:
        for row in range(self.LABEL_ROWS):
            if row == len(self.rows) or t_s - self.rows[row] >= self.LABEL_GAP * self.span:
                if row == len(self.rows):
                    self.rows.append(t_s)
                self.rows[row] = t_s
                right = (t_s - self.t0) / self.span > 0.85
                return 0.96 - 0.13 * row, "right" if right else "left"
        return None


def _title(series: RunSeries) -> str:
    s = series.summary or {}
    source = Path(str(s.get("source"))).name if s.get("source") else ""
    parts = [p for p in (s.get("vehicle"), s.get("filter"),
                         f"{s['health_basis']} basis" if s.get("health_basis") else None) if p]
    verdict = s.get("verdict")
    head = series.mcap.name + (f" (from {source})" if source else "")
    head += f" — {', '.join(parts)}" if parts else ""
    if verdict:
        head += f"\nverdict {str(verdict).upper()}"
        if s.get("verdict_reason"):
            head += f" ({s['verdict_reason']})"
    if series.stopped:
        head += f"\nMCAP read in part: {series.stopped}"
    return "\n".join(textwrap.shorten(line, 160, placeholder=" …") for line in head.split("\n"))


def figure_of(series: RunSeries):
    """The plot as a matplotlib :class:`~matplotlib.figure.Figure` (Agg canvas). Its artists carry gids
    for tests and scripts: ``loeN`` (the line), ``sigmaN`` (the band), ``warning`` / ``critical`` (the
    levels), ``alertN:LEVEL`` (a marker), ``notice``, ``not_airborne``, ``not_judgedN``."""
    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    n = series.n_motors
    cols = 1 if n <= 4 else (2 if n <= 8 else 3)
    rows = math.ceil(n / cols)
    fig = Figure(figsize=FIGSIZE_IN, dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, cols, sharex=True, sharey=True, squeeze=False).ravel()
    t = np.asarray(series.t_s, dtype=float)
    motors = {m.get("motor"): m for m in (series.summary or {}).get("motors", []) if isinstance(m, dict)}
    finite_lo, finite_hi = [0.0], [series.critical]
    for i in range(n):
        loe, std = np.asarray(series.loe[i]), np.asarray(series.std[i])
        ok = np.isfinite(loe) & np.isfinite(std)
        if ok.any():
            finite_lo.append(float(np.min(loe[ok] - std[ok])))
            finite_hi.append(float(np.max(loe[ok] + std[ok])))
    y_lo = max(min(min(finite_lo) - 0.05, -0.05), -0.5)
    y_hi = min(max(max(finite_hi) + 0.05, series.critical + 0.1), 1.1)
    not_airborne = _spans(series.t_s, [not a for a in series.airborne])
    for i in range(n):
        ax = axes[i]
        motor = i + 1
        colour = LOE_COLOUR
        if not_airborne:
            ax.broken_barh(not_airborne, (0, 1), transform=ax.get_xaxis_transform(),
                           facecolor=NOT_AIRBORNE_COLOUR, edgecolor="none", zorder=0, gid="not_airborne")
        unjudged = _spans(series.t_s, [a and not j for a, j in zip(series.airborne, series.judged[i],
                                                                   strict=True)])
        if unjudged:
            ax.broken_barh(unjudged, (0, 1), transform=ax.get_xaxis_transform(), facecolor=NOT_JUDGED_COLOUR,
                           edgecolor="none", zorder=0, gid=f"not_judged{motor}")
        loe, std = np.asarray(series.loe[i]), np.asarray(series.std[i])
        ax.fill_between(t, loe - std, loe + std, color=colour, alpha=0.25, linewidth=0, zorder=2,
                        gid=f"sigma{motor}")
        ax.plot(t, loe, color=colour, linewidth=1.4, zorder=3, gid=f"loe{motor}", label=f"motor {motor}")
        ax.axhline(series.warning, color=LEVEL_COLOURS["warning"], linestyle="--", linewidth=1.0, zorder=1,
                   gid="warning")
        ax.axhline(series.critical, color=LEVEL_COLOURS["critical"], linestyle="--", linewidth=1.0,
                   zorder=1, gid="critical")
        for t_n, _text in series.notices:
            ax.axvline(t_n, color="0.45", linestyle=":", linewidth=1.0, zorder=1, gid="notice")
        labels = _AlertLabels(t)
        for t_a, m, level, _text in series.alerts:
            if m != motor:
                continue
            ax.axvline(t_a, color=LEVEL_COLOURS[level], linewidth=1.6, zorder=4, gid=f"alert{m}:{level}")
            place = labels.place(t_a)
            if place is not None:
                y, ha = place
                ax.text(t_a, y, f" M{m} {level.upper()} {t_a:.1f} s ", transform=ax.get_xaxis_transform(),
                        va="top", ha=ha, fontsize=9, color=LEVEL_COLOURS[level], zorder=5,
                        bbox={"facecolor": "white", "edgecolor": "none", "alpha": 0.8, "pad": 1.0})
        info = motors.get(motor, {})
        verdict = info.get("verdict")
        flight = info.get("loe_flight")
        label = f"motor {motor}" + (f" — {verdict}" if verdict else "") + (
            f", LOE over the flight {flight:.2f}" if isinstance(flight, (int, float)) else "")
        alarmed = verdict in ("warning", "critical")
        ax.set_title(label, loc="left", fontsize=11, color=LEVEL_COLOURS[verdict] if alarmed else "black")
        ax.set_ylabel("LOE")
        ax.set_ylim(y_lo, y_hi)
        ax.grid(True, linewidth=0.4, alpha=0.6)
    for ax in axes[n:]:
        ax.set_visible(False)
    for ax in axes[max(0, n - cols):n]:
        ax.set_xlabel("vehicle time (s)")
        ax.tick_params(labelbottom=True)
    if len(t):
        axes[0].set_xlim(float(t[0]), float(t[-1]) if t[-1] > t[0] else float(t[0]) + 1.0)
    levels = " (default)" if series.levels_from == "default" else ""
    handles = [
        Line2D([], [], color=LOE_COLOUR, linewidth=1.4, label="LOE"),
        Patch(facecolor=LOE_COLOUR, alpha=0.25, label="± σ"),
        Line2D([], [], color=LEVEL_COLOURS["warning"], linestyle="--", label=f"warning {series.warning:g}"
               + levels),
        Line2D([], [], color=LEVEL_COLOURS["critical"], linestyle="--", label=f"critical {series.critical:g}"
               + levels),
        Patch(facecolor=NOT_AIRBORNE_COLOUR, label="not airborne"),
        Patch(facecolor=NOT_JUDGED_COLOUR, label="airborne, not judged"),
    ]
    kinds = sorted({level for *_, level, _ in series.alerts}, key=["warning", "critical", "ok"].index)
    handles += [Line2D([], [], color=LEVEL_COLOURS[k], linewidth=1.6, label=f"alert: {k}") for k in kinds]
    if series.notices:
        handles.append(Line2D([], [], color="0.45", linestyle=":", label="link notice"))
    fig.legend(handles=handles, loc="outside lower center", ncols=min(len(handles), 8), fontsize=10,
               frameon=False)
    fig.suptitle(_title(series), fontsize=12)
    return fig


def plot_run(mcap_path: str | os.PathLike, out_png: str | os.PathLike,
             summary: dict | str | os.PathLike | None = None, *, warning: float | None = None,
             critical: float | None = None) -> Path:
    """Draws the run of the MCAP at ``mcap_path`` into ``out_png`` (written whole or not at all) and
    returns its path; ``summary`` as for :func:`read_series`; ``warning`` / ``critical`` draw those
    levels instead of the run's."""
    return save_plot(with_levels(read_series(mcap_path, summary), warning, critical), out_png)


def with_levels(series: RunSeries, warning: float | None, critical: float | None) -> RunSeries:
    """``series`` drawing the levels given (None: the run's) instead of the run's."""
    if warning is not None:
        series.warning, series.levels_from = warning, "given"
    if critical is not None:
        series.critical, series.levels_from = critical, "given"
    return series


def save_plot(series: RunSeries, out_png: str | os.PathLike) -> Path:
    """:func:`figure_of` ``series`` written as a PNG at ``out_png`` (atomically); returns the path."""
    from ..sinks.atomic import atomic_output

    fig = figure_of(series)
    out = Path(os.fspath(out_png))
    with atomic_output(out, durable=False) as fh:
        fig.savefig(fh, format="png", dpi=DPI)
    return out


def resolve_input(path: str | os.PathLike) -> tuple[Path, dict | None]:
    """(the MCAP, the summary given or None) for ``plot``'s argument: an MCAP, or a summary JSON whose
    MCAP is found (:func:`mcap_of_summary`)."""
    p, head = read_head(os.fspath(path), "an MCAP or a summary JSON")
    if head == MCAP_MAGIC:
        return p, None
    try:
        summary = read_summary(p)
    except InputError:
        raise InputError(f"{p}: neither an MCAP file nor a summary JSON") from None
    return mcap_of_summary(p, summary), summary

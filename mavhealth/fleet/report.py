"""``mavhealth fleet report``: a static HTML page of the fleet's history, one picture per vehicle.

``DIR/index.html`` starts with the fleet's overview (each vehicle: its flights, how many were judged, the
latest verdict, the motors to inspect worst first with the evidence), then a section per vehicle: its
picture ``DIR/<safe name>.png`` (:func:`plot_vehicle`: each motor's LOE over the vehicle's flights — the
loss against the vehicle's baseline, ``drift_loe``, where there is one, else the flight's own
``loe_flight`` — with its uncertainty, the baseline flights shaded, the flights that could not be judged
marked, the drift-flagged motors drawn thick and annotated) and a table of each motor in its latest
flight. The page is self-contained: relative links to the pictures, inline CSS, no script, nothing
fetched from the network. Every string from the history is escaped (paths and vehicle ids come from
users' files).

matplotlib is imported only when a picture is drawn, onto the figure's own Agg canvas (no display, no
global backend switched); the pictures and the page are each written atomically
(:func:`mavhealth.sinks.atomic.write_atomic`), the page last. Files in ``DIR`` other than the page and
the pictures it links are left alone (a picture of a vehicle no longer in the history stays too).
"""

from __future__ import annotations

import hashlib
import io
import math
import re
from dataclasses import dataclass
from datetime import datetime
from html import escape
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import OutputError
from ..sinks.atomic import write_atomic
from .history import SEVERITY

if TYPE_CHECKING:
    from .drift import DriftFlag, FlightPoint, VehicleDrift
    from .history import History, VehicleStatus

INDEX = "index.html"
NOT_JUDGED = "not judged"
FLAGGED = ' class="flag"'
SAFE_STEM_CHARS = 48  # of the vehicle id in a picture's file name (then a hash keeps names unique)
FIGURE_IN = (11.0, 4.6)
FIGURE_DPI = 100
FLAG_COLOUR = "#d62728"
NOT_JUDGED_COLOUR = "#7f7f7f"
BASELINE_COLOUR = "#2ca02c"
MOTOR_COLOURS = ("#1f77b4", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22", "#2ca02c",
                 "#7f7f7f", "#aec7e8", "#ffbb78", "#c5b0d5")  # red is kept for the flags


@dataclass(frozen=True)
class ReportResult:
    index: Path  # DIR/index.html
    vehicles: int
    flagged_motors: int
    pictures: tuple[Path, ...]


def safe_name(vehicle_id: str) -> str:
    """A file name stem for ``vehicle_id`` (e.g. ``uid:001A002F 30395113`` → ``uid_001A002F_30395113-
    9f86d081``): letters, digits, ``.``, ``_`` and ``-`` only, at most :data:`SAFE_STEM_CHARS` of the id,
    then 8 hex digits of its SHA-256, so that two ids never share a name (nor differ only in case)."""
    stem = re.sub(r"[^A-Za-z0-9._-]+", "_", vehicle_id).strip("._-")[:SAFE_STEM_CHARS].rstrip("._-")
    digest = hashlib.sha256(vehicle_id.encode("utf-8", "surrogatepass")).hexdigest()[:8]
    return f"{stem or 'vehicle'}-{digest}"


# --- the picture ---------------------------------------------------------------------------------------

def _value(p: FlightPoint) -> tuple[float | None, bool]:
    """What is plotted for a point: (value, is it ``drift_loe``); nothing for a motor not judged in that
    flight (its ``loe_flight``, if the summary has one, is no judgement)."""
    if p.verdict == NOT_JUDGED:
        return None, False
    if p.drift_loe is not None:
        return p.drift_loe, True
    return p.loe_flight, False


def _runs(numbers) -> list[tuple[int, int]]:
    """Consecutive runs of integers: [1, 2, 3, 7, 8] → [(1, 3), (7, 8)]."""
    out: list[tuple[int, int]] = []
    for n in sorted(set(numbers)):
        if out and n == out[-1][1] + 1:
            out[-1] = (out[-1][0], n)
        else:
            out.append((n, n))
    return out


def not_judged_flights(vd: VehicleDrift) -> list[int]:
    """The vehicle's flights in which no motor was judged (every motor ``not judged``, or no motor row)."""
    judged = {p.flight_no for pts in vd.series.values() for p in pts if p.verdict != NOT_JUDGED}
    return [n for n in range(1, vd.flights + 1) if n not in judged]


def _dates(vd: VehicleDrift) -> dict[int, datetime]:
    return {p.flight_no: p.when for pts in vd.series.values() for p in pts if p.when is not None}


def _flag_text(f: DriftFlag) -> str:
    kind = getattr(f, "kind", "")
    return (f"motor {f.motor}: flagged at flight {f.flagged_at}{f' ({kind})' if kind else ''}, "
            f"{f.slope_per_flight:+.3f}/flight")


def _evidence(f: DriftFlag) -> str:
    """The flag's evidence without the "motor N: " it may start with (the motor is named beside it)."""
    prefix = f"motor {f.motor}: "
    return f.evidence[len(prefix):] if f.evidence.startswith(prefix) else f.evidence


def plot_vehicle(vd: VehicleDrift) -> bytes:
    """The PNG of one vehicle's motors over its flights (see the module's docstring)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # this figure's own canvas: no global backend
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch
    from matplotlib.ticker import FuncFormatter, MaxNLocator

    fig = Figure(figsize=FIGURE_IN, dpi=FIGURE_DPI, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    flags = {f.motor: f for f in vd.flags}
    motors = sorted(vd.series)
    n_motors = max(len(motors), 1)
    dodge = min(0.06, 0.3 / n_motors)  # the motors' markers side by side, not on top of each other
    any_drift = any_own = False
    values: list[float] = []
    handles, labels = [], []
    for i, motor in enumerate(motors):
        colour = MOTOR_COLOURS[i % len(MOTOR_COLOURS)]
        flagged = motor in flags
        x_off = (i - (len(motors) - 1) / 2) * dodge
        pts = [(p, *_value(p)) for p in vd.series[motor]]
        pts = [(p, v, d) for p, v, d in pts if v is not None and math.isfinite(v)]
        if not pts:
            continue
        xs = [p.flight_no + x_off for p, _v, _d in pts]
        ys = [v for _p, v, _d in pts]
        values += ys
        lw, ms = (3.0, 7) if flagged else (1.4, 5)
        z = 3 if flagged else 2
        start = 0  # solid along consecutive flights, dotted across a flight the motor was not judged in
        for k in range(1, len(pts) + 1):
            if k == len(pts) or pts[k][0].flight_no - pts[k - 1][0].flight_no > 1:
                ax.plot(xs[start:k], ys[start:k], color=colour, lw=lw, zorder=z, solid_capstyle="round")
                if k < len(pts):
                    ax.plot(xs[k - 1:k + 1], ys[k - 1:k + 1], color=colour, lw=lw / 2, ls=":", zorder=z)
                start = k
        drift = [(x, y) for x, y, (_p, _v, d) in zip(xs, ys, pts, strict=True) if d]
        own = [(x, y) for x, y, (_p, _v, d) in zip(xs, ys, pts, strict=True) if not d]
        any_drift |= bool(drift)
        any_own |= bool(own)
        if drift:
            ax.plot(*zip(*drift, strict=True), ls="none", marker="o", ms=ms, color=colour, zorder=4)
        if own:
            ax.plot(*zip(*own, strict=True), ls="none", marker="o", ms=ms, mfc="white", mec=colour, mew=1.5,
                    zorder=4)
        err = [(x, y, 1.96 * p.drift_se) for x, y, (p, _v, d) in zip(xs, ys, pts, strict=True)
               if d and p.drift_se is not None and math.isfinite(p.drift_se)]
        if err:
            ex, ey, ee = zip(*err, strict=True)
            ax.errorbar(ex, ey, yerr=ee, ls="none", ecolor=colour, elinewidth=1.0, capsize=2.5, alpha=0.55,
                        zorder=2)
            values += [y + e for y, e in zip(ey, ee, strict=True)]
            values += [y - e for y, e in zip(ey, ee, strict=True)]
        label = f"motor {motor}" + (" — FLAGGED" if flagged else "")
        handles.append(Line2D([], [], color=colour, lw=lw, marker="o", ms=ms))
        labels.append(label)
        if flagged:
            f = flags[motor]
            at = [(x, y) for x, y, (p, _v, _d) in zip(xs, ys, pts, strict=True)
                  if p.flight_no == f.flagged_at]
            fx, fy = at[0] if at else (f.flagged_at + x_off, f.drift_loe)
            ax.axvline(f.flagged_at, color=FLAG_COLOUR, ls=":", lw=1.2, zorder=1)
            ax.plot([fx], [fy], ls="none", marker="o", ms=13, mfc="none", mec=FLAG_COLOUR, mew=2.2, zorder=5)
    # the scale: LOE is a fraction; at least 0 … 0.1 shown so that healthy noise is not blown up
    lo = min([0.0, *values]) if values else 0.0
    hi = max([0.1, *values]) if values else 0.1
    pad = 0.08 * (hi - lo)
    ax.set_ylim(lo - pad, hi + 2.2 * pad + 0.05 * len(flags) * (hi - lo))
    ax.axhline(0.0, color="black", lw=0.7, zorder=1)
    last = max(vd.flights, 1)
    ax.set_xlim(0.4, last + 0.6)
    for a, b in _runs(vd.baseline_flight_nos):
        ax.axvspan(a - 0.5, b + 0.5, color=BASELINE_COLOUR, alpha=0.12, lw=0, zorder=0)
    if vd.baseline_flight_nos:
        handles.append(Patch(color=BASELINE_COLOUR, alpha=0.25))
        labels.append("baseline flights")
    missing = not_judged_flights(vd)
    if missing:
        ax.plot(missing, [0.0] * len(missing), ls="none", marker="x", ms=9, mew=2.2, color=NOT_JUDGED_COLOUR,
                transform=ax.get_xaxis_transform(), clip_on=False, zorder=6)
        handles.append(Line2D([], [], ls="none", marker="x", ms=8, mew=2.2, color=NOT_JUDGED_COLOUR))
        labels.append("flight not judged")
    if any_drift and any(p.drift_se is not None for pts in vd.series.values() for p in pts):
        handles.append(Line2D([], [], color="black", alpha=0.55, marker="|", ms=10, lw=0))
        labels.append("95 % (±1.96 SE)")
    if any_own and any_drift:
        handles.append(Line2D([], [], ls="none", marker="o", mfc="white", mec="black", mew=1.5))
        labels.append("own LOE (no baseline)")
    if flags:
        handles.append(Line2D([], [], ls="none", marker="o", ms=11, mfc="none", mec=FLAG_COLOUR, mew=2.2))
        labels.append("first flagged")
    for k, f in enumerate(vd.flags):
        ax.text(0.01, 0.97 - 0.075 * k, _flag_text(f), transform=ax.transAxes, va="top", ha="left",
                color=FLAG_COLOUR, fontsize=10, fontweight="bold", parse_math=False, zorder=7,
                bbox={"boxstyle": "round,pad=0.25", "fc": "white", "ec": FLAG_COLOUR, "alpha": 0.9})
    dates = _dates(vd)

    def tick(x, _pos):
        n = int(round(x))
        if abs(x - n) > 1e-6 or not 1 <= n <= last:
            return ""
        when = dates.get(n)
        return f"{n}\n{when:%Y-%m-%d}" if when is not None else f"{n}"

    ax.xaxis.set_major_locator(MaxNLocator(nbins=9 if dates else 16, integer=True, min_n_ticks=1))
    ax.xaxis.set_major_formatter(FuncFormatter(tick))
    ax.set_xlabel("flight (in time order" + (", with its UTC date)" if dates else ")"))
    if any_drift:
        ylabel = "LOE against the baseline\n(drift_loe" + ("; hollow: loe_flight)" if any_own else ")")
    else:
        ylabel = "LOE of the flight\n(loe_flight: no baseline yet)"
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3, zorder=0)
    shown = vd.vehicle_id if len(vd.vehicle_id) <= 80 else vd.vehicle_id[:79] + "…"
    ax.set_title(f"{shown} — {vd.flights} flight{'s' if vd.flights != 1 else ''}", loc="left",
                 fontsize=11, parse_math=False)
    if handles:
        ax.legend(handles, labels, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=9, frameon=False)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=FIGURE_DPI)
    return buf.getvalue()


# --- the page ------------------------------------------------------------------------------------------

CSS = """
body { font-family: system-ui, -apple-system, "Segoe UI", Roboto, "DejaVu Sans", sans-serif;
       margin: 24px 32px; color: #1d2733; background: #fff; max-width: 1500px; }
h1 { font-size: 1.6em; margin: 0 0 4px 0; }
h2 { font-size: 1.25em; margin: 0 0 6px 0; }
.meta { color: #5b6673; margin: 0 0 18px 0; }
table { border-collapse: collapse; margin: 8px 0 14px 0; font-size: 0.93em; }
th, td { border-bottom: 1px solid #dde2e8; padding: 5px 10px; text-align: left; vertical-align: top; }
th { background: #f1f4f7; font-weight: 600; }
td.num, th.num { text-align: right; font-variant-numeric: tabular-nums; }
.v { display: inline-block; padding: 1px 8px; border-radius: 9px; font-weight: 600; font-size: 0.9em;
     white-space: nowrap; }
.v-healthy { background: #dff3e4; color: #1e6b34; }
.v-warning { background: #fff0cc; color: #7a5300; }
.v-critical { background: #fbdada; color: #9b1c1c; }
.v-not-judged { background: #e9ecef; color: #495057; }
.flag { color: #b01d1d; font-weight: 600; }
.evidence { border-left: 4px solid #d62728; background: #fdf1f1; padding: 6px 10px; margin: 8px 0; }
td.when { white-space: nowrap; }
.why { color: #5b6673; font-size: 0.92em; }
ul.inspect { margin: 0; padding-left: 18px; }
section.vehicle { border-top: 2px solid #dde2e8; padding-top: 16px; margin-top: 26px; }
img.plot { max-width: 100%; height: auto; border: 1px solid #e3e7ec; }
code { font-size: 0.95em; }
a { color: #1f5fa8; }
"""


def _v(verdict: str) -> str:
    cls = re.sub(r"[^a-z]+", "-", verdict.lower()).strip("-") or "none"
    return f'<span class="v v-{cls}">{escape(verdict.upper())}</span>'


def _f(v: float | None, digits: int = 3) -> str:
    if v is None:
        return "—"
    text = f"{v:.{digits}f}"
    return text[1:] if text.startswith("-") and not text.strip("-0.") else text  # no "-0.000"


def _when(t: datetime | None) -> str:
    return "—" if t is None else f"{t:%Y-%m-%d %H:%M} UTC"


def _n(n: int, what: str) -> str:
    return f"{n} {what}" + ("" if n == 1 else "s")


def inspect_items(status: VehicleStatus | None, vd: VehicleDrift | None) -> list[tuple[int, str, bool]]:
    """The motors to inspect, worst first: (motor, evidence, flagged by drift). A motor alerted on in the
    flight its latest LOE comes from (critical, then warning), then the drift flags (worst first)."""
    out: dict[int, tuple[int, str, bool]] = {}
    rank: dict[int, tuple] = {}
    flags = {f.motor: (k, f) for k, f in enumerate(vd.flags)} if vd is not None else {}
    for m in status.motors if status is not None else ():
        if m.verdict not in ("critical", "warning"):
            continue
        ci = f" [{_f(m.ci[0])}, {_f(m.ci[1])}]" if m.ci[0] is not None and m.ci[1] is not None else ""
        where = "the latest flight" if m.latest else f"flight {m.flight_no} (not judged since)"
        text = f"{m.verdict} in {where}: loe_flight {_f(m.loe_flight)}{ci}"
        if m.motor in flags:
            text += f"; {_evidence(flags[m.motor][1])}"
        out[m.motor] = (m.motor, text, m.motor in flags)
        rank[m.motor] = (SEVERITY[m.verdict], 0, -(m.loe_flight or 0.0))
    for motor, (k, f) in flags.items():
        if motor not in out:
            out[motor] = (motor, _evidence(f), True)
            rank[motor] = (SEVERITY["warning"] + 0.5, k, 0.0)
    return [out[m] for m in sorted(out, key=lambda m: (rank[m], m))]


def _overview(rows: list[tuple[VehicleStatus, VehicleDrift | None, str]]) -> str:
    out = ['<table class="overview"><thead><tr><th>vehicle</th><th>identified by</th><th class="num">flights'
           '</th><th class="num">judged</th><th class="num">not judged</th><th>latest flight</th>'
           '<th>latest verdict</th><th>motors to inspect (worst first)</th></tr></thead><tbody>']
    for st, vd, name in rows:
        items = inspect_items(st, vd)
        if items:
            inspect = '<ul class="inspect">' + "".join(
                f"<li{FLAGGED if flagged else ''}>motor {motor}: {escape(text)}</li>"
                for motor, text, flagged in items) + "</ul>"
        elif not _judged_any(st, vd):
            inspect = '<span class="why">no motor judged in any flight</span>'
        else:
            inspect = '<span class="why">none</span>'
        why = f'<br><span class="why">{escape(st.latest_reason)}</span>' if st.latest_reason else ""
        out.append(f'<tr><td><a href="#{name}">{escape(st.vehicle_id)}</a></td>'
                   f"<td>{escape(st.vehicle_from)}</td>"
                   f'<td class="num">{st.flights}</td><td class="num">{st.judged}</td>'
                   f'<td class="num">{st.not_judged}</td>'
                   f'<td class="when">{escape(_when(st.latest_time))}</td>'
                   f"<td>{_v(st.latest_verdict)}{why}</td><td>{inspect}</td></tr>")
    out.append("</tbody></table>")
    return "\n".join(out)


def _last_point(pts: tuple[FlightPoint, ...]) -> FlightPoint | None:
    return pts[-1] if pts else None


def _motor_table(st: VehicleStatus, vd: VehicleDrift | None) -> str:
    status = {m.motor: m for m in st.motors}
    series = vd.series if vd is not None else {}
    flags = {f.motor: f for f in vd.flags} if vd is not None else {}
    motors = sorted(set(status) | set(series))
    if not motors:
        return ""
    out = ['<table class="motors"><thead><tr><th class="num">motor</th><th>verdict in the latest flight</th>'
           '<th class="num">loe_flight [95 % CI]</th><th>from flight</th>'
           '<th class="num">drift_loe ± SE (latest)</th><th>drift</th></tr></thead><tbody>']
    for motor in motors:
        m = status.get(motor)
        last = _last_point(series.get(motor, ()))
        if last is not None:
            verdict = last.verdict
        else:
            verdict = m.verdict if m is not None and m.latest else NOT_JUDGED
        if m is not None:
            ci = f" [{_f(m.ci[0])}, {_f(m.ci[1])}]" if m.ci[0] is not None and m.ci[1] is not None else ""
            loe = f"{_f(m.loe_flight)}{ci}"
            src = f"{m.flight_no}" + ("" if m.latest else " (not judged since)")
        else:
            loe, src = "—", "never judged"
        drift = "—"
        if last is not None and last.drift_loe is not None:
            drift = _f(last.drift_loe) + (f" ± {_f(last.drift_se)}" if last.drift_se is not None else "")
        f = flags.get(motor)
        flag = f'<span class="flag">{escape(_flag_text(f))}</span>' if f is not None else "—"
        out.append(f'<tr><td class="num">{motor}</td><td>{_v(verdict)}</td><td class="num">{escape(loe)}</td>'
                   f'<td>{escape(src)}</td><td class="num">{escape(drift)}</td><td>{flag}</td></tr>')
    out.append("</tbody></table>")
    return "\n".join(out)


def _section(st: VehicleStatus, vd: VehicleDrift | None, name: str, picture: str | None) -> str:
    out = [f'<section class="vehicle" id="{name}">', f"<h2>{escape(st.vehicle_id)}</h2>",
           f'<p class="meta">identified by {escape(st.vehicle_from)} · {_n(st.flights, "flight")}, '
           f"{st.judged} judged, {st.not_judged} not judged · latest {_v(st.latest_verdict)} "
           f"{escape(_when(st.latest_time))} · <code>{escape(st.latest_path)}</code></p>"]
    if vd is not None:
        out.append(f'<p class="meta">baseline: {escape(vd.baseline_note)}</p>')
        for f in vd.flags:
            out.append(f'<p class="evidence"><span class="flag">{escape(_flag_text(f))}</span><br>'
                       f"{escape(_evidence(f))}</p>")
    if picture is not None:
        out.append(f'<img class="plot" src="{escape(picture)}" alt="LOE per motor over the flights of '
                   f'{escape(st.vehicle_id)}">')
    if picture is None and not _judged_any(st, vd):
        where = "its one flight" if st.flights == 1 else f"any of its {st.flights} flights"
        out.append(f'<p class="why">No motor was judged in {where}: nothing to draw yet.</p>')
    elif picture is None:
        out.append('<p class="why">No drift series for this vehicle: nothing to draw.</p>')
    out.append(_motor_table(st, vd))
    out.append("</section>")
    return "\n".join(out)


def _judged_any(st: VehicleStatus, vd: VehicleDrift | None) -> bool:
    return _has_points(vd) or any(m.verdict != NOT_JUDGED for m in st.motors)


def _has_points(vd: VehicleDrift | None) -> bool:
    return vd is not None and any(_value(p)[0] is not None for pts in vd.series.values() for p in pts)


def render_report(statuses: list[VehicleStatus], drifts: list[VehicleDrift], out_dir: str | Path, *,
                  source: str = "", generated: datetime | None = None) -> ReportResult:
    """Writes the page and the pictures of ``statuses`` (:meth:`History.status`) with their ``drifts``
    (:func:`mavhealth.fleet.drift.vehicle_drift`) into ``out_dir`` (made if missing). ``source``: the
    history's name, shown; ``generated``: the time shown as the report's (UTC)."""
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(out, f"cannot create the report folder: {exc.strerror or exc}") from None
    if not out.is_dir():
        raise OutputError(out, "not a folder")
    from .drift import flagged_first

    rows = flagged_first(statuses, drifts)
    names: dict[str, str] = {}
    pictures: list[Path] = []
    sections = []
    for st, vd in rows:
        name = names[st.vehicle_id] = safe_name(st.vehicle_id)
        picture = None
        if _has_points(vd):
            picture = f"{name}.png"
            write_atomic(out / picture, plot_vehicle(vd))
            pictures.append(out / picture)
        sections.append(_section(st, vd, name, picture))
    flagged = sum(len(vd.flags) for _st, vd in rows if vd is not None)
    flights = sum(st.flights for st in statuses)
    judged = sum(st.judged for st in statuses)
    when = f" · generated {generated:%Y-%m-%d %H:%M} UTC" if generated is not None else ""
    src = f"<code>{escape(source)}</code> · " if source else ""
    body = ["<h1>mavhealth fleet report</h1>",
            f'<p class="meta">{src}{_n(len(statuses), "vehicle")}, {_n(flights, "flight")} ({judged} judged, '
            f"{flights - judged} not judged), {_n(flagged, 'drift-flagged motor')}{when}</p>"]
    if not statuses:
        body.append("<p>The history holds no flight yet: <code>mavhealth fleet run LOG_OR_DIR… --db "
                    f"{escape(source or 'FILE')}</code> adds some.</p>")
    else:
        body.append(_overview([(st, vd, names[st.vehicle_id]) for st, vd in rows]))
        body.append('<p class="why">LOE: loss of effectiveness (0 healthy, 1 dead). drift_loe: the motor\'s '
                    "loss against the vehicle's own baseline flights; loe_flight: the flight's own "
                    "estimate.</p>")
        body += sections
    page = ("<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
            "<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n"
            f"<title>mavhealth fleet report{escape(' — ' + source) if source else ''}</title>\n"
            f"<style>{CSS}</style>\n</head>\n<body>\n" + "\n".join(body) + "\n</body>\n</html>\n")
    index = out / INDEX
    write_atomic(index, page.encode("utf-8", "replace"))
    return ReportResult(index, len(statuses), flagged, tuple(pictures))


def write_report(history: History, out_dir: str | Path, *, source: str = "",
                 generated: datetime | None = None, settings=None) -> ReportResult:
    """The report of ``history`` (its :meth:`~History.status` and
    :func:`~mavhealth.fleet.drift.vehicle_drift` with ``settings``) into ``out_dir``."""
    from .drift import vehicle_drift

    return render_report(history.status(), vehicle_drift(history, settings), out_dir, source=source,
                         generated=generated)

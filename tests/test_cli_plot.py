"""``mavhealth plot``: the PNG of a run (LOE per motor with σ, levels, alerts, not-judged spans), drawn from
a simulator flight with a motor fault replayed; the figure is inspected, not just the file."""

from __future__ import annotations

import json
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader
from test_cli_export import _other_mcap

from mavhealth.cli import main
from mavhealth.cli.plot import figure_of, plot_run, read_series

REPO = Path(__file__).resolve().parents[1]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
NEITHER = "neither an MCAP file nor a summary JSON"


def _png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC, "not a PNG"
    assert data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


@pytest.fixture(scope="module")
def fault_run(tmp_path_factory) -> dict:
    """A 45 s simulator flight, motor 1 losing 40 % at 30 s, replayed: its tlog, MCAP and summary."""
    d = tmp_path_factory.mktemp("plot")
    tlog = d / "fault.tlog"
    subprocess.run([sys.executable, "-m", "sitl_stub", "--fast", "--tlog", str(tlog), "--mission",
                    "takeoff-hover-land", "--duration", "45", "--fault", "1:step:0.4@30", "--seed", "3",
                    "-q"],
                   cwd=REPO, check=True, timeout=60)
    assert main(["replay", str(tlog), "--logs", str(d)]) == 1  # a warning
    summary_path = d / "fault.summary.json"
    return {"dir": d, "mcap": d / "fault.mcap", "summary_path": summary_path,
            "summary": json.loads(summary_path.read_text())}


def _estimates(mcap: Path) -> list[tuple[float, dict]]:
    with open(mcap, "rb") as f:
        return [(m.log_time / 1e9, json.loads(m.data))
                for _, ch, m in make_reader(f).iter_messages(topics=["/mavhealth/loe"])]


def test_plot_run_writes_a_png_of_1400_by_900(fault_run, tmp_path):
    out = plot_run(fault_run["mcap"], tmp_path / "sub" / "run.png", fault_run["summary"])
    assert out == tmp_path / "sub" / "run.png"
    assert _png_size(out) == (1400, 900)
    assert out.stat().st_size > 20_000  # a drawing, not an empty canvas


def test_the_figure_has_one_loe_line_per_motor_with_the_estimates_of_the_mcap(fault_run):
    series = read_series(fault_run["mcap"], fault_run["summary"])
    fig = figure_of(series)
    axes = [ax for ax in fig.axes if ax.get_visible()]
    assert len(axes) == 4
    estimates = _estimates(fault_run["mcap"])
    for i, ax in enumerate(axes, 1):
        lines = [ln for ln in ax.get_lines() if (ln.get_gid() or "").startswith("loe")]
        assert [ln.get_gid() for ln in lines] == [f"loe{i}"], "one LOE line per motor, on its own axes"
        x, y = lines[0].get_xdata(), lines[0].get_ydata()
        assert len(x) == len(estimates)
        k = len(estimates) // 2  # a step in the hover: judged, its LOE in the MCAP
        t, d = estimates[k]
        assert x[k] == pytest.approx(t)
        assert y[k] == pytest.approx(d[f"loe{i}"])
        assert [c.get_gid() for c in ax.collections].count(f"sigma{i}") == 1
        levels = {ln.get_gid(): ln.get_ydata()[0] for ln in ax.get_lines() if ln.get_gid() in ("warning",
                                                                                               "critical")}
        assert levels == {"warning": 0.2, "critical": 0.5}  # the run does not record them: the defaults


def test_the_alert_is_marked_on_its_motor_only_at_its_time(fault_run):
    alerts = fault_run["summary"]["alerts"]
    assert [(a["motor"], a["level"]) for a in alerts][:1] == [(1, "warning")]
    fig = figure_of(read_series(fault_run["mcap"], fault_run["summary"]))
    markers = {i: [ln for ln in ax.get_lines() if (ln.get_gid() or "").startswith("alert")]
               for i, ax in enumerate(fig.axes[:4], 1)}
    assert [m.get_gid() for m in markers[1]][0] == "alert1:warning"
    assert markers[1][0].get_xdata()[0] == pytest.approx(alerts[0]["t_s"], abs=1e-3)
    assert markers[2] == markers[3] == markers[4] == []
    labels = [t.get_text() for t in fig.axes[0].texts]
    assert any("M1 WARNING" in text for text in labels)


def test_the_not_judged_spans_are_shaded(fault_run):
    series = read_series(fault_run["mcap"])
    fig = figure_of(series)
    ax = fig.axes[0]
    ground = [c for c in ax.collections if c.get_gid() == "not_airborne"]
    assert len(ground) == 1
    first_airborne = series.t_s[series.airborne.index(True)]
    x0, width = ground[0].get_paths()[0].get_extents().x0, ground[0].get_paths()[0].get_extents().width
    assert x0 == pytest.approx(series.t_s[0]) and x0 + width == pytest.approx(first_airborne)
    # airborne but settling after the filter's start: the summary's not-judged reason, shaded apart
    assert fault_run["summary"]["motors"][0]["not_judged"]
    assert [c.get_gid() for c in ax.collections].count("not_judged1") == 1


def test_the_levels_of_a_summary_that_records_them_are_drawn(fault_run):
    summary = {**fault_run["summary"], "levels": {"warning": 0.3, "critical": 0.6}}
    series = read_series(fault_run["mcap"], summary)
    assert (series.warning, series.critical, series.levels_from) == (0.3, 0.6, "summary")


def test_plot_of_a_summary_finds_its_mcap_and_writes_beside_it(fault_run, capsys):
    out = fault_run["dir"] / "fault.png"
    out.unlink(missing_ok=True)
    assert main(["plot", str(fault_run["summary_path"]), "--warning", "0.25"]) == 0
    assert capsys.readouterr().out.strip() == f"wrote {out}"
    assert _png_size(out) == (1400, 900)


def test_a_summary_whose_mcap_is_missing_is_said_in_one_line(fault_run, tmp_path, capsys):
    lone = tmp_path / "lone.summary.json"
    shutil.copy(fault_run["summary_path"], lone)
    assert main(["plot", str(lone)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0
    assert str(tmp_path / "lone.mcap") in err and "is not there" in err
    assert not (tmp_path / "lone.png").exists()


def test_a_cut_mcap_is_plotted_to_where_it_ends_and_said(fault_run, tmp_path, capsys):
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(fault_run["mcap"].read_bytes()[:150_000])
    assert main(["plot", str(cut), "-o", str(tmp_path / "cut.png")]) == 0
    captured = capsys.readouterr()
    assert "cut short" in captured.err and captured.err.count("\n") == 1
    assert _png_size(tmp_path / "cut.png") == (1400, 900)
    series = read_series(cut)
    assert series.stopped and 0 < len(series.t_s) < len(_estimates(fault_run["mcap"]))


@pytest.mark.parametrize("make, expected", [
    (lambda d: d / "missing.mcap", "no such file"),
    (lambda d: d, "is a directory"),
    (lambda d: (d / "x.tlog").write_bytes(b"\xfe\x09" * 50) and d / "x.tlog", NEITHER),
    (lambda d: _other_mcap(d / "other.mcap"), "no /mavhealth/loe channel"),
    (lambda d: (d / "list.json").write_text("[1, 2]") and d / "list.json", NEITHER),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, make, expected):
    path = make(tmp_path)
    assert main(["plot", str(path), "-o", str(tmp_path / "out.png")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("mavhealth: ") and err.count("\n") == 1 and expected in err
    assert not (tmp_path / "out.png").exists()

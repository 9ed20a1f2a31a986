"""`mavhealth fleet report`: a history made by `mavhealth fleet run` on small simulator flights (one
worker) into a page: it parses, names every vehicle, links a real PNG per vehicle with a judged motor,
escapes what comes from the logs (a `--vehicle-id` with a script in it), says so when there is nothing
to show (an empty history, a vehicle with no judged motor), leaves other files alone and fails with
one line on a folder it cannot write. The picture itself on hand-built drift records with a flag."""

from __future__ import annotations

import re
import subprocess
import sys
from datetime import datetime, timedelta
from html.parser import HTMLParser
from pathlib import Path

import pytest
from fleetdb import cli as _cli

from mavhealth.fleet.drift import DriftFlag, FlightPoint, VehicleDrift
from mavhealth.fleet.history import History, MotorStatus, VehicleStatus
from mavhealth.fleet.report import not_judged_flights, plot_vehicle, render_report, safe_name
from sitl_stub.__main__ import main as sim_main

PNG = b"\x89PNG\r\n\x1a\n"
EVIL = "<script>alert('x')</script> sysid:1 QUAD & co"


def _sim(path: Path, seed: int, *extra: str, mission: str = "hover", duration: str = "38") -> None:
    """A simulator flight into ``path`` at low stream rates (a fast replay; the balance needs no more)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    assert sim_main(["--fast", "-q", "--tlog", str(path), "--mission", mission, "--duration", duration,
                     "--seed", str(seed), "--rates", "att=5,pos=5,servo=5,sys=1,ext=1", *extra]) == 0


@pytest.fixture(scope="module")
def history(tmp_path_factory) -> Path:
    """quadA/: three healthy hovers (its baseline: 30 s of balance each), then two with motor 2 weak
    from the start (a worn motor: each flight healthy by itself, a drift against the baseline); quadS/:
    one flight too short to judge; and one flight under a vehicle id with a script in it (a second run,
    ``--vehicle-id``)."""
    root = tmp_path_factory.mktemp("report_logs")
    for n in range(1, 4):
        _sim(root / "fleet" / "quadA" / f"f{n}.tlog", 10 + n)
    for n, loss in ((4, 0.15), (5, 0.25)):
        _sim(root / "fleet" / "quadA" / f"f{n}.tlog", 10 + n, "--fault", f"2:step:{loss}@3")
    _sim(root / "fleet" / "quadS" / "short.tlog", 20, mission="takeoff-hover-land", duration="9")
    _sim(root / "given" / "g1.tlog", 21, mission="takeoff-hover-land", duration="15")
    db = tmp_path_factory.mktemp("report_db") / "fleet.duckdb"
    rc, out, err = _cli("fleet", "run", str(root / "fleet"), "--db", str(db), "--workers", "1")
    assert rc == 2 and "6 flights stored" in out, out + err  # 2: the short flight is not judged
    rc, out, err = _cli("fleet", "run", str(root / "given"), "--db", str(db), "--workers", "1",
                        "--vehicle-id", EVIL)
    assert rc == 0 and "1 flight stored" in out, out + err
    return db


class _Page(HTMLParser):
    """The tags, the text and the images of a page."""

    def __init__(self):
        super().__init__(convert_charrefs=True)
        self.tags: list[str] = []
        self.text: list[str] = []
        self.imgs: list[dict] = []
        self.ids: list[str] = []

    def handle_starttag(self, tag, attrs):
        self.tags.append(tag)
        a = dict(attrs)
        if tag == "img":
            self.imgs.append(a)
        if "id" in a:
            self.ids.append(a["id"])

    def handle_data(self, data):
        self.text.append(data)


def _parse(html: str) -> _Page:
    page = _Page()
    page.feed(html)
    page.close()
    return page


def _is_png(path: Path) -> bool:
    data = path.read_bytes()
    return data[:8] == PNG and len(data) > 10_000


def test_the_page_names_every_vehicle_and_links_its_picture(history, tmp_path):
    out = tmp_path / "report"
    out.mkdir()
    (out / "notes.txt").write_text("mine\n")
    rc, stdout, err = _cli("fleet", "report", "--db", str(history), "--out", str(out))
    assert rc == 0, err
    assert re.fullmatch(r"fleet report: 3 vehicles, 1 flagged motor -> .*index\.html\n", stdout), stdout
    assert stdout.rstrip().endswith(str(out / "index.html"))
    html = (out / "index.html").read_text(encoding="utf-8")
    page = _parse(html)
    text = " ".join(page.text)
    for vid in ("folder:quadA", "folder:quadS", EVIL):
        assert vid in text
    # the script in the vehicle id is text, never a tag, and no script runs anywhere
    assert "script" not in page.tags and "<script>" not in html and "&lt;script&gt;" in html
    assert not re.search(r"https?://", html) and "<link" not in html  # self-contained
    srcs = [img["src"] for img in page.imgs]
    assert len(srcs) == 2  # quadA and the given one; quadS judged no motor
    for src in srcs:
        assert "/" not in src and not src.startswith(".")  # relative, in the folder
        assert _is_png(out / src), src
    assert f"{safe_name('folder:quadA')}.png" in srcs and f"{safe_name(EVIL)}.png" in srcs
    assert len(set(page.ids)) == len(page.ids) == 3  # a section per vehicle, linked from the overview
    assert "No motor was judged in its one flight" in text  # quadS
    # the overview first, then the sections; the latest verdicts from the history
    assert html.index('class="overview"') < html.index('<section class="vehicle"')
    assert "WARNING" in text and "HEALTHY" in text and "NOT JUDGED" in text
    # quadA's worn motor: flagged by its drift against the baseline, in the overview and its section
    assert re.search(r"motor 2: flagged at flight [456] \(", text) and "drift 0.25" in text, text
    assert html.index("folder:quadA") < html.index("folder:quadS")  # the vehicle to look at first
    assert (out / "notes.txt").read_text() == "mine\n"  # other files are left alone
    assert sorted(p.name for p in out.iterdir()) == sorted(["index.html", "notes.txt", *srcs])  # no temp file


def test_a_folder_that_cannot_be_written_is_one_line_and_exit_2(history, tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder\n")
    rc, stdout, err = _cli("fleet", "report", "--db", str(history), "--out", str(blocker / "report"))
    assert rc == 2 and stdout == ""
    assert len(err.strip().splitlines()) == 1
    assert err.startswith(f"mavhealth: cannot write {blocker / 'report'}"), err
    rc, stdout, err = _cli("fleet", "report", "--db", str(history), "--out", str(blocker))
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "cannot write" in err, err
    rc, _out, err = _cli("fleet", "report", "--db", str(tmp_path / "none.duckdb"), "--out",
                         str(tmp_path / "r"))
    assert rc == 2 and "no such history" in err and not (tmp_path / "r").exists()


def test_an_empty_history_gives_a_page_saying_so(tmp_path):
    db = tmp_path / "empty.duckdb"
    History(db).close()
    rc, stdout, err = _cli("fleet", "report", "--db", str(db), "--out", str(tmp_path / "r"))
    assert rc == 0, err
    assert stdout.startswith("fleet report: 0 vehicles, 0 flagged motors -> ")
    page = _parse((tmp_path / "r" / "index.html").read_text(encoding="utf-8"))
    assert "holds no flight yet" in " ".join(page.text) and not page.imgs


# --- the picture and the page on hand-built records ------------------------------------------------------

def _drift(vehicle_id: str = "uid:001A002F 30395113", flights: int = 14) -> VehicleDrift:
    """Four motors over ``flights`` flights: motor 3 wears from flight 6 (+0.02/flight), flight 4 not
    judged, flights 1-3 the baseline (no drift against it before it is complete)."""
    t0 = datetime(2024, 5, 1, 9, 30)
    series = {}
    for motor in range(1, 5):
        pts = []
        for n in range(1, flights + 1):
            when = t0 + timedelta(days=n)
            if n == 4:
                pts.append(FlightPoint(n, f"{n:064x}", when, f"/logs/{n}.tlog", "not judged", None, None,
                                       None, False))
                continue
            wear = 0.02 * (n - 5) if motor == 3 and n > 5 else 0.0
            own = 0.01 * ((n * motor) % 3) + wear
            drift = None if n < 3 else wear + 0.005 * ((n + motor) % 2)
            verdict = "warning" if wear > 0.1 else "healthy"
            pts.append(FlightPoint(n, f"{n:064x}", when, f"/logs/{n}.tlog", verdict, own, drift,
                                   None if drift is None else 0.012, n <= 3))
        series[motor] = tuple(pts)
    flag = DriftFlag(motor=3, flagged_at=9, kind="rising", drift_loe=0.18, slope_per_flight=0.02,
                     evidence="motor 3: drift 0.18 ± 0.02 against the baseline at flight 14; rising since "
                     "flight 9")
    return VehicleDrift(vehicle_id, "uid", flights, (1, 2, 3), "flights 1-3", series, (flag,))


def test_the_picture_of_a_flagged_vehicle_is_a_png(tmp_path):
    vd = _drift()
    assert not_judged_flights(vd) == [4]
    png = plot_vehicle(vd)
    assert png[:8] == PNG and len(png) > 20_000
    status = VehicleStatus(vd.vehicle_id, "uid", 14, 13, "warning", "motor 3 warning", datetime(2024, 5, 15),
                           "/logs/14.tlog", (MotorStatus(3, 0.19, (0.17, 0.21), "warning", 14, True),
                                             MotorStatus(1, 0.01, (0.0, 0.02), "healthy", 14, True)))
    bare = _drift("sysid:1 QUAD", flights=5)
    bare = VehicleDrift(bare.vehicle_id, "sysid", 5, (), "fewer than 3 judged flights", bare.series, ())
    result = render_report([status, VehicleStatus("sysid:1 QUAD", "sysid", 5, 4, "healthy", None, None,
                                                  "/logs/b.tlog", ())], [vd, bare], tmp_path / "r",
                           source="fleet.duckdb")
    assert (result.vehicles, result.flagged_motors, len(result.pictures)) == (2, 1, 2)
    assert all(_is_png(p) for p in result.pictures)
    html = result.index.read_text(encoding="utf-8")
    assert "motor 3: flagged at flight 9 (rising), +0.020/flight" in html
    assert "rising since flight 9" in html  # the evidence, in the overview and the section


def test_safe_names_are_files_and_unique():
    ids = ["uid:001A002F 30395113", "sysid:1 QUAD", "sysid:1 quad", "sysid:1/QUAD", "../../etc/passwd", "",
           "ü" * 300, EVIL]
    names = [safe_name(v) for v in ids]
    assert len(set(names)) == len(names)
    assert all(re.fullmatch(r"[A-Za-z0-9._-]{1,60}", n) and not n.startswith(".") for n in names), names
    assert names[0].startswith("uid_001A002F_30395113-")


def test_matplotlib_is_imported_only_by_the_report():
    code = ("import sys, mavhealth.fleet.command, mavhealth.fleet.report; "
            "sys.exit('matplotlib' in sys.modules)")
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0

"""A full-page screenshot of a ``mavhealth fleet report`` page, taken in Debian's chromium, headless.

    python -m bench.fleet_report_shot --db fleet.duckdb --out report/   # the report, then its picture
    python -m bench.fleet_report_shot --report report/                  # the picture of a report made
    python -m bench.fleet_report_shot --report report/ --shot /tmp/page.png

The picture goes to ``bench/results/fleet_report.png`` unless ``--shot`` says where. Not run in CI:
it needs chromium (``apt-get install chromium``). Chromium's ``--screenshot`` takes the window, not the
page, so the window is made taller than the page can be and the blank rows below the page are cut off
(with Pillow, which matplotlib brings). Chromium runs with a new, temporary profile and with every
background connection off (the page itself fetches nothing).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from bench._common import RESULTS, parser, start

WIDTH_PX = 1400
MAX_HEIGHT_PX = 16000  # chromium's window (the page is cut to its content after)
PER_VEHICLE_PX = 900  # a vehicle's section: its picture and its motors' table
PAGE_TOP_PX = 700  # the title and the overview
TIMEOUT_S = 120
CHROMIUM = ("chromium", "chromium-browser")
FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--hide-scrollbars", "--disable-extensions", "--mute-audio")


def find_chromium(given: str | None = None) -> str:
    for name in (given,) if given else CHROMIUM:
        path = shutil.which(name) or (name if given and Path(name).is_file() else None)
        if path:
            return path
    raise SystemExit("fleet_report_shot: no chromium found" + (f" at {given}" if given else "")
                     + ": install Debian's chromium: apt-get install chromium")


def _height(index: Path) -> int:
    """A window surely taller than the page: from the number of vehicle sections in it."""
    sections = index.read_text(encoding="utf-8", errors="replace").count('<section class="vehicle"')
    return min(MAX_HEIGHT_PX, PAGE_TOP_PX + PER_VEHICLE_PX * sections + 60 * sections + 400)


def _trim(shot: Path, margin_px: int = 24) -> tuple[int, int]:
    """Cuts the rows below the page's last non-background row (keeping ``margin_px``); its new size."""
    from PIL import Image, ImageChops

    with Image.open(shot) as im:
        im.load()
    rgb = im.convert("RGB")
    background = Image.new("RGB", rgb.size, rgb.getpixel((rgb.width - 1, rgb.height - 1)))
    box = ImageChops.difference(rgb, background).getbbox()
    if box is not None and box[3] + margin_px < rgb.height:
        rgb.crop((0, 0, rgb.width, box[3] + margin_px)).save(shot)
    with Image.open(shot) as im:
        return im.size


def screenshot(index: Path, shot: Path, chromium: str | None = None,
               width_px: int = WIDTH_PX) -> tuple[int, int]:
    """``index`` (an HTML file) in headless chromium, its full page into the PNG ``shot``; its size."""
    exe = find_chromium(chromium)
    index = index.resolve()
    if not index.is_file():
        raise SystemExit(f"fleet_report_shot: no report page at {index}")
    shot = shot.resolve()
    shot.parent.mkdir(parents=True, exist_ok=True)
    tmp_shot = shot.with_name(f".{shot.name}.{os.getpid()}.png")
    with tempfile.TemporaryDirectory(prefix="mavhealth-chromium-") as profile:
        cmd = [exe, *FLAGS, f"--user-data-dir={profile}", f"--screenshot={tmp_shot}",
               f"--window-size={width_px},{_height(index)}", index.as_uri()]
        try:
            done = subprocess.run(cmd, capture_output=True, text=True, timeout=TIMEOUT_S, check=False)
        except subprocess.TimeoutExpired:
            tmp_shot.unlink(missing_ok=True)
            raise SystemExit(f"fleet_report_shot: chromium did not finish in {TIMEOUT_S} s") from None
    if done.returncode != 0 or not tmp_shot.is_file() or tmp_shot.stat().st_size == 0:
        tmp_shot.unlink(missing_ok=True)
        tail = "\n".join((done.stderr or "").strip().splitlines()[-5:])
        raise SystemExit(f"fleet_report_shot: chromium exited with {done.returncode} and wrote no screenshot "
                         f"at {shot}:\n{tail}")
    with open(tmp_shot, "rb") as f:
        if f.read(8) != b"\x89PNG\r\n\x1a\n":
            tmp_shot.unlink(missing_ok=True)
            raise SystemExit(f"fleet_report_shot: chromium wrote {tmp_shot}, not a PNG")
    size = _trim(tmp_shot)
    os.replace(tmp_shot, shot)
    return size


def main(argv: list[str]) -> int:
    ap = parser(__doc__, quick=False)
    ap.add_argument("--db", type=Path, metavar="FILE",
                    help="a fleet history: make its report into --out first")
    ap.add_argument("--out", type=Path, metavar="DIR", help="the report's folder (with --db)")
    ap.add_argument("--report", type=Path, metavar="DIR", help="a report made already (its index.html)")
    ap.add_argument("--shot", type=Path, default=RESULTS / "fleet_report.png", metavar="PNG",
                    help="the screenshot (default bench/results/fleet_report.png)")
    ap.add_argument("--chromium", metavar="PATH", help="the browser (default: chromium on the PATH)")
    ap.add_argument("--width", type=int, default=WIDTH_PX, help=f"window width, px (default {WIDTH_PX})")
    args = ap.parse_args(argv)
    if (args.db is None) == (args.report is None):
        ap.error("give --db FILE --out DIR (make the report, then its picture) or --report DIR")
    if args.db is not None:
        if args.out is None:
            ap.error("--db needs --out DIR (the report's folder)")
        find_chromium(args.chromium)  # before the report is made
        from mavhealth.cli import main as mavhealth

        rc = mavhealth(["fleet", "report", "--db", str(args.db), "--out", str(args.out)])
        if rc != 0:
            return rc
        folder = args.out
    else:
        folder = args.report
    index = folder / "index.html" if folder.is_dir() or folder.suffix != ".html" else folder
    width, height = screenshot(index, args.shot, args.chromium, args.width)
    print(f"fleet_report_shot: {index} -> {args.shot} ({width}x{height} px)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    start(main)

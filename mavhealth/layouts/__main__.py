"""``python -m mavhealth.layouts [--motors N] [--warning W] [--critical C] [-o FILE]``: the Foxglove
layout for N motors (default 4, the levels of a run by default) to FILE, or printed. The shipped file is
``python -m mavhealth.layouts -o mavhealth/layouts/mavhealth-foxglove.json`` (a test compares the two)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from mavhealth.errors import MavhealthError
from mavhealth.ids import MAX_MOTORS
from mavhealth.layouts import foxglove_layout, layout_json


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m mavhealth.layouts", description=__doc__.split("\n\n")[0])
    ap.add_argument("--motors", type=int, default=4, help="motor count (default 4)")
    ap.add_argument("--warning", type=float, help="LOE of the warning level (default that of the run, 0.2)")
    ap.add_argument("--critical", type=float, help="LOE of the critical level (default 0.5)")
    ap.add_argument("-o", "--output", type=Path, help="the file to write (default: print the layout)")
    args = ap.parse_args(argv)
    if not 1 <= args.motors <= MAX_MOTORS:
        ap.error(f"--motors: expected 1..{MAX_MOTORS}, got {args.motors}")
    try:
        text = layout_json(foxglove_layout(args.motors, args.warning, args.critical))
        if args.output is None:
            sys.stdout.write(text)
            return 0
        args.output.write_text(text, encoding="utf-8")
    except (MavhealthError, OSError) as exc:
        print(f"mavhealth.layouts: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {args.output}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

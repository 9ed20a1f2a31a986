"""``python -m sitl_stub``: fly the truth simulator as an ArduCopter-like MAVLink 2 vehicle.

Examples::

    python -m sitl_stub --out udpout:127.0.0.1:14550                      # live, real time, box mission
    python -m sitl_stub --tlog box.tlog --fast --fault 1:step:0.3@40      # generate a tlog, no network
    python -m sitl_stub --out udpout:127.0.0.1:14550 --mission hover --duration 120 --speed 2

    # an airframe the estimator does not know, anonymous, with vibration, logged at 10 Hz
    python -m sitl_stub --tlog held_out.tlog --fast --seed 4 --anonymous --vibration 0.3 \
        --airframe mass=1.3,inertia=0.7,arm=1.2,thrust=0.8,yaw=1.3,lag=0.05,delay=0.02,cg=10,spread=0.04 \
        --rates att=10,pos=10,servo=10

``--airframe SPEC`` (comma-separated KEY=VALUE, see ``sitl_stub.airframe``): factors on the frame's
nominal ``mass``, ``inertia`` (all axes), ``arm``, ``thrust`` (per motor), ``yaw`` (k_yaw) and
``drag``; ``lag`` (motor time constant, s; nominal 0.03) and ``delay`` (PWM-to-motor transport delay,
s; default 0); ``cg`` (horizontal CG offset, mm, random direction) or ``cgx``/``cgy`` (mm, body x
forward, y right); ``spread`` (each motor's max thrust times a factor drawn from [1-spread, 1+spread]).
The airframe is drawn from its own stream of ``--seed``; with it the controller flies on a noisy,
low-passed state estimate. ``--anonymous`` leaves out the SIM_STUB parameter; ``--vibration RAD_S``
adds rotor vibration of that amplitude to the reported body rates (and, integrated, the Euler angles).
Without these options every output is exactly what it was before they existed.

``--board-uid HEX`` (24 hex digits, as ArduPilot prints the MCU id: ``001A002F3039511333333539``) makes
the vehicle announce its flight controller's unique id as ArduPilot does (``sitl_stub.board``): the
banner STATUSTEXT "sitl_stub 001A002F 30395113 33333539" (``--board-name`` for another board name) and
AUTOPILOT_VERSION at boot and when asked -- so that simulated vehicles can be told apart.
``--airframe-seed N`` draws the airframe (its CG direction, its motors' spread) from N instead of
``--seed``: one vehicle's airframe over flights of different seeds. ``--tlog-epoch UNIX_S``: the tlog's
clock at simulation time 0 (default 1700000000, 2023-11-14T22:13:20Z), e.g. to give a vehicle's
successive flights successive times. Without them, again, nothing changes.

Exit status: 0 when the run completed, 2 (one line on stderr) for bad arguments or a link/tlog that
cannot be opened, 130 / 143 when stopped by SIGINT (Ctrl-C) / SIGTERM -- the tlog written so far is
flushed and closed in every case.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import signal
import sys
from collections.abc import Callable, Sequence

from .airframe import Airframe, parse_airframe
from .board import BOARD_NAME, BoardId, parse_board_uid
from .faults import parse_faults
from .missions import MISSIONS, Mission, make_mission
from .params import VehicleParams, hexa_x, octo_x, quad_x
from .sim import Simulator, Vibration

PROG = "python -m sitl_stub"
FRAMES: dict[str, Callable[[], VehicleParams]] = {"quad": quad_x, "hexa": hexa_x, "octo": octo_x}

log = logging.getLogger("sitl_stub")


class _UsageError(Exception):
    """A bad argument: reported as one line, exit status 2."""


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=PROG, description="Fly the sitl_stub truth simulator as an ArduCopter-like MAVLink 2 vehicle "
        "(sysid 1, compid 1) on UDP/TCP links and/or into a tlog.")
    p.add_argument("--out", action="append", default=[], metavar="CONN",
                   help="link KIND:HOST:PORT, KIND one of udpout, udpin, tcpin, tcp (repeatable), "
                        "e.g. udpout:127.0.0.1:14550")
    p.add_argument("--tlog", metavar="PATH", help="also write a tlog (8-byte big-endian µs stamp + packet)")
    p.add_argument("--mission", choices=list(MISSIONS), default="box", help="flight plan (default: box)")
    p.add_argument("--duration", type=float, metavar="S",
                   help="simulated seconds to run (default: the mission's default duration)")
    p.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="motor fault, e.g. 1:step:0.4@30, 2:ramp:0.02@30:0.6, 3:off@40 (repeatable)")
    p.add_argument("--seed", type=int, default=0,
                   help="random seed of noise, gusts, airframe and vibration (default: 0)")
    pace = p.add_mutually_exclusive_group()
    pace.add_argument("--speed", type=float, default=1.0, metavar="X",
                      help="real-time factor (default: 1.0)")
    pace.add_argument("--fast", action="store_true", help="run as fast as the CPU allows")
    p.add_argument("--rates", default="", metavar="STREAM=HZ,...",
                   help="stream rates, each dividing 400 Hz; streams att, pos, servo, sys, ext "
                        "(default: att=50,pos=25,servo=25,sys=1,ext=1; 0 = off)")
    p.add_argument("--frame", choices=list(FRAMES), default="quad", help="vehicle frame (default: quad)")
    p.add_argument("--airframe", metavar="SPEC",
                   help="fly an airframe unlike the frame's nominal one: comma-separated KEY=VALUE, keys "
                        "mass, inertia, arm, thrust, yaw, drag (factors, 1 = nominal), lag (motor time "
                        "constant s, nominal 0.03), delay (PWM-to-motor delay s, default 0), cg (CG offset "
                        "mm, random direction) or cgx, cgy (mm, x forward, y right), spread (motor thrust "
                        "factors drawn from [1-spread, 1+spread]); drawn from --seed; the controller then "
                        "flies on a noisy state estimate; e.g. mass=1.3,lag=0.05,cg=10,spread=0.04")
    p.add_argument("--airframe-seed", type=int, metavar="N",
                   help="draw the --airframe (CG direction, motor spread) from this seed instead of --seed: "
                        "one vehicle's airframe over flights of different seeds (default: --seed)")
    p.add_argument("--anonymous", action="store_true",
                   help="publish only ordinary ArduCopter parameters (no SIM_STUB)")
    p.add_argument("--vibration", type=float, default=0.0, metavar="RAD_S",
                   help="rotor vibration amplitude on the reported body rates, rad/s, at the rotors' "
                        "rotation frequencies (~110 Hz in a hover; aliased at low stream rates) "
                        "(default: 0 = off)")
    p.add_argument("--board-uid", metavar="HEX",
                   help="announce this flight-controller unique id as ArduPilot does: 24 hex digits, e.g. "
                        "001A002F3039511333333539 (banner STATUSTEXT board line and AUTOPILOT_VERSION at "
                        "boot and when asked; default: none)")
    p.add_argument("--board-name", metavar="NAME",
                   help=f"the board name of the --board-uid banner line (default: {BOARD_NAME})")
    p.add_argument("--tlog-epoch", type=float, metavar="UNIX_S",
                   help="tlog timestamp of simulation time 0, Unix s (default: 1700000000, "
                        "2023-11-14T22:13:20Z)")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    p.add_argument("-q", "--quiet", action="store_true", help="warnings and errors only")
    return p


def _mission(name: str, duration_s: float | None) -> tuple[Mission, float, str | None]:
    """The mission to fly, the simulated time to run and a note to log when they differ.

    A duration too short for the whole plan (e.g. 30 s of ``box``) flies the plan of the default
    duration and stops after ``duration_s``.
    """
    if duration_s is None:
        m = make_mission(name)
        return m, m.duration_s, None
    if not (math.isfinite(duration_s) and duration_s > 0):
        raise _UsageError(f"--duration: expected a finite time > 0 s, got {duration_s!r}")
    try:
        return make_mission(name, duration_s), duration_s, None
    except ValueError as e:
        default = make_mission(name)
        if duration_s >= default.duration_s:
            raise _UsageError(f"--duration: {e}") from None
        return default, duration_s, (f"mission {name} does not fit in {duration_s:g} s ({e}): flying its "
                                     f"{default.duration_s:g} s plan, stopping after {duration_s:g} s")


def _install_stop_handlers(request_stop: Callable[[str], None]) -> Callable[[], None]:
    """SIGINT/SIGTERM ask the run to stop at the next step boundary (a second one interrupts at once).

    Returns a function restoring the previous handlers.
    """
    seen: list[int] = []

    def handler(signum: int, frame: object) -> None:
        if seen:
            raise KeyboardInterrupt
        seen.append(signum)
        request_stop(signal.Signals(signum).name)

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}

    def restore() -> None:
        for s, h in old.items():
            signal.signal(s, h)

    return restore


def _run(args: argparse.Namespace) -> int:
    # Everything that can be checked without I/O first, so a bad argument opens nothing.
    if not (args.out or args.tlog):
        raise _UsageError("nothing to do: give --out CONN and/or --tlog PATH")
    if not args.fast and not (math.isfinite(args.speed) and args.speed > 0):
        raise _UsageError(f"--speed: expected a finite real-time factor > 0, got {args.speed!r}")
    if args.seed < 0:
        raise _UsageError(f"--seed: expected an int >= 0, got {args.seed}")
    vehicle = FRAMES[args.frame]()
    try:
        faults = parse_faults(args.fault, vehicle.n_motors)
    except ValueError as e:
        raise _UsageError(f"--fault: {e}") from None
    mission, duration_s, note = _mission(args.mission, args.duration)
    airframe: Airframe | None = None
    if args.airframe_seed is not None and (args.airframe is None or args.airframe_seed < 0):
        raise _UsageError("--airframe-seed: expected an int >= 0 given with --airframe, got "
                          f"{args.airframe_seed}{'' if args.airframe is not None else ' without --airframe'}")
    if args.airframe is not None:
        try:
            airframe = parse_airframe(args.airframe).realise(
                vehicle, args.seed if args.airframe_seed is None else args.airframe_seed)
        except ValueError as e:
            raise _UsageError(f"--airframe: {e}") from None
    vibration: Vibration | None = None
    if args.vibration != 0.0:
        if not (math.isfinite(args.vibration) and 0 < args.vibration <= 100):
            raise _UsageError(f"--vibration: expected an amplitude in [0, 100] rad/s (0 = off), "
                              f"got {args.vibration!r}")
        vibration = Vibration(args.vibration)

    board: BoardId | None = None
    if args.board_name is not None and args.board_uid is None:
        raise _UsageError("--board-name: give it with --board-uid")
    if args.board_uid is not None:
        try:
            name = BOARD_NAME if args.board_name is None else args.board_name
            board = parse_board_uid(args.board_uid, name)
        except ValueError as e:
            raise _UsageError(f"--board-uid: {e}") from None
    epoch_us: int | None = None
    if args.tlog_epoch is not None:
        if not args.tlog:
            raise _UsageError("--tlog-epoch: give it with --tlog")
        if not (math.isfinite(args.tlog_epoch) and 0 <= args.tlog_epoch < 9e12):
            raise _UsageError(f"--tlog-epoch: expected a Unix time in s in [0, 9e12), "
                              f"got {args.tlog_epoch!r}")
        epoch_us = round(args.tlog_epoch * 1e6)

    # pymavlink (and its MAVLINK20 environment variable) only once the arguments are known to be good.
    from .mavlink_out import (
        TLOG_EPOCH_US,
        MavlinkEmitter,
        StreamRates,
        TlogWriter,
        open_link,
        parse_connection,
    )

    try:
        rates = StreamRates.from_text(args.rates)
        rates.periods(400)
    except ValueError as e:
        raise _UsageError(f"--rates: {e}") from None
    for spec in args.out:
        try:
            parse_connection(spec)
        except ValueError as e:
            raise _UsageError(f"--out: {e}") from None
    sim = Simulator(params=vehicle, faults=faults, mission=mission, seed=args.seed, airframe=airframe,
                    vibration=vibration)

    with contextlib.ExitStack() as stack:
        links = []
        for spec in args.out:
            try:
                link = open_link(spec)
            except (OSError, ValueError) as e:
                raise _UsageError(f"--out: {e}") from None
            stack.callback(link.close)
            links.append(link)
        tlog = None
        if args.tlog:
            try:
                tlog = stack.enter_context(TlogWriter.create(
                    args.tlog, TLOG_EPOCH_US if epoch_us is None else epoch_us))
            except OSError as e:
                raise _UsageError(f"--tlog: {e}") from None
        emitter = MavlinkEmitter(sim, links, tlog, rates, anonymous=args.anonymous, board=board)
        stack.callback(_install_stop_handlers(emitter.request_stop))
        if note:
            log.info("%s", note)
        log.info("%s mission, %s, %g s, seed %d, %s%s%s", mission.name, args.frame, duration_s, args.seed,
                 "fast" if args.fast else f"{args.speed:g}x real time",
                 "".join(f", out {s}" for s in args.out), f", tlog {args.tlog}" if args.tlog else "")
        if airframe is not None:
            cx, cy = airframe.cg_offset_m
            log.info("airframe %s: CG (%.1f, %.1f) mm, thrust factors %s, MOT_THST_HOVER %.4f",
                     airframe.spec.to_text() or "nominal", 1e3 * cx, 1e3 * cy,
                     " ".join(f"{f:.3f}" for f in airframe.thrust_factors), airframe.hover_thrust_fraction)
        extras = (["anonymous (no SIM_STUB)"] if args.anonymous else []) + (
            [f"vibration {args.vibration:g} rad/s"] if vibration is not None else []) + (
            [f"board {board.text}"] if board is not None else []) + (
            [f"tlog epoch {epoch_us / 1e6:.6f} s"] if epoch_us is not None else [])
        if extras:
            log.info("%s", ", ".join(extras))
        stats = emitter.run(duration_s, speed=args.speed, fast=args.fast)
    log.info("%s after %.2f s simulated in %.2f s: %d packets (%d bytes) sent, %d received%s",
             f"stopped by {stats.stopped_by}" if stats.stopped_by else "done", stats.sim_time_s,
             stats.host_time_s, stats.packets_sent, stats.bytes_sent, stats.messages_received,
             f"; tlog {args.tlog} closed" if args.tlog else "")
    if stats.stopped_by in signal.Signals.__members__:
        return 128 + signal.Signals[stats.stopped_by].value
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point; returns the exit status (see the module docstring)."""
    parser = _parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # argparse: --help (0) or a malformed command line (2, usage on stderr)
        return e.code if isinstance(e.code, int) else 2
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING if args.quiet
                        else logging.INFO, format="sitl_stub: %(message)s", stream=sys.stderr)
    try:
        return _run(args)
    except _UsageError as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        log.info("interrupted")
        return 130


if __name__ == "__main__":
    sys.exit(main())

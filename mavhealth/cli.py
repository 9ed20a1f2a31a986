"""Command line: ``mavhealth demo`` (more subcommands arrive with the MAVLink plugin).

``demo`` flies the bundled simulator with an injected motor fault, feeds what a MAVLink stream would
carry (noisy position, velocity, attitude, body rates and integer PWM) to the estimator as it flies, and
prints the per-motor LOE as it goes and the first warning it raises.
"""

from __future__ import annotations

import argparse
import logging
import sys

import numpy as np

from .errors import MavhealthError
from .filters import DEFAULT_FILTER, FILTERS, FilterConfig, make_filter
from .model import MAVLINK12, ModelParams
from .thrust import MotorLag
from .vehicle import load_profile

log = logging.getLogger("mavhealth")


def _demo(args: argparse.Namespace) -> int:
    # the simulator is the demo's vehicle, not a dependency of the estimator
    from threadpoolctl import threadpool_limits

    from sitl_stub import SensorNoise, Simulator, make_mission, parse_faults

    threadpool_limits(1)  # tiny matrices: BLAS threads only contend
    profile = load_profile("sitl-quad")
    model = ModelParams.from_profile(profile)
    noise = SensorNoise()
    sim = Simulator(faults=parse_faults(args.fault, profile.n_motors),
                    mission=make_mission("hover", args.duration), seed=args.seed, noise=noise)
    stds = (noise.pos_m,) * 3 + (noise.euler_rad,) * 3 + (noise.vel_m_s,) * 3 + (noise.rates_rad_s,) * 3
    cfg = FilterConfig(r=tuple(s * s for s in stds), q_loe=1e-7)
    filt = None
    lag = None
    prev_t = None
    warned: set[int] = set()
    next_print_s = 1.0
    out = sys.stdout
    out.write(f"mavhealth demo: simulator hover, fault {', '.join(args.fault)}, filter {args.filter}\n")
    out.write("   t (s)  " + "  ".join(f"LOE{i + 1:<4d}" for i in range(profile.n_motors)) + "\n")
    for s in sim.iter_samples(args.duration, out_hz=100):
        y = np.array([*s.pos_ned_m, *s.euler_rad, *s.vel_ned_m_s, *s.rates_rad_s])
        frac = profile.thrust.fraction(np.asarray(s.pwm_us, dtype=float))
        if filt is None:
            filt = make_filter(args.filter, model, MAVLINK12, cfg, MAVLINK12.state_from(y))
            lag = MotorLag(profile.motor_tau_s, frac)
            u_prev, prev_t = lag.advance(frac, 0.01), s.t_s
            continue
        filt.step(u_prev, s.t_s - prev_t, y)
        u_prev, prev_t = lag.advance(frac, 0.01), s.t_s
        if s.t_s >= next_print_s - 1e-9:
            next_print_s += 1.0
            out.write(f"  {s.t_s:6.1f}  " + "  ".join(f"{v:7.3f}" for v in filt.loe) + "\n")
        if s.t_s >= 5.0:
            for i, v in enumerate(filt.loe):
                if v >= args.warn and i not in warned:
                    warned.add(i)
                    out.write(f"  {s.t_s:6.2f}  ALERT Motor {i + 1} LOE {v:.2f} WARNING\n")
    if not warned:
        out.write("no alert raised\n")
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="mavhealth", description="Per-motor health of multirotors.")
    sub = ap.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="simulated flight with an injected fault, estimated live")
    demo.add_argument("--fault", action="append", default=None,
                      help="fault spec such as 1:step:0.4@30 or 2:ramp:0.02@30:0.6 (repeatable)")
    demo.add_argument("--duration", type=float, default=45.0, help="seconds of flight (default 45)")
    demo.add_argument("--seed", type=int, default=1)
    demo.add_argument("--filter", choices=sorted(FILTERS), default=DEFAULT_FILTER)
    demo.add_argument("--warn", type=float, default=0.2, help="LOE that raises a warning (default 0.2)")
    demo.set_defaults(func=_demo)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if getattr(args, "fault", None) is None:
        args.fault = ["1:step:0.4@30"]
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        return args.func(args)
    except (MavhealthError, ValueError) as exc:
        print(f"mavhealth: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    raise SystemExit(main())

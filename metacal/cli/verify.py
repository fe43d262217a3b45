"""``metacal verify``: certify estimator gains (Lyapunov/LMI) at the real sample time.

Exit 0 when every certificate passes, 1 when one fails, 2 on bad input. The assumptions
(bounds on the disturbance rate, noise, residual, features, excitation) are options with
SI units; they are printed with the certificate. See :mod:`metacal.symbolic.stability`.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from metacal import MetacalError
from metacal.cli.common import positive_float
from metacal.mpc.dfbc import DFBCGains
from metacal.symbolic import stability as st
from metacal.symbolic.gains import DEFAULT_GAINS, Gains
from metacal.symbolic.network_bounds import model_bounds


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--gains", type=Path, metavar="FILE",
                        help="gains TOML (default: built-in defaults)")
    parser.add_argument("--model", type=Path, metavar="DIR",
                        help="trained artifact: phi bounds from weights (default: the "
                             "--phi-bar/--phi-rate assumptions)")
    parser.add_argument("--dt", type=positive_float,
                        help="sample time, s (default: the gains file's)")
    parser.add_argument("--json", action="store_true", help="print the certificate as JSON")
    a = parser.add_argument_group("assumptions (SI)")
    a.add_argument("--gamma-dot", type=float, default=5.0, metavar="X",
                   help="bound on ||gamma_dot|| (disturbance/residual rate), m/s^3 [5]")
    a.add_argument("--noise", type=float, default=0.0, metavar="X",
                   help="bound on the measurement noise ||n||, m/s^2 [0]")
    a.add_argument("--gamma-bar", type=float, default=0.5, metavar="X",
                   help="bound on the residual ||gamma||, m/s^2 [0.5]")
    a.add_argument("--theta-dot", type=float, default=0.1, metavar="X",
                   help="bound on ||theta*_dot||, m/s^3 [0.1]")
    a.add_argument("--basis", type=int, default=3, metavar="K",
                   help="basis size k without --model [3]")
    a.add_argument("--phi-bar", type=float, default=1.0, metavar="X",
                   help="feature bound |phi_j| without --model [1, tanh]")
    a.add_argument("--phi-rate", type=float, default=1.0, metavar="X",
                   help="bound on ||phi_dot|| without --model, 1/s [1]")
    a.add_argument("--input-rate", type=float, default=10.0, metavar="X",
                   help="with --model: bound on the rate of one window sample ||s_dot|| "
                        "(acceleration for a velocity window, m/s^2) [10]")
    a.add_argument("--envelope", type=float, default=None, metavar="S",
                   help="with --model: the window stays within S training standard deviations "
                        "of the training mean (required by a linear block, whose features are "
                        "bounded only on a bounded window; the report states it)")
    a.add_argument("--excitation", type=float, default=1.0, metavar="S_MIN",
                   help="assumed excitation: sum_i phi_i phi_i^T >= S_MIN I over the buffer [1]")
    a.add_argument("--s-max", type=float, metavar="X",
                   help="upper excitation bound (default n_c ||phi_bar||^2)")
    ctrl = DFBCGains()      # the controller's own gains object
    a.add_argument("--kp", type=float, nargs=3, default=list(ctrl.kp), metavar="KP",
                   help=f"DFBC position gains, 1/s^2 {list(ctrl.kp)}")
    a.add_argument("--kv", type=float, nargs=3, default=list(ctrl.kv), metavar="KV",
                   help=f"DFBC velocity gains, 1/s {list(ctrl.kv)}")
    parser.add_argument("--no-adaptive", action="store_true",
                        help="certify the observer (DO / FC with fixed theta) and loop only")
    parser.add_argument("--no-joint-lmi", action="store_true",
                        help="skip the polytopic joint LMI (cascade certificate only)")
    s = parser.add_argument_group("synthesis")
    s.add_argument("--synthesize", metavar="OUT",
                   help="choose L (and P) for the fastest decay under --k-max; write OUT.toml "
                        "and certify it")
    s.add_argument("--k-max", type=float, default=0.5, metavar="X",
                   help="noise-amplification limit ||K|| = ||h L|| (and h P s_max) [0.5]")


MAX_DT = 1.0
"""Largest ``--dt`` accepted, s: a disturbance estimator sampled slower than 1 Hz is outside
what the certificates model (the loop of a quadrotor runs at tens to hundreds of Hz)."""


def _check_nonneg(args) -> None:
    for name in ("gamma_dot", "noise", "gamma_bar", "theta_dot", "phi_bar", "phi_rate",
                 "input_rate", "excitation"):
        v = getattr(args, name)
        if not math.isfinite(v) or v < 0:
            raise MetacalError(f"--{name.replace('_', '-')} must be a finite number >= 0, got {v}")
    if args.basis < 1:
        raise MetacalError(f"--basis must be >= 1, got {args.basis}")
    if args.s_max is not None and not (math.isfinite(args.s_max) and args.s_max >= args.excitation):
        raise MetacalError("--s-max must be finite and >= --excitation")
    if args.dt is not None and not (math.isfinite(args.dt) and 0 < args.dt <= MAX_DT):
        raise MetacalError(f"--dt must be a sample time in (0, {MAX_DT:g}] s, got {args.dt}")
    for name in ("kp", "kv"):
        if not all(math.isfinite(v) and v > 0 for v in getattr(args, name)):
            raise MetacalError(f"--{name} must be 3 finite positive gains, "
                               f"got {getattr(args, name)}")


def run(args) -> int:
    _check_nonneg(args)
    ctrl = DFBCGains(kp=args.kp, kv=args.kv)    # validated like the controller's own gains
    gains = Gains.load_toml(args.gains) if args.gains else DEFAULT_GAINS
    if args.dt is not None:
        gains = gains.replace(dt=args.dt)
    if args.model:
        nb = model_bounds(args.model, args.input_rate, args.envelope)
        phi_bar, phi_rate = nb.phi_bar, nb.phi_rate_bar
    else:
        phi_bar, phi_rate = np.full(args.basis, args.phi_bar), args.phi_rate
    if args.synthesize:
        s_max = (args.s_max if args.s_max is not None
                 else gains.adaptive.n_c * float(phi_bar @ phi_bar))
        gains = st.synthesize_gains(gains.dt, k_max=args.k_max, s_min=args.excitation,
                                    s_max=s_max, base=gains,
                                    discretization=gains.observer.discretization)
        out = Path(args.synthesize)
        out = out if out.suffix == ".toml" else out.with_name(out.name + ".toml")
        gains.save_toml(out)
    adaptive = None
    if not args.no_adaptive:
        adaptive = st.AdaptiveAssumptions(
            phi_bar=phi_bar, phi_rate_bar=phi_rate, s_min=args.excitation, s_max=args.s_max,
            gamma_bar=args.gamma_bar, gamma_dot_bar=args.gamma_dot, theta_dot_bar=args.theta_dot,
            noise_bar=args.noise)
    report = st.certify(gains, dfbc=ctrl, gamma_dot_bar=args.gamma_dot, noise_bar=args.noise,
                        adaptive=adaptive, joint_lmi=not args.no_joint_lmi)
    d = report.to_dict()
    d["gains"] = gains.to_dict()
    envelope = args.envelope if args.model else None
    if envelope is not None:
        d["assumptions"]["envelope_std"] = envelope
    if args.synthesize:
        d["written"] = str(out)
    if args.json:
        print(json.dumps(d, indent=2, allow_nan=False))
    else:
        print(format_report(report))
        if envelope is not None:
            print(f"  assumed: the window within {envelope:g} training standard deviations of "
                  "the training mean (--envelope)")
        if args.synthesize:
            print(f"wrote {out}")
    return 0 if report.certified else 1


def format_report(report: st.Report) -> str:
    lines = [f"metacal verify: dt = {report.dt:g} s -> "
             f"{'CERTIFIED' if report.certified else 'NOT CERTIFIED'}"]
    for p in report.parts:
        rate = f"{p.decay_rate:.4g} 1/s"
        step = "" if p.contraction is None else f", {p.contraction:.4g}/step"
        b = ", ".join(f"{k} = {v:.4g}" for k, v in p.bounds.items()
                      if isinstance(v, float) and k != "kappa")
        lines.append(f"  {'ok  ' if p.certified else 'FAIL'} {p.name:20s} rate {rate}{step}"
                     + (f"; {b}" if b else ""))
    lines.append(f"  limiting: {report.limiting}")
    lines += [f"  {line}" for line in BOUNDS_NOTE]
    return "\n".join(lines)


BOUNDS_NOTE = (
    "what counts: the verdict and the decay rates (every error contracts at least that fast).",
    "the *_ultimate bounds (e_p_ultimate_m: position error, m) are worst cases, the largest "
    "error",
    "the assumed bounds (--gamma-dot, --noise, --gamma-bar, ...) allow after the transient, "
    "not a",
    "predicted error: they are loose by design and shrink with tighter assumptions.",
)
"""Printed under every report: how to read the bounds beside the verdict."""

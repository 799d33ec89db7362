"""``loopscope simulate`` (CONTRACT section 1): the thesis loop as a wide CSV.

The loop is thesis section 4.3: G(z) = (1.45z - 1)/(z^4 - 0.8z^3), PI with
Kc = 0.15, Ti = 1, Ts = 1 s, the chosen valve model with (S, J), measurement
noise of the given variance, and optionally a compensator between controller
and valve (``--compensator``, ``--comp-param NAME=VALUE``).
"""

from __future__ import annotations

import argparse
import csv
import io
import sys

__all__ = ["run", "parse_comp_params"]

_TEXT_SETTINGS = {"algorithm", "target"}


def parse_comp_params(items: list[str]) -> dict[str, float | str]:
    """``['a=2', 'hk=4']`` -> ``{'a': 2.0, 'hk': 4.0}``; a clear ValueError otherwise."""
    out: dict[str, float | str] = {}
    for item in items:
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep or not name or not value.strip():
            raise ValueError(f"--comp-param must be NAME=VALUE, got {item!r}")
        if name in _TEXT_SETTINGS:
            out[name] = value.strip()
            continue
        try:
            out[name] = float(value)
        except ValueError:
            raise ValueError(f"--comp-param {name} must be a number, got {value!r}") from None
    return out


def run(args: argparse.Namespace) -> int:
    """Simulate and write t,sp,pv,op,mv (and u_valve with a compensator); exit 0, or 2 on bad flags."""
    from engine.compensators import compensator_from_name
    from engine.errors import InputError
    from engine.simulate import PI, simulate_loop, thesis_process
    from engine.valves import model_from_name

    try:
        if args.n < 50:
            raise InputError(f"--n must be >= 50 samples, got {args.n}")
        if args.noise_var < 0:
            raise InputError(f"--noise-var must be >= 0, got {args.noise_var}")
        if args.seed is not None and args.noise_var == 0:
            # the loop has no random part without noise: say so rather than ignore the seed
            print("loopscope simulate: note: --seed has no effect with --noise-var 0 (the simulation is "
                  "deterministic); pass --noise-var V for a noisy run whose noise the seed sets", file=sys.stderr)
        process = thesis_process()
        valve = model_from_name(args.model, float(args.S), float(args.J))
        settings = parse_comp_params(list(args.comp_param or []))
        comp = compensator_from_name(args.compensator, ts=process.ts, S=float(args.S), **settings)
        sim = simulate_loop(process, PI(0.15, 1.0, process.ts), valve, int(args.n),
                            noise_var=float(args.noise_var) or None, compensator=comp,
                            rng=int(args.seed) if args.seed is not None else 0)
    except ValueError as exc:  # InputError is a ValueError
        print(f"loopscope simulate: {exc}", file=sys.stderr)
        return 2

    cols = ["t", "sp", "pv", "op", "mv"] + (["u_valve"] if sim.u_valve is not None else [])
    series = [sim.t, sim.sp, sim.pv, sim.op, sim.mv] + ([sim.u_valve] if sim.u_valve is not None else [])
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for row in zip(*series, strict=True):
        w.writerow([repr(float(v)) for v in row])
    text = buf.getvalue()
    if args.out:
        try:
            with open(args.out, "w", encoding="utf-8", newline="") as f:
                f.write(text)
        except OSError as exc:
            print(f"loopscope simulate: cannot write --out {args.out!r}: {exc.strerror}", file=sys.stderr)
            return 2
    else:
        sys.stdout.write(text)
    return 0

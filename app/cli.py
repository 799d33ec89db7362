"""The ``loopscope`` command (CONTRACT section 1).

Each subcommand's work lives in its own module; this file only parses flags
so that ``loopscope --help`` stays fast (heavy imports happen per command).
"""

from __future__ import annotations

import argparse
import os
import sys
from typing import NoReturn

# Every command analyses one loop per worker process, and the workers fill the cores: a BLAS
# thread pool per process (OpenBLAS starts one thread per core) only oversubscribes them. Set
# before anything imports numpy (a user's own setting wins). Measured (issue 19, loaded 2-core
# machine): bench_pipeline's five 20,000-sample loops cost 2 to 3 times the CPU with two BLAS
# threads than with one; `loopscope analyze` of 6 bench_cli files 5.6-7.0 s CPU vs 4.1-4.3 s.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="loopscope", description="Find sticky control valves in plant data.")
    sub = p.add_subparsers(dest="command", required=True)

    a = sub.add_parser("analyze", help="analyse every loop in every file")
    a.add_argument("files", nargs="+", metavar="FILE")
    a.add_argument("--ts", type=float, default=None, help="sampling time in seconds (overrides the time column)")
    a.add_argument("--loop-type", default=None, choices=["flow", "level", "pressure", "temperature", "other"])
    a.add_argument("--map", dest="mapping", default=None,
                   help='column roles as JSON, e.g. \'{"op": "FIC101.MV", "pv": "FIC101.PV"}\'')
    a.add_argument("--json", action="store_true", help="print one JSON document on stdout")
    a.add_argument("--jobs", type=int, default=None, help="worker processes (default: all cores)")

    s = sub.add_parser("simulate", help="closed-loop simulation written as a wide CSV",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter,
                       description="The thesis loop (section 4.3): G(z) = (1.45z - 1)/(z^4 - 0.8z^3), PI Kc 0.15, "
                                   "Ti 1 s, ts 1 s, through the chosen valve model; columns t (s), sp, pv, op, mv "
                                   "(op, mv in % of span).")
    s.add_argument("--model", required=True, choices=["stenman", "choudhury", "kano", "tlbt", "karnopp"],
                   help="valve friction model")
    s.add_argument("--S", type=float, default=0.0, help="stiction band S, %% of valve span")
    s.add_argument("--J", type=float, default=0.0, help="slip jump J, %% of valve span")
    s.add_argument("--n", type=int, default=2000, help="samples (ts = 1 s, so also seconds)")
    s.add_argument("--noise-var", type=float, default=0.0, help="variance of the PV measurement noise, PV units^2 "
                                                                 "(0: no noise, the run is deterministic)")
    s.add_argument("--seed", type=int, default=None, help="seed of the noise; has no effect with --noise-var 0 "
                                                          "(default: 0)")
    s.add_argument("--out", default=None, help="CSV path (default: stdout)")
    s.add_argument("--compensator", default="none",
                   choices=["none", "backlash_inverse", "knocker", "adaptive_inverse"])
    s.add_argument("--comp-param", action="append", default=[], metavar="NAME=VALUE",
                   help="compensator setting, repeatable (d_plus, d_minus, a, tau, hk, mu, ...)")

    v = sub.add_parser("serve", help="the web service")
    v.add_argument("--host", default=None)
    v.add_argument("--port", type=int, default=None)
    v.add_argument("--db", default=None, help="SQLAlchemy URL (default: SQLite under ./var)")
    v.add_argument("--scheduler", default=None, help="Dask scheduler address (default: in-process)")
    v.add_argument("--no-examples", action="store_true", help="do not load the bundled example loops")

    t = sub.add_parser("token", help="API tokens")
    tsub = t.add_subparsers(dest="token_command", required=True)
    tc = tsub.add_parser("create", help="print a new API token")
    tc.add_argument("--read-only", action="store_true")
    tc.add_argument("--db", default=None)
    return p


def _end_process(status: int) -> NoReturn:
    """Exit with ``status`` now, skipping the interpreter's teardown.

    After an analysis, tearing down numba's LLVM and the thousand-odd modules scipy
    and numba imported costs a quarter of a second of CPU (about a sixth of a small
    file's command, issue 19) and does nothing the command needs: the report is
    flushed here, the worker pool is already shut down, and numba writes its cache
    when it compiles, not at exit.
    """
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe: nothing left to tell it
            pass
    os._exit(status)


def main(argv: list[str] | None = None) -> int:
    """Run one subcommand; ``argv`` None means this process is the ``loopscope`` command itself
    (``analyze`` then ends the process, see :func:`_end_process`)."""
    args = _parser().parse_args(argv)
    if args.command == "analyze":
        from app.analyze_cmd import run as run_analyze

        status = run_analyze(args)
        if argv is None:
            _end_process(status)
        return status
    if args.command == "simulate":
        from app.simulate_cmd import run as run_simulate

        return run_simulate(args)
    if args.command == "serve":
        from app.serve_cmd import run as run_serve

        return run_serve(args)
    if args.command == "token":
        from app.serve_cmd import run_token

        return run_token(args)
    return 2  # pragma: no cover - argparse enforces the choices


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

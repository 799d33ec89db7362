"""Behaviour fingerprint: every report (with plots) of a fixed set of development loops, as JSON.

A speed-up that must not change behaviour is checked by running this in two trees and comparing
the outputs byte for byte (``cmp``). The loops: the 14 labelled ISDB loops (bench/bench_isdb.py),
development-family loops (bench/dev_family.py, dev seeds, ``--per-class`` per class) and the five
bench_pipeline loops at 20,000 and 86,400 samples (engine.simulate). Reports hold no timings.
Floats are written with repr (every bit).

Run: ``.venv/bin/python bench/fingerprint.py --out /tmp/fp_mine.json`` and, for the unchanged
tree, ``/work/main/.venv/bin/python bench/fingerprint.py --root /work/main --out /tmp/fp_main.json``,
then ``cmp /tmp/fp_main.json /tmp/fp_mine.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import time

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

ap = argparse.ArgumentParser()
ap.add_argument("--root", default=str(pathlib.Path(__file__).resolve().parents[1]),
                help="the tree whose engine runs (default: this file's tree)")
ap.add_argument("--out", required=True)
ap.add_argument("--per-class", type=int, default=3, help="development loops per dev_family class")
ap.add_argument("--long", action="store_true", help="also the bench_pipeline loops at 86,400 samples")
args = ap.parse_args()
ROOT = pathlib.Path(args.root).resolve()
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))  # this tree's bench helpers

from app.report import report_from_diagnosis  # noqa: E402
from engine.diagnose import diagnose  # noqa: E402


def _loops() -> list[tuple[str, object]]:
    import importlib.util

    def load(name: str):
        # the helpers are taken from the tree under test (--root), so both trees see the same loops
        spec = importlib.util.spec_from_file_location(f"fp_{name}", ROOT / "bench" / f"{name}.py")
        assert spec is not None and spec.loader is not None
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        return mod

    isdb, dev, pipe = load("bench_isdb"), load("dev_family"), load("bench_pipeline")
    out: list[tuple[str, object]] = [(f"isdb/{n}", lp) for n, lp, _ in isdb.isdb_loops()]
    out += [(n, lp) for n, lp, _ in dev.dev_family(args.per_class)]
    out += [(f"pipeline20000/{n}", lp) for n, lp in pipe.loops(20000)]
    if args.long:
        out += [(f"pipeline86400/{n}", lp) for n, lp in pipe.loops(86400)]
    return out


def main() -> None:
    cpu0 = time.process_time()
    with open(args.out, "w") as fh:
        for name, loop in _loops():
            rep = report_from_diagnosis(diagnose(loop), plots=True)
            fh.write(json.dumps({"case": name, "report": rep}, sort_keys=True) + "\n")
    print(f"{args.out}: CPU {time.process_time() - cpu0:.1f} s")


if __name__ == "__main__":
    main()

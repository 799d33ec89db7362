"""Peak memory of one loop's analysis (issue 19.5): a day, a week and a month of 1 s data.

Each length runs in its own fresh process (``python -c``): it loads the loop's
arrays from an ``.npz`` written here (engine.simulate: a sticky valve on a
FOPDT process, with noise), runs :func:`engine.diagnose.diagnose` and reports
its peak resident set (``resource.getrusage(RUSAGE_SELF).ru_maxrss``) before
and after the analysis. What a worker needs for that loop is the peak; the
import baseline is printed beside it. Target: a month (2.6 M samples) within 1 GB.
Under glibc the engine maps arrays of 4 MB and more on their own (engine/_jit.py), so
the peak is what the analysis holds at once, not freed heap kept resident. The records
are simulated in a process of their own: Linux keeps a process's peak RSS across exec,
so a child forked from a parent that had simulated a month would start from its peak.

Run: ``.venv/bin/python bench/bench_memory.py [--lengths day week month]``.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys
import tempfile

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

LENGTHS = {"day": 86_400, "week": 7 * 86_400, "month": 30 * 86_400}

CHILD = r"""
import json, resource, sys, time
import numpy as np
from engine.types import Loop
import engine.diagnose as _d  # noqa: F401 - the import baseline
from app.report import report_from_diagnosis
import importlib
dg = importlib.import_module("engine.diagnose")
rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
z = np.load(sys.argv[1])
loop = Loop(pv=z["pv"], op=z["op"], sp=z["sp"], ts=1.0, name="MEM")
t = time.perf_counter()
d = dg.diagnose(loop)
rep = report_from_diagnosis(d)
dt = time.perf_counter() - t
print(json.dumps({"base_kb": rss0, "peak_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
                  "seconds": dt, "verdict": rep["verdict"], "n": loop.n}))
"""

#: The loop's record, simulated and saved by a process of its own (see the module docstring).
MAKE = r"""
import sys
import numpy as np
from engine.simulate import PI, fopdt, simulate_loop
from engine.valves import Choudhury
s = simulate_loop(fopdt(1.0, 20.0, 5.0), PI(1.0, 20.0), Choudhury(4.0, 1.0), int(sys.argv[2]), noise_var=0.02, rng=0)
np.savez(sys.argv[1], pv=s.pv, op=s.op, sp=s.sp)
"""


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--lengths", nargs="*", default=list(LENGTHS), choices=list(LENGTHS))
    args = ap.parse_args()
    print(f"peak RSS of one loop's analysis, fresh process each [load average "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}]", flush=True)
    worst = 0.0
    with tempfile.TemporaryDirectory(prefix="bench_mem_") as tmp:
        for name in args.lengths:
            n = LENGTHS[name]
            path = pathlib.Path(tmp) / f"{name}.npz"
            g = subprocess.run([sys.executable, "-c", MAKE, str(path), str(n)], cwd=ROOT, capture_output=True,
                               text=True, env={**os.environ, "PYTHONPATH": str(ROOT)})
            if g.returncode != 0:
                print(f"  {name}: simulating the record failed ({g.returncode}):\n{g.stderr[-2000:]}")
                return 1
            r = subprocess.run([sys.executable, "-c", CHILD, str(path)], cwd=ROOT, capture_output=True, text=True,
                               env={**os.environ, "PYTHONPATH": str(ROOT)})
            if r.returncode != 0:
                print(f"  {name}: the analysis process failed ({r.returncode}):\n{r.stderr[-2000:]}")
                return 1
            out = json.loads(r.stdout.strip().splitlines()[-1])
            peak = out["peak_kb"] / 1024
            worst = max(worst, peak) if name == "month" else worst
            print(f"  {name:5s} ({out['n']:>9,d} samples): peak RSS {peak:6.0f} MB (after imports "
                  f"{out['base_kb'] / 1024:.0f} MB), analysis {out['seconds']:.1f} s, verdict {out['verdict']}",
                  flush=True)
    if "month" in args.lengths:
        print(f"  month within 1 GB: {'yes' if worst <= 1024 else 'NO'} ({worst:.0f} MB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

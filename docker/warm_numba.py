"""Fill the numba cache (``NUMBA_CACHE_DIR``) at image build time; fail if it stays cold.

Run by the Dockerfile as the image's user. A first child process runs the
service's analysis of every bundled example (``app.jobs.analyse_loop``: the
diagnosis, its advice simulations and the plots), a what-if run of each
compensator and a closed-loop simulation of each valve model, compiling every
kernel they reach and writing it to the cache. A second child runs the same
work and counts the kernels numba still had to compile (its dispatchers'
``stats.cache_misses``): anything but 0 fails the build, since a fresh
container would then compile at its first analysis.
"""

from __future__ import annotations

import subprocess
import sys

WORK = r'''
import pathlib, sys
import numba
from numba.core.dispatcher import Dispatcher

import app
from app.ingest import read_loops
from app.jobs import analyse_loop
from engine.advise import LoopModel, whatif
from engine.compensators import compensator_from_name
from engine.simulate import PI, fopdt, simulate_loop
from engine.valves import model_from_name

examples = sorted((pathlib.Path(app.__file__).parent / "examples").glob("*.csv"))
models = []
for path in examples:
    for lp in read_loops(str(path)).loops:
        out = analyse_loop(lp)
        if out["error"]:
            raise SystemExit(f"{path.name}: {out['error']}")
        lm = (out["report"].get("compensation") or {}).get("loop_model")
        if lm:
            models.append(LoopModel.from_dict(lm))
for m in models[:1]:
    for name in ("backlash_inverse", "knocker", "adaptive_inverse"):
        whatif(m, compensator_from_name(name, ts=m.ts, S=m.S), n=2000)
for name in ("stenman", "choudhury", "kano", "tlbt", "karnopp"):
    simulate_loop(fopdt(1.0, 20.0, 5.0), PI(1.0, 20.0), model_from_name(name, 4.0, 2.0), 2000, noise_var=0.01, rng=0)

misses = 0
for name, mod in list(sys.modules.items()):
    if not name.startswith("engine"):
        continue
    for obj in list(vars(mod).values()):
        if isinstance(obj, Dispatcher):
            misses += sum(obj.stats.cache_misses.values())
print(misses)
'''


def run() -> int:
    out = subprocess.run([sys.executable, "-c", WORK], capture_output=True, text=True)
    if out.returncode != 0:
        sys.exit(f"warm_numba: the warm-up failed:\n{out.stdout[-3000:]}{out.stderr[-3000:]}")
    return int(out.stdout.split()[-1])


if __name__ == "__main__":
    first = run()
    again = run()
    print(f"warm_numba: {first} kernels compiled into the cache; a second process compiled {again}")
    if again:
        sys.exit("warm_numba: the numba cache is not reused across processes (see NUMBA_DEBUG_CACHE=1)")

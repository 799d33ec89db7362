"""``loopscope analyze`` as a user meets it (issue 19): whole processes, timed from outside.

1. One small file (app/examples/SIM_STICKY_FC101.csv): a cold run (an empty numba
   cache in a fresh ``NUMBA_CACHE_DIR``: every kernel compiles) and warm runs
   (the cache that run left), wall time of the whole command via subprocess,
   best / median / max of ``--repeats`` like hyperfine. Target: warm < 1 s. Then
   the CPU split of one such process: start, imports, read, kernel loads, analysis.
2. ``--files`` files of ``--n`` samples in one command (warm cache, all cores):
   seconds per loop, beside the numpy floor (bench/numpy_floor.py) on the same
   files in the same run. Target: <= 0.25 s per loop and <= 10x the floor.

Run: ``.venv/bin/python bench/bench_cli.py [--repeats 5] [--files 24] [--n 20000]``.
The load average is printed with the figures (the machine is shared).
"""

from __future__ import annotations

import argparse
import os
import pathlib
import resource
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.numpy_floor import floor_seconds  # noqa: E402

LOOPSCOPE = str(pathlib.Path(sys.executable).parent / "loopscope")
SMALL = ROOT / "app" / "examples" / "SIM_STICKY_FC101.csv"


def load() -> str:
    return "load average " + " ".join(f"{x:.2f}" for x in os.getloadavg())


CPU: list[float] = []  # CPU seconds (user + sys) of each command and its children, beside its wall time


def wall(cmd: list[str], env: dict[str, str]) -> float:
    """Wall seconds of ``cmd``; its CPU seconds go to ``CPU`` (less sensitive to a loaded machine)."""
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    r = subprocess.run(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, cwd=ROOT)
    dt = time.perf_counter() - t
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    CPU.append(r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime)
    if r.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} exited {r.returncode}:\n{r.stderr.decode()[-2000:]}")
    return dt


#: One process's CPU split of the small file's analysis (seconds, user + sys of this process).
SPLIT = r"""
import sys, time
c = time.process_time
t0 = c()  # the interpreter and site (the editable install's finder)
from app.analyze_cmd import analyse_loop  # what the command imports first: the reader, scipy's light import
from app.ingest import read_loops
t1 = c()
import app.report, engine.diagnose  # the engine, numba, scipy.fft
t2 = c()
import scipy.interpolate, scipy.optimize, scipy.signal, scipy.stats  # what the analysis imports on its first call
t3 = c()
lp = read_loops(sys.argv[1]).loops[0]
t4 = c()
analyse_loop(lp)  # kernels loaded from the numba cache, then the analysis
t5 = c()
analyse_loop(lp)  # the analysis alone
t6 = c()
print(t0, t1 - t0, t2 - t1, t3 - t2, t4 - t3, (t5 - t4) - (t6 - t5), t6 - t5)
"""
SPLIT_NAMES = ("interpreter start", "app + scipy._lib imports", "engine + numba imports",
               "scipy.signal/stats/optimize/interpolate", "read", "kernel loads (first call - second)", "analysis")


def split(env: dict[str, str], repeats: int) -> str:
    """The best CPU seconds of each part of one small file's command, over ``repeats`` processes."""
    best: list[float] | None = None
    for _ in range(repeats):
        out = subprocess.run([sys.executable, "-c", SPLIT, str(SMALL)], env=env, capture_output=True, text=True,
                             cwd=ROOT, check=True).stdout.split()
        xs = [float(x) for x in out]
        best = xs if best is None else [min(a, b) for a, b in zip(best, xs, strict=True)]
    assert best is not None
    return ", ".join(f"{name} {x:.2f}" for name, x in zip(SPLIT_NAMES, best, strict=True)) + f" (sum {sum(best):.2f})"


def stats(xs: list[float]) -> str:
    cpu = CPU[-len(xs):]
    return (f"best {min(xs):.2f} s, median {statistics.median(xs):.2f} s, max {max(xs):.2f} s ({len(xs)} runs); "
            f"CPU best {min(cpu):.2f} s")


def write_files(folder: pathlib.Path, k: int, n: int) -> list[pathlib.Path]:
    """k wide CSVs of n samples: sticky, healthy and disturbed loops in turn (engine.simulate)."""
    import numpy as np

    from engine.simulate import PI, Sinusoid, fopdt, simulate_loop, thesis_process
    from engine.valves import Choudhury, Kano, Linear

    out = []
    for i in range(k):
        kind = i % 3
        if kind == 0:
            s = simulate_loop(thesis_process(), PI(0.15, 1.0), Choudhury(4.0 + i % 5, 2.0), n, noise_var=0.05, rng=i)
        elif kind == 1:
            s = simulate_loop(fopdt(1.0, 20.0, 5.0), PI(1.0, 20.0), Linear(), n, noise_var=0.1, rng=i)
        else:
            s = simulate_loop(fopdt(1.0, 20.0, 5.0), PI(1.0, 20.0), Kano(3.0, 1.0), n, noise_var=0.01,
                              disturbances=(Sinusoid(2.0, 200.0),), rng=i)
        lp = s.to_loop(name=f"L{i:03d}")
        p = folder / f"L{i:03d}.csv"
        np.savetxt(p, np.column_stack([lp.t, lp.sp, lp.pv, lp.op, lp.mv]), delimiter=",",
                   header="t,sp,pv,op,mv", comments="", fmt="%.6g")
        out.append(p)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--files", type=int, default=24)
    ap.add_argument("--n", type=int, default=20000)
    ap.add_argument("--no-cold", action="store_true", help="skip the cold run: use the numba cache in place")
    ap.add_argument("--no-bytecode", action="store_true",
                    help="leave engine/ and app/ without compiled bytecode (sources compiled at every start)")
    args = ap.parse_args()
    if not args.no_bytecode:
        # as pip install and the Docker image do; where PYTHONDONTWRITEBYTECODE is set (this
        # machine), no command ever writes it, and each would compile ~25 sources at its start
        subprocess.run([sys.executable, "-m", "compileall", "-q", "engine", "app"], cwd=ROOT, check=True)
    print(f"bytecode of engine/ and app/: {'not compiled' if args.no_bytecode else 'compiled (compileall)'}; "
          f"PYTHONDONTWRITEBYTECODE={os.environ.get('PYTHONDONTWRITEBYTECODE', '')!r}")
    with tempfile.TemporaryDirectory(prefix="bench_cli_") as tmp:
        tmpd = pathlib.Path(tmp)
        env = {**os.environ} if args.no_cold else {**os.environ, "NUMBA_CACHE_DIR": str(tmpd / "numba")}
        print(f"loopscope analyze {SMALL.name} (whole command, wall) [{load()}]")
        cold = wall([LOOPSCOPE, "analyze", str(SMALL), "--json"], env)
        print(f"  {'first run' if args.no_cold else 'cold (empty numba cache)'}: {cold:.2f} s, CPU {CPU[-1]:.2f} s")
        warm = [wall([LOOPSCOPE, "analyze", str(SMALL), "--json"], env) for _ in range(args.repeats)]
        print(f"  warm: {stats(warm)}  (target < 1 s)")
        imp = [wall([sys.executable, "-c", "import engine.diagnose"], env) for _ in range(3)]
        print(f"  python -c 'import engine.diagnose': {stats(imp)}")
        print(f"  CPU split, best of {args.repeats} processes (s): {split(env, args.repeats)}")
        if args.files <= 0:
            return
        files = write_files(tmpd, args.files, args.n)
        runs, floors, floor_cpu = [], [], []
        for _ in range(2):  # command and floor in turn, twice: the best of each
            runs.append(wall([LOOPSCOPE, "analyze", *map(str, files), "--json"], env))
            c0 = time.process_time()
            floors.append(floor_seconds(files))
            floor_cpu.append(time.process_time() - c0)
        best, fl, cpu, fl_cpu = min(runs), min(floors), min(CPU[-2:]), min(floor_cpu)
        k = args.files
        print(f"loopscope analyze {k} files x {args.n} samples, {os.cpu_count()} cores [{load()}]")
        print(f"  wall {best:.2f} s = {best / k:.3f} s per loop (target <= 0.25); numpy floor {fl / k * 1000:.1f} ms "
              f"per loop; {best / fl:.1f}x the floor (target <= 10)")
        # the pool's workers are the command's children: their CPU is in its rusage
        print(f"  CPU {cpu:.2f} s = {cpu / k:.3f} s per loop, all processes; floor CPU {fl_cpu / k * 1000:.1f} ms "
              f"per loop; {cpu / fl_cpu:.1f}x the floor's CPU")


if __name__ == "__main__":
    main()

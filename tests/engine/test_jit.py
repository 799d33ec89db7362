"""engine._jit: cached kernels load without numba's compile set-up, and still compile on a miss."""

from __future__ import annotations

import os
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[2]

KERNEL = '''
import numba
import numpy as np

from engine import _jit  # noqa: F401


@numba.njit(cache=True)
def running_max(x):
    out = np.empty_like(x)  # an allocation: needs numba's runtime (NRT)
    m = -np.inf
    for i in range(x.size):
        m = max(m, x[i])
        out[i] = m
    return out


@numba.njit(cache=True)
def total(x):
    return x.sum()
'''

RUN = '''
import sys
import numpy as np
sys.path.insert(0, sys.argv[1])
import kern
x = np.random.default_rng(int(sys.argv[2])).standard_normal(1000)
ok = bool(np.array_equal(kern.running_max(x), np.maximum.accumulate(x)))
if sys.argv[3] == "compile-after":
    ok = ok and bool(np.isclose(kern.total(x), x.sum()))  # a miss after a light load still compiles
registries = "numba.np.arraymath" in sys.modules  # what numba's refresh imports and installs
print(ok, registries, kern.running_max.stats.cache_hits.__len__(), kern.total.stats.cache_misses.__len__())
'''


def _run(tmp: pathlib.Path, seed: int, mode: str) -> list[str]:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp / "cache")}
    out = subprocess.run([sys.executable, "-c", RUN, str(tmp), str(seed), mode], capture_output=True, text=True,
                         env=env, cwd=ROOT, check=True)
    return out.stdout.split()


def test_cached_kernel_loads_light_and_a_miss_still_compiles(tmp_path):
    (tmp_path / "kern.py").write_text(KERNEL)
    ok, registries, _, _ = _run(tmp_path, 0, "load")  # cold: compiles running_max, writes the cache
    assert ok == "True" and registries == "True"
    ok, registries, hits, _ = _run(tmp_path, 1, "load")  # warm: loads it, installs no registry
    assert (ok, registries, hits) == ("True", "False", "1")
    ok, registries, hits, misses = _run(tmp_path, 2, "compile-after")  # warm load, then a cold kernel
    assert (ok, registries, hits, misses) == ("True", "True", "1", "1")

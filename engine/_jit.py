"""The numba cache of the engine's kernels: its keys, and its loads at a process's start.

numba stamps a cache entry with the modification time and size of the
kernel's own source file only, so an edit to engine/valves.py or
engine/compensators.py would leave a stale closed loop (or valve-path kernel)
in ``__pycache__``. :func:`cache_depends_on` adds those files' stamps.

Loading the cached kernels was most of a short command's analysis (issue 19):
:func:`_light_cache_loads` (run at import) leaves out of each load the set-up
only a compilation needs. Every kernel module imports this one, so that it runs
before any kernel is called.

This is the lowest compiled layer: it imports no other engine module, so any
kernel module may use it.
"""

from __future__ import annotations

import ctypes
import os
from collections.abc import Callable
from types import ModuleType
from typing import Any

from llvmlite.binding import ffi as _ffi
from numba.core import caching as _caching
from numba.core.dispatcher import Dispatcher
from numba.core.runtime import nrt as _nrt

__all__ = ["cache_depends_on"]


def _light_cache_loads() -> None:
    """Load cached kernels without the set-up that only compiling needs.

    numba's ``Cache.load_overload`` first refreshes the target context: it imports
    and installs every typing and lowering registry (about a fifth of a second at
    the first kernel of a process), which only a compilation uses; a cache hit needs
    the runtime (NRT) it starts. A miss still compiles as before, since numba's
    compiler refreshes both contexts itself. And each call into LLVM (thousands per
    load, to list a loaded library's symbols) fires numba's "numba:llvm_lock" event,
    which only feeds the ``llvm_lock`` timer of a compilation's metadata: those two
    callbacks are removed. Kernels and their results are unchanged; numba internals
    are checked with ``hasattr`` so that a numba which moved them keeps its own path.
    """
    cache = _caching.Cache
    if all(hasattr(cache, a) for a in ("load_overload", "_load_overload", "_guard_against_spurious_io_errors")) \
            and hasattr(_nrt, "rtsys"):

        def load_overload(self: _caching.Cache, sig: Any, target_context: Any) -> Any:
            _nrt.rtsys.initialize(target_context)  # idempotent: what a loaded kernel needs of the refresh
            with self._guard_against_spurious_io_errors():
                return self._load_overload(sig, target_context)
            return None  # pragma: no cover - the guard swallowed an error (Windows)

        setattr(cache, "load_overload", load_overload)  # noqa: B010 - mypy refuses assigning a method
    lock = getattr(getattr(_ffi, "lib", None), "_lock", None)
    for acq, rel in list(getattr(lock, "_cblist", ())):
        if getattr(acq, "__module__", None) == "numba.core.base":  # numba's timing events, nobody else's
            _ffi.unregister_lock_callback(acq, rel)


_light_cache_loads()


#: Allocations from this size on are mapped on their own (glibc's M_MMAP_THRESHOLD).
LARGE_ALLOCATION = 4 << 20
#: Free memory kept at the heap's top before it is returned (glibc's M_TRIM_THRESHOLD).
HEAP_TOP_KEPT = 32 << 20


def _return_large_frees() -> None:
    """Give a freed long array's memory back to the system at once (glibc only).

    glibc's malloc maps a large block on its own, but after the first such block
    is freed it raises that threshold (up to 32 MB) to the freed size, so every
    later array of a long record (20 MB for a month at 1 s, numpy's and the
    kernels' alike) comes from the heap, whose freed middle stays resident: a
    month's analysis held 600 MB more than it used (issue 19.5). A fixed threshold
    keeps such arrays mapped; arrays of a day's record (0.7 MB) and shorter are
    not affected. A threshold set in the environment (``MALLOC_MMAP_THRESHOLD_``)
    is left alone, and so is any other C library. Numbers are unchanged.

    Fixing the threshold also fixes glibc's trim threshold at its 128 KB default
    (it no longer follows the mmap threshold), and then a day record's arrays are
    handed back and faulted in again on every call: the worker's engine CPU per
    loop-day rose by a quarter to a half (bench_fleet --in-process, issue 19; the
    same cost as distributed's MALLOC_TRIM_THRESHOLD_=65536). So the heap keeps up
    to 32 MB at its top, the most glibc's own dynamic rule would keep.
    """
    if os.environ.get("MALLOC_MMAP_THRESHOLD_") is not None:
        return
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):  # pragma: no cover - not glibc (macOS, Windows)
        return
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt(-3, LARGE_ALLOCATION)  # M_MMAP_THRESHOLD (malloc.h)
    mallopt(-1, HEAP_TOP_KEPT)  # M_TRIM_THRESHOLD


_return_large_frees()


def cache_depends_on(dispatcher: Dispatcher[Callable[..., Any]], *modules: ModuleType) -> None:
    """Key the cached ``dispatcher`` also on the source files of ``modules``.

    Parameters
    ----------
    dispatcher : numba Dispatcher
        A ``@numba.njit(cache=True)`` kernel.
    *modules : module
        The modules whose njit functions the kernel inlines.

    Notes
    -----
    The stamp lives in numba internals (``_cache._cache_file._source_stamp``);
    they are read with ``getattr`` so that a numba which moved them keeps the
    kernel's own stamp (a stale cache after an edit, never an error).
    """
    cache_file = getattr(getattr(dispatcher, "_cache", None), "_cache_file", None)
    stamp = getattr(cache_file, "_source_stamp", None)
    if cache_file is None or stamp is None:  # pragma: no cover - numba internals moved
        return
    stamps: list[object] = [stamp]
    for m in modules:
        path = getattr(m, "__file__", None)
        if path is None:  # pragma: no cover - a module without a file has no stamp
            return
        try:
            st = os.stat(path)
        except OSError:  # pragma: no cover - the source went away under us
            return
        stamps.append((st.st_mtime, st.st_size))
    cache_file._source_stamp = tuple(stamps)

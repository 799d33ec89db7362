"""The numba cache of kernels that inline njit functions of other files.

numba stamps a cache entry with the modification time and size of the
kernel's own source file only, so an edit to engine/valves.py or
engine/compensators.py would leave a stale closed loop (or valve-path kernel)
in ``__pycache__``. :func:`cache_depends_on` adds those files' stamps.

This is the lowest compiled layer: it imports no other engine module, so any
kernel module may use it.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from types import ModuleType
from typing import Any

from numba.core.dispatcher import Dispatcher

__all__ = ["cache_depends_on"]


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

"""The server's own worker processes run the engine as one process does (issue 19.3).

distributed's nanny sets ``MALLOC_TRIM_THRESHOLD_=65536`` in every worker it spawns, which
turns off glibc's adaptive mmap threshold: each day-long array is then mapped and faulted in
afresh, and the same analyses cost the workers about 1.5 times the CPU (bench/bench_fleet.py).
The server's own cluster (``app.jobs.OWN_CLUSTER_CONFIG``) spawns them without it, and keeps
the single-threaded BLAS.
"""

from __future__ import annotations

import os

import dask


def _env() -> dict[str, str | None]:
    return {k: os.environ.get(k) for k in ("MALLOC_TRIM_THRESHOLD_", "OPENBLAS_NUM_THREADS")}


def test_own_worker_processes_start_without_the_malloc_trim_threshold(monkeypatch):
    from distributed import Client, LocalCluster

    from app.jobs import OWN_CLUSTER_CONFIG

    monkeypatch.delenv("MALLOC_TRIM_THRESHOLD_", raising=False)
    with dask.config.set(OWN_CLUSTER_CONFIG):
        cluster = LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                               dashboard_address="127.0.0.1:0")
    try:
        with Client(cluster, set_as_default=False) as client:
            got = client.submit(_env, pure=False).result(timeout=60)
    finally:
        cluster.close()
    assert got == {"MALLOC_TRIM_THRESHOLD_": None, "OPENBLAS_NUM_THREADS": "1"}

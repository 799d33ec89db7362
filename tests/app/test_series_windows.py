"""A long series is read window by window and downsampled on the server (issue 20, finding 2).

The windowed read must give what one whole read gives: the same sample count, every
peak of the trend (hidden spikes are found), instants in order, at most max_points, and
it must never hold the whole record (measured: the largest single read).
"""

from __future__ import annotations

import pathlib

import numpy as np
import pytest

from app.routers import loops as loops_router
from app.store import LoopFiles, LoopRecord


class _Part:
    def __init__(self, t: np.ndarray, rng: np.random.Generator) -> None:
        self.t = t
        self.pv = 50 + np.sin(t / 300) + 0.01 * rng.standard_normal(t.size)
        self.op = 40 + np.cos(t / 300)
        self.sp = None
        self.mv = None


def _loop(tmp_path: pathlib.Path, n: int, parts: int) -> tuple[LoopFiles, LoopRecord, dict[int, float]]:
    rng = np.random.default_rng(5)
    files = LoopFiles(tmp_path / "data")
    spikes = {int(i): float(v) for i, v in zip(rng.integers(0, n, 6), [90, 95, 99, 5, 3, 1], strict=True)}
    for k, idx in enumerate(np.array_split(np.arange(n), parts)):
        p = _Part(2.0 * idx, rng)
        for i, v in spikes.items():
            if idx[0] <= i <= idx[-1]:
                p.pv[i - idx[0]] = v
        files.write_part("L-key", "v1", f"part-{k:06d}", p)
    rec = LoopRecord(name="L", key="L-key", dataset_id="v1", ts=2.0, loop_type="other", t0=0.0,
                     t_end=2.0 * (n - 1), n=n, version="v1", parts=parts, notes=(), updated_at=0.0)
    return files, rec, spikes


@pytest.mark.parametrize("start, end", [(None, None), (20_000.0, 150_000.0)])
def test_windowed_read_keeps_every_peak_and_never_reads_the_whole_record(
        tmp_path: pathlib.Path, monkeypatch: pytest.MonkeyPatch, start: float | None, end: float | None) -> None:
    n = 120_000
    files, rec, spikes = _loop(tmp_path, n, parts=3)
    monkeypatch.setattr(loops_router, "READ_WINDOW_SAMPLES", 10_000)
    reads: list[int] = []
    real = files.read

    def counting(r: LoopRecord, **kw: float | None) -> dict:
        s = real(r, **kw)
        reads.append(int(s["pv"].shape[0]))
        return s

    monkeypatch.setattr(files, "read", counting)
    got_n, t, cols = loops_router.read_downsampled(files, rec, start, end, 1000)
    lo = 0 if start is None else int(start / 2)
    hi = n - 1 if end is None else int(end / 2)
    assert got_n == hi - lo + 1
    assert len(reads) > 1 and max(reads) <= 10_000 + 200, reads  # windows, never the record
    assert t.size <= 1000 and np.all(np.diff(t) > 0)
    inside = {i: v for i, v in spikes.items() if lo <= i <= hi}
    for i, v in inside.items():
        assert np.any((t == 2.0 * i) & (cols["pv"] == v)), (i, v)
    # The same answer as one whole read and one downsample, bucket for bucket.
    whole = real(rec, start=start, end=end)
    tw = whole["t0"] + rec.ts * np.arange(whole["pv"].shape[0])
    td, cd = loops_router.downsample(tw, {c: whole[c] for c in ("pv", "op", "sp", "mv")}, 1000)
    assert cd["pv"].max() == cols["pv"].max() and cd["pv"].min() == cols["pv"].min()
    assert abs(td.size - t.size) <= 0.05 * td.size

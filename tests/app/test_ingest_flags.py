"""The ingest's flags (engine.types.IngestFlags) stored with the loop, not read back from its notes.

A record with irregular time stamps is read, stored and read back: the loop the
analysis gets carries the flag the reader set. A loop whose notes say the
sentence but whose reader set no flag stays unflagged (the store parses no
English). Migration 0005 fills the column once from the notes of loops stored
before it, on SQLite and PostgreSQL.
"""

from __future__ import annotations

import json
import pathlib

import numpy as np
import sqlalchemy as sa

from app.jobs import parse_file
from app.store import LoopFiles, Store, loops
from engine.types import IngestFlags


def _csv(path: pathlib.Path, t: np.ndarray) -> pathlib.Path:
    x = 10 * np.sin(2 * np.pi * t / 200)
    np.savetxt(path, np.column_stack([t, x, x + 50]), delimiter=",", header="t,pv,op", comments="")
    return path


def test_the_flag_the_reader_set_is_what_the_stored_loop_carries(tmp_path: pathlib.Path, db_url: str) -> None:
    rng = np.random.default_rng(3)
    data = tmp_path / "data"
    irregular = _csv(tmp_path / "IRR.csv", np.cumsum(rng.uniform(0.5, 1.5, 1500)))
    regular = _csv(tmp_path / "REG.csv", np.arange(1500.0))
    rows = []
    for f in (irregular, regular):
        out = parse_file(str(f), str(data), "v1", "part-0", name=None, mapping=None, ts=None, loop_type=None)
        rows += out["loops"]
    by_name = {r["name"]: r for r in rows}
    assert by_name["IRR"]["ingest"].resampled_from_irregular
    assert not by_name["REG"]["ingest"].resampled_from_irregular
    # the regular loop's notes say what an interpolated record's would: no flag follows from words
    by_name["REG"]["notes"] = ["irregular sampling (steps from 0.5 to 1.5 s): resampled to a uniform grid"]
    store = Store(db_url)
    store.migrate()
    try:
        store.accept_dataset("v1", [], rows)
        files = LoopFiles(data)
        irr, reg = store.get_loop("IRR"), store.get_loop("REG")
        assert irr is not None and reg is not None
        assert irr.ingest == IngestFlags(resampled_from_irregular=True)
        assert files.loop(irr).ingest.resampled_from_irregular
        assert reg.ingest == IngestFlags()
        assert not files.loop(reg).ingest.resampled_from_irregular
    finally:
        store.dispose()


def test_migration_0005_fills_the_flags_from_the_notes_of_loops_stored_before_it(db_url: str) -> None:
    store = Store(db_url)
    store.migrate("0004")
    notes = {
        "A": ["irregular sampling (steps from 0.5 to 1.5 s): resampled to a uniform grid of 1 s by linear "
              "interpolation"],
        "B": ["time stamps (steps from 0.9 to 1.1 s) resampled to the requested grid of 1 s by linear "
              "interpolation"],
        "C": ["3 time stamps are missing (longest step 4 s); steps longer than 10 samples are left as gaps"],
        "D": [],
    }
    old = sa.table("loops", *(sa.column(c.name) for c in loops.columns if c.name != "ingest"))
    try:
        with store.engine.begin() as conn:
            for name, said in notes.items():
                conn.execute(old.insert().values(
                    name=name, key=f"{name}-key", dataset_id=None, ts=1.0, loop_type="other", t0=0.0,
                    t_end=99.0, n=100, version="v0", parts=1, notes=json.dumps(said), updated_at=0.0))
        store.migrate()
        recs = {name: store.get_loop(name) for name in notes}
        got = {name: rec.ingest.resampled_from_irregular for name, rec in recs.items() if rec is not None}
        assert got == {"A": True, "B": True, "C": False, "D": False}
    finally:
        store.dispose()

"""Readers of app.ingest: every input variant of CONTRACT section 2, on generated files."""

from __future__ import annotations

import io
import json
import pathlib

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from app import ingest
from app.ingest import IngestError, append_rows, read_loops, read_pi_webapi, read_rows

ISDB = pathlib.Path(__file__).resolve().parents[2] / ".." / "shared" / "realdata" / "isdb"


def _loop_signals(n: int = 400, seed: int = 0):
    rng = np.random.default_rng(seed)
    k = np.arange(n)
    op = 50 + 10 * np.sin(2 * np.pi * k / 50) + rng.normal(0, 0.5, n)
    pv = 30 + 5 * np.sin(2 * np.pi * (k - 4) / 50) + rng.normal(0, 0.5, n)
    sp = np.full(n, 30.0)
    return sp, pv, op


def _write(path: pathlib.Path, header: list[str], cols: list, sep: str = ",") -> pathlib.Path:
    lines = [sep.join(header)]
    for row in zip(*cols, strict=True):
        lines.append(sep.join(x if isinstance(x, str) else repr(float(x)) for x in row))
    path.write_text("\n".join(lines) + "\n")
    return path


# ---------------------------------------------------------------------------- wide, time formats


def test_wide_seconds_case_insensitive_and_pos(tmp_path):
    sp, pv, op = _loop_signals()
    t = 2.0 * np.arange(pv.size)
    f = _write(tmp_path / "FIC1.csv", ["T", "SP", "Pv", "oP", "POS"], [t, sp, pv, op, op - 1])
    res = read_loops(f)
    (lp,) = res.loops
    assert lp.name == "FIC1" and lp.ts == 2.0 and lp.n == pv.size
    np.testing.assert_allclose(lp.pv, pv)
    np.testing.assert_allclose(lp.op, op)
    np.testing.assert_allclose(lp.mv, op - 1)
    np.testing.assert_allclose(lp.sp, sp)
    assert res.errors == []


def test_sp_missing_or_empty_gives_none_with_note(tmp_path):
    sp, pv, op = _loop_signals()
    t = np.arange(pv.size)
    missing = read_loops(_write(tmp_path / "a.csv", ["t", "pv", "op"], [t, pv, op])).loops[0]
    assert missing.sp is None
    empty = read_loops(_write(tmp_path / "b.csv", ["t", "sp", "pv", "op"], [t, [""] * pv.size, pv, op])).loops[0]
    assert empty.sp is None
    assert any("sp is empty" in n for n in empty.notes)


@pytest.mark.parametrize("kind", ["iso", "iso_offset", "pi", "excel", "epoch_ms"])
def test_time_stamp_formats(tmp_path, kind):
    sp, pv, op = _loop_signals(300)
    base = np.datetime64("2026-05-04T03:02:01", "ms")
    step_ms = 2500
    stamps = [base + np.timedelta64(step_ms * i, "ms") for i in range(pv.size)]
    if kind == "iso":
        col = [str(s) + "Z" for s in stamps]
    elif kind == "iso_offset":  # local time +02:00 is two hours earlier in UTC
        col = [str(s + np.timedelta64(2, "h")) + "+02:00" for s in stamps]
    elif kind == "pi":
        months = "Jan Feb Mar Apr May Jun Jul Aug Sep Oct Nov Dec".split()
        col = []
        for s in stamps:
            y, m, d = str(s)[:10].split("-")
            col.append(f"{d}-{months[int(m) - 1]}-{y} {str(s)[11:23]}")
    elif kind == "excel":
        days = (stamps[0] - np.datetime64("1899-12-30T00:00:00", "ms")) / np.timedelta64(1, "D")
        col = [f"{days + i * step_ms / 86_400_000:.10f}" for i in range(pv.size)]
    else:
        col = [str(int((s - np.datetime64(0, "ms")) / np.timedelta64(1, "ms"))) for s in stamps]
    f = _write(tmp_path / "x.csv", ["timestamp", "sp", "pv", "op"], [col, sp, pv, op])
    lp = read_loops(f).loops[0]
    assert lp.ts == pytest.approx(2.5, rel=1e-6)
    assert lp.n == pv.size
    expected_t0 = (stamps[0] - np.datetime64(0, "ms")) / np.timedelta64(1, "s")
    assert lp.t0 == pytest.approx(expected_t0, abs=0.01)
    np.testing.assert_allclose(lp.pv, pv)


def test_ts_overrides_time_column_and_missing_time_column(tmp_path):
    sp, pv, op = _loop_signals()
    f = _write(tmp_path / "a.csv", ["t", "pv", "op"], [np.arange(pv.size), pv, op])
    lp = read_loops(f, ts=0.5).loops[0]
    assert lp.ts == 0.5 and lp.n == pv.size
    g = _write(tmp_path / "b.csv", ["pv", "op"], [pv, op])
    lp = read_loops(g).loops[0]
    assert lp.ts == 1.0 and any("--ts" in n for n in lp.notes)
    assert read_loops(g, ts=3.0).loops[0].ts == 3.0


def test_loop_type_and_name(tmp_path):
    sp, pv, op = _loop_signals()
    f = _write(tmp_path / "a.csv", ["t", "pv", "op"], [np.arange(pv.size), pv, op])
    lp = read_loops(f, name="LIC9", loop_type="level").loops[0]
    assert lp.name == "LIC9" and lp.loop_type == "level"
    with pytest.raises(IngestError, match="loop_type"):
        read_loops(f, loop_type="nuclear")
    with pytest.raises(IngestError, match="ts"):
        read_loops(f, ts=-1)


@pytest.mark.parametrize("tag,expected", [("LIC101", "level"), ("10-LC-7", "level"), ("FIC_2001", "flow"),
                                          ("5FC_TP_2004", "flow"), ("PDIC-3", "pressure"), ("TRC12", "temperature"),
                                          ("QC100", "other"), ("CHEM11", "other"), ("FCV101", "other")])
def test_loop_type_read_from_an_isa_tag(tmp_path, tag, expected):
    sp, pv, op = _loop_signals()
    f = _write(tmp_path / f"{tag}.csv", ["t", "pv", "op"], [np.arange(pv.size), pv, op])
    lp = read_loops(f).loops[0]
    assert lp.name == tag and lp.loop_type == expected
    said = [n for n in lp.notes if "read from the tag" in n]
    assert bool(said) == (expected != "other"), lp.notes
    # what the caller says wins, without the note
    lp = read_loops(f, loop_type="other").loops[0]
    assert lp.loop_type == "other" and not any("read from the tag" in n for n in lp.notes)


def test_loop_types_of_a_multi_loop_wide_file_come_from_their_tags(tmp_path):
    sp, pv, op = _loop_signals()
    _, pv2, op2 = _loop_signals(seed=1)
    f = _write(tmp_path / "unit.csv", ["t", "LIC1.PV", "LIC1.OP", "TIC2.PV", "TIC2.OP"],
               [np.arange(pv.size), pv, op, pv2, op2])
    assert [(lp.name, lp.loop_type) for lp in read_loops(f).loops] == [("LIC1", "level"), ("TIC2", "temperature")]


# ---------------------------------------------------------------------------- several loops, mapping


def test_several_loops_in_one_wide_file_one_bad(tmp_path):
    sp, pv, op = _loop_signals()
    _, pv2, op2 = _loop_signals(seed=1)
    t = np.arange(pv.size)
    f = _write(tmp_path / "unit.csv", ["t", "FIC1.SP", "FIC1.PV", "FIC1.OP", "FIC1.POS", "TIC2.PV", "TIC2.OP",
                                       "LIC3.PV"], [t, sp, pv, op, op + 1, pv2, op2, pv2])
    res = read_loops(f)
    assert [lp.name for lp in res.loops] == ["FIC1", "TIC2"]
    fic, tic = res.loops
    np.testing.assert_allclose(fic.mv, op + 1)
    np.testing.assert_allclose(tic.pv, pv2)
    assert tic.sp is None and tic.mv is None
    (err,) = res.errors
    assert err.loop == "LIC3" and err.file == "unit.csv"
    assert "LIC3.OP" in err.message and "--map" in err.message


def test_mapping_overrides_defaults(tmp_path):
    sp, pv, op = _loop_signals()
    t = np.arange(pv.size)
    # Yokogawa style: MV is the controller output, and a separate valve position
    f = _write(tmp_path / "y.csv", ["t", "FIC1.SV", "FIC1.PV", "FIC1.MV", "ZI1"], [t, sp, pv, op, op - 2])
    res = read_loops(f, mapping='{"op": "FIC1.MV", "sp": "fic1.sv", "mv": "ZI1"}')
    (lp,) = res.loops
    assert lp.name == "FIC1"
    np.testing.assert_allclose(lp.op, op)
    np.testing.assert_allclose(lp.sp, sp)
    np.testing.assert_allclose(lp.mv, op - 2)
    np.testing.assert_allclose(lp.pv, pv)  # filled from FIC1.PV by default
    # without the mapping MV is read as the position and OP is missing: the message says how to map
    with pytest.raises(IngestError, match=r'--map .*"op": "FIC1.MV"'):
        read_loops(f)


def test_mapping_errors(tmp_path):
    sp, pv, op = _loop_signals()
    f = _write(tmp_path / "a.csv", ["t", "pv", "op"], [np.arange(pv.size), pv, op])
    with pytest.raises(IngestError, match="not valid JSON"):
        read_loops(f, mapping="{op: x")
    with pytest.raises(IngestError, match="unknown role 'flow'"):
        read_loops(f, mapping={"flow": "pv"})
    with pytest.raises(IngestError, match=r"column 'nope'.*columns are \['t', 'pv', 'op'\]"):
        read_loops(f, mapping={"op": "nope"})


def test_no_usable_columns_message_names_file_and_fix(tmp_path):
    f = _write(tmp_path / "x.csv", ["time", "a", "b"], [np.arange(100), np.ones(100), np.ones(100)])
    with pytest.raises(IngestError) as exc:
        read_loops(f)
    msg = str(exc.value)
    assert "'x.csv'" in msg and "op/OP" in msg and "['time', 'a', 'b']" in msg and "--map" in msg


# ---------------------------------------------------------------------------- values


def test_states_blanks_inf_become_nan_with_note(tmp_path):
    sp, pv, op = _loop_signals()
    pvs = [repr(float(v)) for v in pv]
    for i, s in ((5, "I/O Timeout"), (6, "Bad"), (7, ""), (8, "Shutdown"), (9, "inf")):
        pvs[i] = s
    f = _write(tmp_path / "a.csv", ["t", "pv", "op"], [np.arange(pv.size), pvs, op])
    lp = read_loops(f).loops[0]
    assert np.isnan(lp.pv[5:10]).all()
    assert np.isfinite(lp.pv[10:]).all() and np.isfinite(lp.pv[:5]).all()
    text = " ".join(lp.notes)
    assert "'I/O Timeout'" in text and "3 values are not numbers" in text and "infinite" in text


def test_duplicates_and_unsorted(tmp_path):
    sp, pv, op = _loop_signals()
    t = np.arange(pv.size, dtype=float)
    order = np.random.default_rng(5).permutation(pv.size)
    t2 = np.concatenate([t[order], [10.0]])
    pv2 = np.concatenate([pv[order], [pv[10] + 2.0]])  # a second reading at t = 10
    op2 = np.concatenate([op[order], [op[10]]])
    f = _write(tmp_path / "a.csv", ["t", "pv", "op"], [t2, pv2, op2])
    lp = read_loops(f).loops[0]
    assert lp.n == pv.size and lp.ts == 1.0
    expected = pv.copy()
    expected[10] += 1.0  # the two readings are averaged
    np.testing.assert_allclose(lp.pv, expected)
    text = " ".join(lp.notes)
    assert "not in order" in text and "1 duplicate" in text


def test_irregular_sampling_resampled_with_note(tmp_path):
    rng = np.random.default_rng(2)
    t = np.cumsum(rng.uniform(0.5, 1.5, 2000))
    f_ = lambda x: 10 * np.sin(2 * np.pi * x / 200)  # noqa: E731 - slow sine: interpolation is exact to ~1e-3
    f = _write(tmp_path / "a.csv", ["t", "pv", "op"], [t, f_(t), f_(t) + 50])
    lp = read_loops(f).loops[0]
    assert any("irregular sampling" in n for n in lp.notes)
    # the engine reads the structured flag (stored with the loop: tests/app/test_ingest_flags.py)
    assert lp.ingest.resampled_from_irregular
    assert lp.ts == pytest.approx(1.0, rel=0.05)
    ok = np.isfinite(lp.pv)
    assert ok.mean() > 0.99
    np.testing.assert_allclose(lp.pv[ok], f_(lp.t[ok]), atol=0.02)


def test_wide_gap_in_time_left_missing(tmp_path):
    sp, pv, op = _loop_signals()
    t = np.arange(pv.size, dtype=float)
    t[200:] += 50  # 50 s without rows
    f = _write(tmp_path / "a.csv", ["t", "pv", "op"], [t, pv, op])
    lp = read_loops(f).loops[0]
    assert lp.n == pv.size + 50
    assert np.isnan(lp.pv[200:250]).all()
    np.testing.assert_allclose(lp.pv[250:], pv[200:])
    assert any("50 time stamps are missing" in n for n in lp.notes)
    assert not lp.ingest.resampled_from_irregular  # gaps left as gaps: nothing interpolated


def test_decimal_comma_with_states(tmp_path):
    sp, pv, op = _loop_signals()
    lines = ["t;pv;op"] + [f"{i};{pv[i]:.4f};{op[i]:.4f}".replace(".", ",") for i in range(pv.size)]
    lines[20] = "19;Bad;50,5"
    (tmp_path / "a.csv").write_text("\n".join(lines) + "\n")
    lp = read_loops(tmp_path / "a.csv").loops[0]
    assert np.isnan(lp.pv[19]) and lp.op[19] == 50.5
    np.testing.assert_allclose(lp.pv[:19], np.round(pv[:19], 4))
    assert any("'Bad'" in n for n in lp.notes)


@pytest.mark.parametrize("variant", ["semicolon_decimal_comma", "tab", "bom", "latin1", "pipe"])
def test_dialects(tmp_path, variant):
    sp, pv, op = _loop_signals()
    sep = {"semicolon_decimal_comma": ";", "tab": "\t", "pipe": "|"}.get(variant, ",")
    header = ["t", "pv", "op", "Temp \u00b0C"]
    lines = [sep.join(header)]
    for i in range(pv.size):
        cells = [str(i), f"{pv[i]:.6f}", f"{op[i]:.6f}", "20.5"]
        if variant == "semicolon_decimal_comma":
            cells = [c.replace(".", ",") for c in cells]
        lines.append(sep.join(cells))
    text = "\n".join(lines) + "\n"
    data = text.encode("latin-1" if variant == "latin1" else "utf-8")
    if variant == "bom":
        data = b"\xef\xbb\xbf" + data
    f = tmp_path / "a.csv"
    f.write_bytes(data)
    res = read_loops(f)
    lp = res.loops[0]
    np.testing.assert_allclose(lp.pv, np.round(pv, 6))
    word = {"semicolon_decimal_comma": "decimal commas", "tab": "tabs", "bom": "byte-order mark",
            "latin1": "Latin-1", "pipe": "'|'"}[variant]
    assert any(word in n for n in res.notes)
    assert not any(word in n for n in lp.notes)  # the file's format is no data-quality warning


def test_file_objects(tmp_path):
    sp, pv, op = _loop_signals()
    f = _write(tmp_path / "a.csv", ["t", "pv", "op"], [np.arange(pv.size), pv, op])
    data = f.read_bytes()
    lp = read_loops(io.BytesIO(data), name="mem").loops[0]
    np.testing.assert_allclose(lp.pv, pv)
    lp2 = read_loops(io.StringIO(data.decode())).loops[0]
    np.testing.assert_allclose(lp2.op, op)


# ---------------------------------------------------------------------------- long format


def _long_file(tmp_path, *, irregular=False, chunk_rows=None, monkeypatch=None, quality=True):
    rng = np.random.default_rng(3)
    n = 1500
    t = np.arange(n, dtype=float) * 2.0
    if irregular:
        t = np.sort(rng.uniform(0, 3000, n))
    pv = 20 + np.sin(2 * np.pi * t / 300)
    op = 40 + 5 * np.sin(2 * np.pi * (t - 20) / 300)
    rows = ["timestamp,tag,value" + (",quality" if quality else "")]
    base = np.datetime64("2026-01-01T00:00:00", "ms")
    recs = []
    for i in range(n):
        stamp = str(base + np.timedelta64(int(round(t[i] * 1000)), "ms")) + "Z"
        recs.append((t[i], stamp, "PIC4.PV", f"{pv[i]:.6f}", "Good"))
        recs.append((t[i], stamp, "PIC4.OP", f"{op[i]:.6f}", "Good"))
        recs.append((t[i], stamp, "OTHER.TAG", "1.0", "Good"))
    recs[9] = (*recs[9][:3], "I/O Timeout", "Bad")  # a PV state (sample 3)
    recs[31] = (*recs[31][:3], recs[31][3], "Bad")  # an OP value of bad quality (sample 10)
    order = rng.permutation(len(recs))  # historian exports are often sorted by tag, not by time
    for k in order:
        r = recs[k]
        rows.append(",".join(r[1:] if quality else r[1:4]))
    f = tmp_path / "long.csv"
    f.write_text("\n".join(rows) + "\n")
    return f, t, pv, op


@pytest.mark.parametrize("chunk", [None, 777])
def test_long_format_with_quality_and_chunks(tmp_path, monkeypatch, chunk):
    if chunk:
        monkeypatch.setattr(ingest, "CHUNK_ROWS", chunk)
    f, t, pv, op = _long_file(tmp_path)
    res = read_loops(f)
    (lp,) = res.loops
    assert lp.name == "PIC4" and lp.ts == 2.0 and lp.n == t.size
    assert np.isnan(lp.pv[3]) and np.isnan(lp.op[10])
    good = np.isfinite(lp.pv)
    np.testing.assert_allclose(lp.pv[good], np.round(pv, 6)[good])
    text = " ".join(res.notes)
    assert "'I/O Timeout'" in text and "bad quality" in text


def test_long_irregular_resampled(tmp_path):
    f, t, pv, op = _long_file(tmp_path, irregular=True, quality=False)
    lp = read_loops(f).loops[0]
    assert any("irregular sampling" in n for n in lp.notes)
    tt = lp.t - lp.t0 + t[0]
    ok = np.isfinite(lp.pv)
    np.testing.assert_allclose(lp.pv[ok], 20 + np.sin(2 * np.pi * tt[ok] / 300), atol=0.01)


def test_long_mapping_to_tags(tmp_path):
    f, t, pv, op = _long_file(tmp_path)
    res = read_loops(f, mapping={"op": "PIC4.PV", "pv": "PIC4.OP"}, name="swapped")
    lp = res.loops[0]
    assert lp.name == "swapped"
    np.testing.assert_allclose(np.nanmean(lp.op), np.mean(np.round(pv, 6)), atol=0.05)
    with pytest.raises(IngestError, match="'NOPE'"):
        read_loops(f, mapping={"op": "NOPE"})


# ---------------------------------------------------------------------------- appends and PI Web API


def test_read_rows_and_append(tmp_path):
    sp, pv, op = _loop_signals(600)
    t = np.arange(600, dtype=float)
    first = read_loops(_write(tmp_path / "L.csv", ["t", "sp", "pv", "op"], [t[:400], sp[:400], pv[:400],
                                                                           op[:400]])).loops[0]
    rows = _write(tmp_path / "rows.csv", ["t", "sp", "pv", "op"], [t[390:], sp[390:], pv[390:], op[390:]])
    batch = read_rows(rows)
    assert set(batch.series) == {"sp", "pv", "op"}
    longer = append_rows(first, batch)
    assert longer.n == 600
    np.testing.assert_allclose(longer.pv, pv)
    np.testing.assert_allclose(longer.op, op)
    assert append_rows(longer, batch).n == 600  # rows already stored add nothing


def test_read_rows_long_picks_loop(tmp_path):
    f, t, pv, op = _long_file(tmp_path)
    batch = read_rows(f, loop="PIC4")
    assert batch.loop == "PIC4"
    tt, vv = batch.series["pv"]
    assert np.all(np.diff(tt) > 0) and tt.size == t.size
    with pytest.raises(IngestError, match="not 'FIC9'"):
        read_rows(f, loop="FIC9")


def test_read_rows_wide_tagged_wrong_loop(tmp_path):
    sp, pv, op = _loop_signals(100)
    f = _write(tmp_path / "r.csv", ["t", "A.PV", "A.OP"], [np.arange(100), pv, op])
    assert read_rows(f, loop="A").loop == "A"
    with pytest.raises(IngestError, match="not 'B'"):
        read_rows(f, loop="B")


def test_read_pi_webapi():
    base = np.datetime64("2026-02-01T00:00:00", "s")
    def items(vals):
        out = []
        for i, v in enumerate(vals):
            it = {"Timestamp": str(base + np.timedelta64(i, "s")) + "Z", "Value": v, "Good": True,
                  "Questionable": False, "Substituted": False}
            out.append(it)
        return out
    pv_items = items([1.0, 2.0, {"Name": "I/O Timeout", "Value": 246, "IsSystem": True}, 4.0])
    pv_items[3]["Good"] = False
    body = {"Links": {}, "Items": [
        {"WebId": "W1", "Name": "FIC1.PV", "Path": r"\\srv\FIC1.PV", "Items": pv_items},
        {"WebId": "W2", "Name": "FIC1.OP", "Path": r"\\srv\FIC1.OP", "Items": items([5.0, 6.0, 7.0, "Bad"])},
        {"WebId": "W3", "Name": "OTHER", "Items": items([9.0])},
    ]}
    batch = read_pi_webapi(json.dumps(body), {"FIC1.PV": "pv", "W2": "op"})
    assert batch.loop == "FIC1"
    t, v = batch.series["pv"]
    np.testing.assert_allclose(v, [1.0, 2.0, np.nan, np.nan])
    assert t[1] - t[0] == 1.0
    np.testing.assert_allclose(batch.series["op"][1], [5.0, 6.0, 7.0, np.nan])
    with pytest.raises(IngestError, match="Items"):
        read_pi_webapi({"foo": 1}, {"x": "pv"})
    with pytest.raises(IngestError, match="no stream"):
        read_pi_webapi(body, {"NOPE": "pv"})


def test_read_pi_webapi_duplicate_streams_merge_and_the_stream_cap():
    """Issue 20.3: 300,000 duplicate streams took 10 minutes (a stamp parse per stream). Duplicate
    streams of one role are merged (repeated stamps averaged); over the cap is a clear error."""
    def stream(k: int) -> dict:  # stream k holds seconds k and k+1, value = stamp + k
        return {"Name": "FIC1.PV", "Items": [{"Timestamp": f"2026-02-01T00:00:{s:02d}Z", "Value": float(s + k)}
                                             for s in (k, k + 1)]}
    body = {"Items": [stream(k % 10) for k in range(40)]}
    batch = read_pi_webapi(json.dumps(body), {"FIC1.PV": "pv"}, max_streams=40)
    t, v = batch.series["pv"]
    np.testing.assert_array_equal(np.diff(t), np.ones(10))
    # second s is held by streams k = s (value 2s) and k = s - 1 (value 2s - 1), four times each
    expect = [0.0] + [2 * s - 0.5 for s in range(1, 10)] + [19.0]
    np.testing.assert_allclose(v, expect)
    assert any("duplicate time stamps" in n for n in batch.notes)
    with pytest.raises(IngestError, match=r"41 streams, over the limit of 40 \(LOOPSCOPE_MAX_PI_STREAMS\)"):
        read_pi_webapi({"Items": body["Items"] + [stream(0)]}, {"FIC1.PV": "pv"}, max_streams=40)


# ---------------------------------------------------------------------------- properties and real data


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(n=st.integers(50, 300), seed=st.integers(0, 2**31), sep=st.sampled_from([",", ";", "\t"]),
       scale=st.sampled_from([1e-6, 1.0, 1e6]))
def test_round_trip_property(tmp_path, n, seed, sep, scale):
    rng = np.random.default_rng(seed)
    pv, op = scale * rng.normal(size=n), scale * rng.normal(size=n)
    f = _write(tmp_path / "p.csv", ["t", "pv", "op"], [np.arange(n) * 0.1, pv, op], sep=sep)
    lp = read_loops(f).loops[0]
    np.testing.assert_array_equal(lp.pv, pv)
    np.testing.assert_array_equal(lp.op, op)
    assert lp.ts == pytest.approx(0.1)


_CELLS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.sampled_from(["", "Bad", "I/O Timeout", "1,5", "2026-01-01T00:00:00Z", "01-Jan-2026 00:00:01.000",
                     "45000.5", '"x"', "nan", "-", "1e400", "31.12.2026 23:59:59", "12:00:01"]),
    st.text(max_size=5),
)
_NAMES = st.sampled_from(["t", "timestamp", "sp", "pv", "op", "mv", "pos", "A.PV", "A.OP", "tag", "value",
                          "quality", "date", "time", "x", ""])


@st.composite
def _csv_bytes(draw):
    ncol = draw(st.integers(1, 6))
    header = draw(st.lists(_NAMES, min_size=ncol, max_size=ncol))
    sep = draw(st.sampled_from([",", ";", "\t", "|", " "]))
    rows = [sep.join(draw(st.lists(_CELLS, max_size=ncol + 1))) for _ in range(draw(st.integers(0, 60)))]
    enc = draw(st.sampled_from(["utf-8", "latin-1", "utf-8-sig"]))
    return "\n".join([sep.join(header), *rows]).encode(enc, errors="replace")


@settings(max_examples=80, deadline=None)
@given(data=_csv_bytes(), mapping=st.sampled_from([None, {"op": "pv"}, '{"pv": "A.PV"}']),
       ts=st.sampled_from([None, 2.0]))
def test_any_csv_gives_loops_or_an_ingest_error(data, mapping, ts):
    """Fuzz: whatever the bytes, the reader answers with loops or IngestError, nothing else."""
    try:
        res = read_loops(io.BytesIO(data), mapping=mapping, ts=ts)
    except IngestError as exc:
        assert str(exc)
        return
    for lp in res.loops:
        assert lp.n >= 50 and np.isfinite(lp.ts)


@pytest.mark.skipif(not ISDB.is_dir(), reason="ISDB data not present")
def test_every_isdb_file_reads():
    files = sorted(p for p in ISDB.glob("*.csv") if p.name != "labels.csv")
    assert files
    for p in files:
        res = read_loops(p)
        (lp,) = res.loops
        assert lp.name == p.stem and lp.n >= 1000 and res.errors == []
        assert np.isfinite(lp.pv).all() and np.isfinite(lp.op).all()


@pytest.mark.parametrize("layout", ["split", "dotted", "time_full"])
def test_date_and_time_columns(tmp_path, layout):
    sp, pv, op = _loop_signals(200)
    base = np.datetime64("2026-03-12T23:59:00", "s")
    stamps = [base + np.timedelta64(5 * i, "s") for i in range(200)]
    if layout == "split":  # spreadsheet export: date and time of day in two columns
        header = ["Date", "Time", "pv", "op"]
        cols = [[str(s)[:10] for s in stamps], [str(s)[11:] for s in stamps], pv, op]
    elif layout == "dotted":
        header = ["Zeit", "pv", "op"]
        cols = [[f"{str(s)[8:10]}.{str(s)[5:7]}.{str(s)[:4]} {str(s)[11:]}" for s in stamps], pv, op]
    else:  # a 'time' column with full stamps next to an unrelated 'date' column
        header = ["date", "time", "pv", "op"]
        cols = [["x"] * 200, [str(s) for s in stamps], pv, op]
    lp = read_loops(_write(tmp_path / "d.csv", header, cols)).loops[0]
    assert lp.ts == 5.0 and lp.n == 200
    assert lp.t0 == pytest.approx((stamps[0] - np.datetime64(0, "s")) / np.timedelta64(1, "s"))


def test_title_and_comment_lines_above_header(tmp_path):
    sp, pv, op = _loop_signals(100)
    f = _write(tmp_path / "a.csv", ["t", "pv", "op"], [np.arange(100), pv, op])
    f.write_text("PI DataLink export\n# exported 2026-03-01\n\n" + f.read_text())
    res = read_loops(f)
    np.testing.assert_allclose(res.loops[0].pv, pv)
    assert any("title line" in n for n in res.notes)


def test_mapping_null_leaves_a_role_out_and_nested_loops(tmp_path):
    sp, pv, op = _loop_signals()
    t = np.arange(pv.size)
    f = _write(tmp_path / "a.csv", ["t", "sp", "pv", "op", "x1", "x2"], [t, sp, pv, op, op, pv])
    lp = read_loops(f, mapping='{"sp": null}').loops[0]
    assert lp.sp is None
    res = read_loops(f, mapping={"A": {"pv": "pv", "op": "op"}, "B": {"pv": "x2", "op": "x1"}})
    assert [x.name for x in res.loops] == ["A", "B"]
    np.testing.assert_allclose(res.loops[1].op, op)


def test_units_in_header_names(tmp_path):
    sp, pv, op = _loop_signals(100)
    f = _write(tmp_path / "u.csv", ["t [s]", "PV (m3/h)", "OP [%]", "FIC2.PV [bar]", "FIC2.OP (%)"],
               [np.arange(100), pv, op, pv, op])
    res = read_loops(f)
    assert [x.name for x in res.loops] == ["u", "FIC2"]
    np.testing.assert_allclose(res.loops[1].op, op)


def test_missing_file(tmp_path):
    with pytest.raises(IngestError, match=r"'nope.csv': cannot be opened"):
        read_loops(tmp_path / "nope.csv")


# ---------------------------------------------------------------------------- the numeric fast path


def _as_read(res) -> list:
    return [(lp.name, lp.n, lp.ts, lp.notes, lp.loop_type,
             [None if a is None else np.asarray(a).tobytes() for a in (lp.sp, lp.pv, lp.op, lp.mv)])
            for lp in res.loops] + [res.errors, res.notes]


def _variants(tmp_path: pathlib.Path) -> list[pathlib.Path]:
    """Numeric files with blanks, infinities, CRLF, unsorted and duplicate stamps, blank lines, tags."""
    sp, pv, op = _loop_signals(300)
    t = [float(i) for i in range(300)]
    pv_blank = [("" if i % 37 == 5 else x) for i, x in enumerate(pv)]
    op_inf = [("inf" if i == 11 else "-inf" if i == 12 else x) for i, x in enumerate(op)]
    out = [
        _write(tmp_path / "plain.csv", ["t", "sp", "pv", "op"], [t, sp, pv, op]),
        _write(tmp_path / "holes.csv", ["t", "sp", "pv", "op"], [t, [""] * 300, pv_blank, op_inf]),
        _write(tmp_path / "semi.csv", ["time", "PV", "OP"], [t, pv, op], sep=";"),
        _write(tmp_path / "unsorted.csv", ["t", "pv", "op"], [[float((7 * i) % 290) for i in range(300)], pv, op]),
        _write(tmp_path / "tags.csv", ["t", "A.PV", "A.OP", "B.PV", "B.OP"], [t, pv, op, op, pv]),
        _write(tmp_path / "excel.csv", ["date", "pv", "op"], [[45000 + i / 86400 for i in range(300)], pv, op]),
    ]
    crlf = tmp_path / "crlf.csv"
    crlf.write_bytes((tmp_path / "plain.csv").read_bytes().replace(b"\n", b"\r\n").replace(b"\r\n1.0,", b"\r\n\r\n1.0,"))
    return [*out, crlf]


def test_numeric_fast_path_reads_what_the_chunked_reader_reads(tmp_path, monkeypatch):
    """numpy's read of a plain numeric file gives the very loops, notes and flags of the pandas reader."""
    files = _variants(tmp_path)
    fast = [_as_read(read_loops(f)) for f in files]
    assert all(ingest._numeric_table(f, ingest._sniff(f, f.name), [0]) is not None for f in files)
    assert any("infinite" in n for lp in read_loops(files[1]).loops for n in lp.notes)  # the inf note kept
    monkeypatch.setattr(ingest, "_numeric_table", lambda *a: None)
    slow = [_as_read(read_loops(f)) for f in files]
    assert fast == slow


def test_numeric_fast_path_leaves_text_to_the_chunked_reader(tmp_path):
    """States, quotes, ragged rows and unreadable stamps are not numbers: the pandas reader words them."""
    sp, pv, op = _loop_signals(300)
    t = [float(i) for i in range(300)]
    state = _write(tmp_path / "state.csv", ["t", "pv", "op"], [t, ["I/O Timeout" if i == 3 else x for i, x in
                                                                 enumerate(pv)], op])
    stamp = _write(tmp_path / "stamp.csv", ["t", "pv", "op"], [["" if i == 3 else x for i, x in enumerate(t)], pv, op])
    for f in (state, stamp):
        assert ingest._numeric_table(f, ingest._sniff(f, f.name), [0]) is None
    assert any("I/O Timeout" in n for n in read_loops(state).loops[0].notes)
    assert any("unreadable time stamp" in n for n in read_loops(stamp).loops[0].notes)


def test_plain_numeric_file_does_not_import_pandas(tmp_path):
    """The start of a command over plain numeric files pays no pandas import (issue 19)."""
    import subprocess
    import sys

    f = _variants(tmp_path)[0]
    code = ("import sys; from app.ingest import read_loops; r = read_loops(sys.argv[1]); "
            "print(len(r.loops), 'pandas' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code, str(f)], capture_output=True, text=True, check=True,
                         cwd=pathlib.Path(__file__).resolve().parents[2])
    assert out.stdout.split() == ["1", "False"]

"""The bad-input corpus (issue 8 item 1) through read_loops and through ``loopscope analyze``.

Expected outcomes are in tests/data/bad/manifest.json; the two large cases are
generated here into tmp_path instead of being committed.
"""

from __future__ import annotations

import json
import pathlib
import shutil
import subprocess

import numpy as np
import pytest

from app.ingest import IngestError, read_loops
from engine.quality import assess_quality

ROOT = pathlib.Path(__file__).resolve().parents[2]
BAD = ROOT / "tests" / "data" / "bad"
MANIFEST = json.loads((BAD / "manifest.json").read_text())["cases"]
LOOPSCOPE = ROOT / ".venv" / "bin" / "loopscope"


def _generate(name: str, dest: pathlib.Path) -> pathlib.Path:
    path = dest / name
    if name == "big_single_line.csv":
        path.write_bytes(b"1," * 5_000_000)  # 10 MB, no line break
    elif name == "ten_thousand_columns.csv":
        rng = np.random.default_rng(0)
        n = 300
        junk = ",".join(["0"] * 9996)
        head = "t,K1.SP,K1.PV,K1.OP," + ",".join(f"X{i}" for i in range(9996))
        pv = 30 + np.sin(np.arange(n) / 8) + rng.normal(0, 0.1, n)
        op = 50 + 5 * np.sin((np.arange(n) - 3) / 8)
        rows = [f"{i},30,{pv[i]:.4f},{op[i]:.4f},{junk}" for i in range(n)]
        path.write_text("\n".join([head, *rows]) + "\n")
    elif name == "long_header_field.csv":  # one header field over csv's 131,072-character limit
        path.write_text("t,sp,pv," + "op" * 70_000 + "\n" + "".join(f"{i},1,2,3\n" for i in range(100)))
    elif name == "dot_dot_tags.csv":  # tags no URL can address, beside a good one
        head = "t," + ",".join(f"{tag}.{r}" for tag in ("..", ".", "K2") for r in ("PV", "OP"))
        rows = [f"{i}," + ",".join(f"{50 + np.sin(i / 7):.4f},{40 + np.sin((i - 2) / 7):.4f}" for _ in range(3))
                for i in range(200)]
        path.write_text("\n".join([head, *rows]) + "\n")
    else:  # pragma: no cover
        raise KeyError(name)
    return path


@pytest.fixture(scope="module")
def corpus(tmp_path_factory) -> dict[str, pathlib.Path]:
    dest = tmp_path_factory.mktemp("bad")
    out = {}
    for name, case in MANIFEST.items():
        out[name] = _generate(name, dest) if case.get("generated") else shutil.copy(BAD / name, dest / name)
    return {k: pathlib.Path(v) for k, v in out.items()}


def test_manifest_covers_the_issue_list():
    wanted = ["empty", "header_only", "binary", "space_delimited", "decimal_comma", "bom", "latin1", "mixed_types",
              "nan_inf", "duplicate_unsorted", "one_sample", "constant", "big_single_line",
              "ten_thousand_columns", "only_pv", "digital_state", "semicolon"]
    assert all(f"{w}.csv" in MANIFEST for w in wanted)
    for name, case in MANIFEST.items():
        assert case.get("generated") or (BAD / name).is_file(), name


@pytest.mark.parametrize("name", sorted(MANIFEST))
def test_read_loops_outcome(corpus, name):
    case = MANIFEST[name]
    path = corpus[name]
    if case["outcome"] == "error":
        with pytest.raises(IngestError) as exc:
            read_loops(path)
        msg = str(exc.value)
        for frag in case["message"]:
            assert frag in msg, (frag, msg)
        assert "\n" not in msg  # one line per bad file
        return
    res = read_loops(path)
    assert [lp.name for lp in res.loops] == case["loops"]
    assert {e.loop for e in res.errors} == set(case.get("errors", {}))
    for e in res.errors:
        assert e.file == name
        for frag in case["errors"][e.loop]:
            assert frag in e.message, (frag, e.message)
    for lp in res.loops:
        text = " | ".join((*res.notes, *lp.notes))
        for frag in case.get("notes", []):
            assert frag in text, (frag, text)
        q = assess_quality(lp)
        assert set(case.get("flags", [])) <= q.flags, (q.flags, q.warnings)
        assert all(isinstance(w, str) and w for w in q.warnings)


def _run_cli(files, *extra):
    return subprocess.run([str(LOOPSCOPE), "analyze", *map(str, files), "--json", *extra], capture_output=True,
                          text=True, timeout=600)


@pytest.mark.skipif(not LOOPSCOPE.exists(), reason="loopscope not installed in .venv")
def test_cli_whole_corpus_in_one_run(corpus):
    names = sorted(MANIFEST)
    proc = _run_cli([corpus[n] for n in names], "--jobs", "2")
    assert proc.returncode == 2, proc.stderr[-2000:]
    doc = json.loads(proc.stdout)  # exactly one JSON document on stdout
    reports = doc["loops"]
    by_file: dict[str, list[dict]] = {}
    for r in reports:
        by_file.setdefault(pathlib.Path(r["file"]).name, []).append(r)
    assert set(by_file) == set(names)  # no file lost
    err_lines = proc.stderr.splitlines()
    for name in names:
        case = MANIFEST[name]
        reps = by_file[name]
        if case["outcome"] == "error":
            (r,) = reps
            assert r["verdict"] == "inconclusive" and r["data_quality"]["warnings"]
            reason = [ln for ln in err_lines if f"'{name}'" in ln and "read [" not in ln]
            assert len(reason) == 1, (name, reason)
            assert all(frag in reason[0] for frag in case["message"])
            continue
        got = {r["loop"]: r for r in reps}
        assert set(got) == set(case["loops"]) | set(case.get("errors", {}))
        for lp in case.get("errors", {}):
            assert got[lp]["verdict"] == "inconclusive"
            assert any(f"'{name}': loop '{lp}'" in ln for ln in err_lines)
        for lp in case["loops"]:
            assert got[lp]["verdict"] in ("stiction", "no_stiction", "inconclusive")
            assert got[lp]["n"] > 0
            if "verdict" in case:
                assert got[lp]["verdict"] == case["verdict"]


@pytest.mark.skipif(not LOOPSCOPE.exists(), reason="loopscope not installed in .venv")
def test_cli_readable_files_exit_0(corpus):
    ok = [corpus[n] for n, c in sorted(MANIFEST.items())
          if c["outcome"] == "loops" and not c.get("errors") and not c.get("generated")][:2]
    proc = _run_cli(ok)
    assert proc.returncode == 0, proc.stderr[-2000:]
    doc = json.loads(proc.stdout)
    assert len(doc["loops"]) == len(ok)

"""``loopscope analyze`` (CONTRACT section 1): one JSON document, exit codes, failures kept as inconclusive."""

from __future__ import annotations

import argparse
import json
import pathlib
import subprocess
import sys

import numpy as np
import pytest

from app import analyze_cmd

ROOT = pathlib.Path(__file__).resolve().parents[2]
LOOPSCOPE = ROOT / ".venv" / "bin" / "loopscope"

#: CONTRACT section 3 stable keys, as paths.
STABLE = [
    ("loop",), ("n",), ("ts",), ("verdict",), ("cause",), ("data_quality", "warnings"),
    ("oscillation", "detected"), ("oscillation", "period"),
    ("nonlinearity", "ngi"), ("nonlinearity", "nli"), ("nonlinearity", "nonlinear"),
    ("yamashita", "rho1"), ("yamashita", "rho3"), ("yamashita", "pair"),
    ("quantification", "S_ellipse"), ("quantification", "S_cluster"), ("quantification", "S"),
    ("quantification", "J"),
    ("compensation", "backlash_inverse", "d_plus"), ("compensation", "backlash_inverse", "d_minus"),
    ("compensation", "knocker", "a"), ("compensation", "knocker", "tau"), ("compensation", "knocker", "hk"),
    ("compensation", "predicted"),
    ("model_check", "baseline", "model"), ("model_check", "baseline", "nrmse"), ("model_check", "findings"),
    ("model_check", "final", "model"), ("model_check", "final", "nrmse"),
]


def has_stable_keys(rep: dict) -> bool:
    for path in STABLE:
        node = rep
        for k in path:
            if not isinstance(node, dict) or k not in node:
                return False
            node = node[k]
    return True


def _csv(path: pathlib.Path, n: int = 600, seed: int = 0, period: int = 60) -> pathlib.Path:
    rng = np.random.default_rng(seed)
    k = np.arange(n)
    op = 50 + 10 * np.sin(2 * np.pi * k / period) + rng.normal(0, 0.3, n)
    pv = 40 + 8 * np.sin(2 * np.pi * (k - 5) / period) + rng.normal(0, 0.3, n)
    lines = ["t,sp,pv,op"] + [f"{i},40,{pv[i]:.5f},{op[i]:.5f}" for i in range(n)]
    path.write_text("\n".join(lines) + "\n")
    return path


def _args(files, **kw) -> argparse.Namespace:
    base = {"files": [str(f) for f in files], "ts": None, "loop_type": None, "mapping": None, "json": True,
            "jobs": 1}
    base.update(kw)
    return argparse.Namespace(**base)


@pytest.fixture
def placeholder(monkeypatch):
    """A minimal stand-in for diagnose + report_from_diagnosis (the plumbing is under test, not the verdict)."""
    import importlib

    # the modules themselves: engine/__init__ re-exports a function under the name 'diagnose'
    report_mod = importlib.import_module("app.report")
    diagnose_mod = importlib.import_module("engine.diagnose")
    calls = []

    def diagnose(loop, config=None):
        calls.append(loop.name)
        if loop.name == "boom":
            raise RuntimeError("kaput")
        return loop

    def report(d):
        rep = analyze_cmd.failed_report(d.name, "placeholder", n=d.n, ts=d.ts)
        rep.update(verdict="no_stiction", cause="none", extra=np.float64(np.nan), plots={"phase": [1, 2]})
        return rep

    monkeypatch.setattr(diagnose_mod, "diagnose", diagnose)
    monkeypatch.setattr(report_mod, "report_from_diagnosis", report)
    return calls


def test_json_document_in_file_order(tmp_path, placeholder, capsys):
    a, b = _csv(tmp_path / "A1.csv"), _csv(tmp_path / "B2.csv", seed=1)
    assert analyze_cmd.run(_args([a, b])) == 0
    out, err = capsys.readouterr()
    doc = json.loads(out)
    assert list(doc) == ["loops"]
    assert [r["loop"] for r in doc["loops"]] == ["A1", "B2"]
    for r in doc["loops"]:
        assert has_stable_keys(r)
        assert r["extra"] is None  # NaN -> null
        assert "plots" not in r  # dashboard-only data stays out of the CLI output
        assert r["file"] in (str(a), str(b))  # the path as given: tells same-named loops apart
    assert "2 loops from 2 files" in err


def test_bad_file_exit_2_others_still_analysed(tmp_path, placeholder, capsys):
    good = _csv(tmp_path / "good.csv")
    bad = tmp_path / "bad.csv"
    bad.write_text("t,pv\n1,2\n")
    assert analyze_cmd.run(_args([bad, good])) == 2
    out, err = capsys.readouterr()
    doc = json.loads(out)
    names = [r["loop"] for r in doc["loops"]]
    assert names == ["bad", "good"]
    badrep = doc["loops"][0]
    assert badrep["verdict"] == "inconclusive" and has_stable_keys(badrep)
    assert "no OP column" in badrep["data_quality"]["warnings"][-1]
    lines = [ln for ln in err.splitlines() if "bad.csv" in ln and "read [" not in ln]  # not progress
    assert len(lines) == 1 and "no OP column" in lines[0]
    assert placeholder == ["good"]


def test_failed_analysis_is_inconclusive_not_lost(tmp_path, placeholder, capsys):
    f = _csv(tmp_path / "boom.csv")
    g = _csv(tmp_path / "fine.csv")
    assert analyze_cmd.run(_args([f, g])) == 0
    out, err = capsys.readouterr()
    doc = json.loads(out)
    boom, fine = doc["loops"]
    assert boom["verdict"] == "inconclusive" and "RuntimeError: kaput" in boom["data_quality"]["warnings"][-1]
    assert has_stable_keys(boom)
    assert fine["verdict"] == "no_stiction"
    assert "kaput" in err


def test_multi_loop_file_with_one_bad_loop(tmp_path, placeholder, capsys):
    rng = np.random.default_rng(0)
    n = 300
    cols = rng.normal(size=(n, 3))
    lines = ["t,A.PV,A.OP,B.PV"] + [f"{i},{c[0]},{c[1]},{c[2]}" for i, c in enumerate(cols)]
    f = tmp_path / "unit.csv"
    f.write_text("\n".join(lines) + "\n")
    assert analyze_cmd.run(_args([f])) == 2
    out, err = capsys.readouterr()
    doc = json.loads(out)
    by = {r["loop"]: r for r in doc["loops"]}
    assert by["A"]["verdict"] == "no_stiction"
    assert by["B"]["verdict"] == "inconclusive" and "B.OP" in by["B"]["data_quality"]["warnings"][-1]
    assert any("'unit.csv': loop 'B'" in ln for ln in err.splitlines())


def test_options_pass_through(tmp_path, placeholder, capsys):
    f = _csv(tmp_path / "x.csv")
    assert analyze_cmd.run(_args([f], ts=2.0, loop_type="level", mapping='{"op": "pv", "pv": "op"}')) == 0
    rep = json.loads(capsys.readouterr().out)["loops"][0]
    assert rep["ts"] == 2.0
    assert analyze_cmd.run(_args([f], mapping="{nope")) == 2
    assert "--map" in capsys.readouterr().err


def test_table_without_json(tmp_path, placeholder, capsys):
    f = _csv(tmp_path / "T1.csv")
    assert analyze_cmd.run(_args([f], json=False)) == 0
    out = capsys.readouterr().out
    head = out.splitlines()[0].split()
    assert head[:5] == ["loop", "n", "ts", "verdict", "cause"]
    assert "T1" in out and "no_stiction" in out


def test_jsonable():
    x = {"a": np.float32(1.5), "b": np.array([1.0, np.nan, np.inf]), "c": (np.int64(3), None, True),
         "d": float("nan"), "e": frozenset({"x"})}
    assert analyze_cmd.jsonable(x) == {"a": 1.5, "b": [1.0, None, None], "c": [3, None, True], "d": None,
                                       "e": ["x"]}


@pytest.mark.skipif(not LOOPSCOPE.exists(), reason="loopscope not installed in .venv")
def test_cli_parallel_real_engine(tmp_path):
    files = [_csv(tmp_path / f"L{i}.csv", n=800, seed=i) for i in range(3)]
    proc = subprocess.run([str(LOOPSCOPE), "analyze", *map(str, files), "--json", "--jobs", "2"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)  # exactly one document: json.loads rejects trailing data
    assert [r["loop"] for r in doc["loops"]] == ["L0", "L1", "L2"]
    for r in doc["loops"]:
        assert has_stable_keys(r)
        assert r["verdict"] in ("stiction", "no_stiction", "inconclusive")
    assert "[3/3]" in proc.stderr


def test_help_runs():
    proc = subprocess.run([sys.executable, "-m", "app.cli", "analyze", "--help"], capture_output=True, text=True,
                          cwd=ROOT, timeout=60)
    assert proc.returncode == 0 and "--json" in proc.stdout


def _die_on_two(x):
    if x == 2:
        import os

        os._exit(1)  # a worker killed mid-task (out of memory, kill -9)
    return x * 10


def test_a_dead_worker_loses_no_slot():
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    seen = []
    with ProcessPoolExecutor(max_workers=1, mp_context=mp.get_context("fork")) as ex:
        out = analyze_cmd._map(ex, _die_on_two, [(1,), (2,), (3,)], lambda i, r: seen.append(i),
                               lambda i, exc: f"lost {i}")
    assert out[0] == 10 and out[1] == "lost 1"
    assert out[2] in (30, "lost 2")  # the pool is broken after the death; the slot still has an answer
    assert sorted(seen) == [0, 1, 2]


def test_bad_ts_is_refused(tmp_path, placeholder, capsys):
    f = _csv(tmp_path / "x.csv")
    assert analyze_cmd.run(_args([f], ts=-1.0)) == 2
    assert "--ts" in capsys.readouterr().err


def test_a_file_without_loop_columns_is_skipped_not_a_loop(tmp_path, placeholder, capsys):
    """issue 18 finding 6: ``analyze isdb/*.csv`` picked up labels.csv as a loop "labels" with n = 0
    and exited 2; a file with no loop column at all is skipped with a note naming it."""
    good = _csv(tmp_path / "CHEMX.csv")
    labels = tmp_path / "labels.csv"
    labels.write_text("loop,ts,n,label,stiction_size,source\nCHEMX,1.0,,stiction,2.0,made up\n")
    assert analyze_cmd.run(_args([good, labels])) == 0
    out, err = capsys.readouterr()
    assert [r["loop"] for r in json.loads(out)["loops"]] == ["CHEMX"]
    notes = [ln for ln in err.splitlines() if "labels.csv" in ln and "read [" not in ln]
    assert len(notes) == 1 and "skipped" in notes[0] and "no loop columns" in notes[0]
    # alone, the same file is unusable input (nothing else to analyse)
    assert analyze_cmd.run(_args([labels])) == 2
    capsys.readouterr()
    assert analyze_cmd.run(_args([labels, tmp_path / "labels.csv"])) == 2


def test_light_scipy_import_keeps_scipy_working():
    """The command's start skips scipy's docstring rewriting and numpy's dev tools, nothing else (issue 19)."""
    code = (
        "import sys, numpy as np\n"
        "n_all = len(np.__all__)\n"
        "import app.analyze_cmd, scipy.signal, scipy.stats, engine.diagnose\n"
        "x = np.sin(np.arange(512) / 8.0) + np.random.default_rng(0).normal(0, 0.1, 512)\n"
        "f, p = scipy.signal.welch(x, nperseg=128)\n"
        "t = scipy.stats.ttest_ind(x[:256], x[256:] + 1.0)\n"
        "print(len(np.__all__) == n_all, 'f2py' in dir(np), 'numpy.f2py' in sys.modules,\n"
        "      abs(f[p.argmax()] - 1 / (16 * np.pi)) < 1 / 128, t.pvalue < 1e-6,\n"
        "      'axis' in str(__import__('inspect').signature(scipy.stats.ttest_ind)))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    assert out.stdout.split() == ["True", "True", "False", "True", "True", "True"]


@pytest.mark.skipif(not LOOPSCOPE.exists(), reason="loopscope not installed in .venv")
def test_cli_ends_without_teardown_but_with_everything_written(tmp_path):
    """The command skips the interpreter's teardown (issue 19): the report, the log and the status still arrive."""
    good = _csv(tmp_path / "G.csv", n=800, seed=4)
    bad = tmp_path / "B.csv"
    bad.write_text("t,pv\n0,1\n")  # no OP column: unusable input, status 2
    proc = subprocess.run([str(LOOPSCOPE), "analyze", str(good), str(bad), "--json", "--jobs", "1"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2, proc.stderr
    doc = json.loads(proc.stdout)
    assert [r["loop"] for r in doc["loops"]] == ["G", "B"] and doc["loops"][1]["verdict"] == "inconclusive"
    assert "2 loops from 2 files" in proc.stderr
    table = subprocess.run([str(LOOPSCOPE), "analyze", str(good)], capture_output=True, text=True, timeout=300)
    assert table.returncode == 0 and table.stdout.splitlines()[1].startswith("G ")

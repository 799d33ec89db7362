"""``loopscope simulate`` (CONTRACT section 1; issue 5 item 5: the compensator what-if)."""

from __future__ import annotations

import csv
import io
import pathlib
import subprocess
import sys

import numpy as np
import pytest

from app.cli import main


def _read(text: str) -> dict[str, np.ndarray]:
    rows = list(csv.reader(io.StringIO(text)))
    head, body = rows[0], np.array(rows[1:], dtype=float)
    return {name: body[:, i] for i, name in enumerate(head)}


def _run(capsys, *argv: str) -> tuple[int, str, str]:
    rc = main(["simulate", *argv])
    out = capsys.readouterr()
    return rc, out.out, out.err


@pytest.mark.parametrize("model", ["stenman", "choudhury", "kano", "tlbt", "karnopp"])
def test_every_model_writes_the_wide_csv(capsys, model):
    rc, out, _ = _run(capsys, "--model", model, "--S", "6", "--J", "4", "--n", "300", "--seed", "1")
    assert rc == 0
    data = _read(out)
    assert list(data) == ["t", "sp", "pv", "op", "mv"]
    assert data["t"].size == 300 and np.allclose(np.diff(data["t"]), 1.0)
    assert np.all((data["op"] >= 0) & (data["op"] <= 100))
    assert np.all((data["mv"] >= 0) & (data["mv"] <= 100))


def test_sticky_valve_cycles_and_seed_reproduces(capsys):
    args = ("--model", "kano", "--S", "6", "--J", "4", "--n", "2000", "--noise-var", "0.1")
    _, a, _ = _run(capsys, *args, "--seed", "3")
    _, b, _ = _run(capsys, *args, "--seed", "3")
    _, c, _ = _run(capsys, *args, "--seed", "4")
    assert a == b and a != c
    d = _read(a)
    # the thesis loop limit-cycles: op swings by about S or more
    assert np.ptp(d["op"][1000:]) > 6


def test_compensator_adds_the_valve_input_column(capsys, tmp_path: pathlib.Path):
    out = tmp_path / "sim.csv"
    rc, stdout, _ = _run(capsys, "--model", "kano", "--S", "10", "--J", "7", "--n", "3000",
                         "--compensator", "backlash_inverse", "--out", str(out))
    assert rc == 0 and stdout == ""
    comp = _read(out.read_text())
    assert list(comp) == ["t", "sp", "pv", "op", "mv", "u_valve"]
    # d+- defaults to +-S/2 from --S (thesis eq. 5.1)
    rising = np.diff(comp["op"]) > 0
    assert np.allclose(comp["u_valve"][1:][rising], np.minimum(comp["op"][1:][rising] + 5.0, 100.0))
    _, plain, _ = _run(capsys, "--model", "kano", "--S", "10", "--J", "7", "--n", "3000")
    base = _read(plain)
    assert np.var(comp["op"][1000:]) < np.var(base["op"][1000:]) / 3


def test_comp_params_reach_the_knocker(capsys):
    rc, out, _ = _run(capsys, "--model", "kano", "--S", "6", "--J", "4", "--n", "200",
                      "--compensator", "knocker", "--comp-param", "a=3", "--comp-param", "hk=4")
    assert rc == 0
    d = _read(out)
    pulse = d["u_valve"] - d["op"]
    assert set(np.round(np.abs(pulse[pulse != 0]), 9)) == {3.0}
    assert np.all(pulse[np.arange(200) % 4 != 0] == 0)


@pytest.mark.parametrize("extra, message", [
    (["--compensator", "knocker", "--comp-param", "d_plus=1"], "takes settings"),
    (["--compensator", "knocker", "--comp-param", "a"], "NAME=VALUE"),
    (["--compensator", "knocker", "--comp-param", "a=big"], "must be a number"),
    (["--n", "3"], "--n"),
    (["--noise-var", "-1"], "--noise-var"),
])
def test_bad_flags_exit_2_with_a_reason(capsys, extra, message):
    rc, out, err = _run(capsys, "--model", "kano", "--S", "6", "--J", "4", *extra)
    assert rc == 2 and out == ""
    assert message in err and err.count("\n") == 1


def test_the_installed_command(tmp_path: pathlib.Path):
    exe = pathlib.Path(sys.executable).with_name("loopscope")
    out = tmp_path / "o.csv"
    proc = subprocess.run([str(exe), "simulate", "--model", "choudhury", "--S", "8", "--J", "8", "--n", "500",
                           "--out", str(out)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert out.read_text().splitlines()[0] == "t,sp,pv,op,mv"


def test_a_seed_without_noise_is_said_to_have_no_effect_and_help_gives_units(capsys):
    """issue 18 finding 9: --seed was silently ignored at the default noise 0; --help had no units."""
    args = ("--model", "kano", "--S", "6", "--J", "4", "--n", "300")
    rc, a, err = _run(capsys, *args, "--seed", "3")
    assert rc == 0 and "--seed has no effect with --noise-var 0" in err
    _, b, err_default = _run(capsys, *args)
    assert a == b and "--seed" not in err_default  # deterministic, and nothing said when no seed was given
    _, c, _ = _run(capsys, *args, "--noise-var", "0.1", "--seed", "3")
    _, d, err_noisy = _run(capsys, *args, "--noise-var", "0.1", "--seed", "4")
    assert c != d and "no effect" not in err_noisy
    with pytest.raises(SystemExit):
        main(["simulate", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    for said in ("% of valve span", "(default: 2000)", "PV units^2", "(default: 0.0)", "seed of the noise"):
        assert said in text, said

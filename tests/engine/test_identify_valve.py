"""Tests of engine.identify.identify_valve: S and J read off OP and the measured valve position.

The loops are a PI, a first-order-plus-dead-time or second-order process and a
sticky valve, all in plain Python here (the valves written from the papers,
not engine.valves): Kano et al. (2004), the Choudhury et al. (2005) flowchart
with the stick point reset where OP halts, and He et al.'s (2007)
static/dynamic friction, which sticks and slips again every J while OP ramps.
The band and jump are hidden in the valve; the reading must find them from
OP and MV alone, from a window that starts mid-record.
"""

from __future__ import annotations

import numpy as np
import pytest

from engine.diagnose import DiagnoseConfig, diagnose
from engine.errors import InputError
from engine.identify import identify_valve
from engine.split import make_split
from engine.types import Loop


def _valve(kind: str, S: float, J: float):
    """A valve as a closure u -> x (% of span), at rest at 50."""
    st = {"x": 50.0, "u": 50.0, "us": 50.0, "d": 0.0, "moving": False, "acc": 0.0}

    def step(u: float) -> float:
        du = u - st["u"]
        if kind == "he":
            fs, fd = (S + J) / 2, (S - J) / 2
            acc = st["acc"] + du
            if abs(acc) > fs:
                sg = 1.0 if acc > 0 else -1.0
                st["x"] += acc - sg * fd
                acc = sg * fd
            st["acc"] = acc
        else:
            if st["moving"] and du * st["d"] <= 0:
                st["moving"], st["us"] = False, st["u"]
            if st["moving"]:
                st["x"] = u - st["d"] * (S - J) / 2
            else:
                dev = u - st["us"]
                if kind == "kano":
                    slip = (abs(dev) > S if dev * st["d"] <= 0 else abs(dev) > J)
                else:  # choudhury: the band whatever the direction
                    slip = abs(dev) > S
                if slip:
                    st["moving"], st["d"] = True, (1.0 if dev > 0 else -1.0)
                    st["x"] = u - st["d"] * (S - J) / 2
        st["u"] = u
        return st["x"]

    return step


def _loop(kind: str, S: float, J: float, process: str, n: int = 6000, skip: int = 1500,
          seed: int = 0, mv_noise: float = 0.0) -> Loop:
    rng = np.random.default_rng(seed)
    valve = _valve(kind, S, J)
    tau, delay = (20.0, 4) if process == "fopdt" else (12.0, 3)
    a = np.exp(-1.0 / tau)
    kc, ti = 0.6, tau
    sp = 2.0 * S * 0.8
    y = y2 = 0.0
    buf = [0.0] * (delay + 1)
    u, e_prev = 50.0, 0.0
    op, pv, mv = np.empty(n), np.empty(n), np.empty(n)
    for k in range(n):
        meas = y + 0.02 * S * rng.standard_normal()
        e = sp - meas
        u = min(max(u + kc * (e - e_prev) + kc / ti * e, 0.0), 100.0)
        e_prev = e
        x = valve(u)
        op[k], pv[k], mv[k] = u, meas, x
        buf[k % (delay + 1)] = x - 50.0
        w = buf[(k + 1) % (delay + 1)]
        y2 = a * y2 + (1 - a) * w
        y = y2 if process == "fopdt" else a * y + (1 - a) * y2
    mv = mv + mv_noise * rng.standard_normal(n)
    return Loop(pv=pv[skip:], op=op[skip:], mv=mv[skip:], ts=1.0, name=f"{kind}-{process}")


CASES = [(kind, S, J, proc) for kind in ("kano", "choudhury", "he")
         for S, J in ((3.0, 1.0), (6.0, 5.0)) for proc in ("fopdt", "second_order")]


@pytest.mark.parametrize("case", CASES, ids=[f"{c[0]}-S{c[1]}-J{c[2]}-{c[3]}" for c in CASES])
def test_band_and_jump_from_op_and_mv_mid_record(case):
    kind, S, J, proc = case
    loop = _loop(kind, S, J, proc)
    fit = identify_valve(loop.op, loop.mv, split=make_split(loop.n))
    assert fit.usable and fit.reversals >= 2, fit
    assert abs(fit.S - S) <= 0.05 * S, fit
    assert abs(fit.J - J) <= 0.2 * J, fit


def test_reads_the_fit_part_only():
    loop = _loop("kano", 4.0, 2.0, "fopdt")
    split = make_split(loop.n)
    mv = loop.mv.copy()
    mv[split.fit_stop:] = 50.0 + np.random.default_rng(1).standard_normal(loop.n - split.fit_stop)
    a = identify_valve(loop.op, loop.mv, split=split)
    b = identify_valve(loop.op, mv, split=split)
    assert (a.S, a.J) == (b.S, b.J)


def test_a_noisy_position_reads_nothing():
    loop = _loop("kano", 4.0, 2.0, "fopdt", mv_noise=0.05)
    fit = identify_valve(loop.op, loop.mv)
    assert not fit.usable and not np.isfinite(fit.S)


def test_shapes_are_checked():
    with pytest.raises(InputError):
        identify_valve(np.zeros(10), np.zeros(11))


@pytest.mark.parametrize("kind", ["kano", "he"])
def test_diagnose_reports_the_valve_reading_where_mv_is_given(kind):
    # the PV-OP ellipse reads this loop's band short (PV lags the valve);
    # the report's S and J come from MV
    S, J = 5.0, 3.0
    loop = _loop(kind, S, J, "second_order", seed=3)
    d = diagnose(loop, DiagnoseConfig(compensation=False))
    assert d.S_source == "mv_reversals" and d.J_source == "mv_reversals", (d.S_source, d.J_source)
    assert abs(d.S - S) <= 0.05 * S and abs(d.J - J) <= 0.2 * J, (d.S, d.J)

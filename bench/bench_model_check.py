"""The model check (and Hammerstein identification) on real ISDB loops, and its speed.

Prints per ISDB loop what the report carries (engine.diagnose): label, samples,
S and where it comes from, baseline NRMSE, final NRMSE, J, the time of the whole
report, and the findings (cause, gain, evidence, extension); then the time of
identification + model check on 20,000-sample simulated loops (budget: the
whole report has 0.25 s per such loop; the model check aims at <= 0.08 s);
then the slip jump J identified on engine.simulate loops (issue 4: within 40 %
of the truth for J >= 1).

Run: ``.venv/bin/python bench/bench_model_check.py``; ``--isdb`` for the ISDB table
alone in the README's form (:func:`isdb_table`: findings' sentences, the "does not
explain" sentence, agreement with the database's named cause); ``--s-sweep`` for the
reported S against the ellipse/cluster S (:func:`s_sweep`); with ``--j-sweep`` (add
``--no-check`` to skip the model check) only the blind J set of constant-setpoint,
limit-cycle-only loops (:func:`j_sweep`, 160 cases); ``--held-out`` for the
hidden-cause cases of tests/engine/test_model_check.py on seeds the tests do not
use (:func:`held_out`).
"""

from __future__ import annotations

import dataclasses
import pathlib
import statistics
import sys
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from engine.identify import identify_hammerstein  # noqa: E402
from engine.model_check import check_model  # noqa: E402
from engine.split import make_split  # noqa: E402
from engine.types import Loop  # noqa: E402


def _timed(fn, *args, **kw):
    t0, c0 = time.perf_counter(), time.process_time()
    out = fn(*args, **kw)
    return out, time.perf_counter() - t0, time.process_time() - c0


def isdb() -> None:
    """The model check as the report carries it (engine.diagnose) on the ISDB loops."""
    from bench_isdb import isdb_loops

    from engine.diagnose import diagnose

    print(f"{'loop':8s} {'label':14s} {'n':>6s} {'S':>7s} {'from':16s} {'base':>6s} {'final':>6s} {'J':>6s} "
          f"{'ms':>6s}  findings (cause validation gain / test gain)")
    for name, loop, label in isdb_loops():
        diagnose(loop)  # warm-up: the first call of a kernel variant compiles or loads it
        d, wall, _ = _timed(diagnose, loop)
        mc = d.model_check
        if mc is None:
            print(f"{name:8s} {label[:14]:14s} {loop.n:6d} no model check ({d.reason})")
            continue
        finds = ", ".join(f"{f.cause} {f.gain_validation:.2f} / {f.gain:.2f}" for f in mc.findings) or "-"
        print(f"{name:8s} {label[:14]:14s} {loop.n:6d} {d.S:7.3g} {d.S_source:16s} {mc.baseline.nrmse:6.2f} "
              f"{mc.final.nrmse:6.2f} {d.J:6.3g} {1000 * wall:6.0f}  {finds}")
        for f in mc.findings:
            print(f"{'':10s}- {f.cause}: {f.evidence}; {f.extension}")
        if mc.unexplained:
            print(f"{'':10s}- {mc.unexplained}")


#: What the database says of a loop's cause where it names one (Jelali & Huang 2010, the
#: ISDB's descriptions), the findings that agree with it and those that contradict it.
#: A dead zone is a band without a slip (the baseline's J = 0 valve); an analyser
#: loop's PV is held between analyser updates (read as an archive's hold or a lattice).
ISDB_CAUSES = {
    "PAP7": ("external disturbance", {"external_disturbance"},
             {"slip_jump", "stiction_drift", "valve_nonlinearity", "integrating_process"}),
    "PAP4": ("dead zone", set(), {"slip_jump", "stiction_drift", "external_disturbance"}),
    "CHEM13": ("analyser loop", {"historian_compression", "quantization"},
               {"slip_jump", "stiction_drift", "valve_nonlinearity", "external_disturbance"}),
}


def _agreement(name: str, causes: set[str], unexplained: str) -> str:
    """Whether the check's findings agree with the database's named cause (ISDB_CAUSES)."""
    if name not in ISDB_CAUSES:
        return ""
    named, agree, contradict = ISDB_CAUSES[name]
    if causes & contradict:
        return f"{named}: disagrees ({', '.join(sorted(causes & contradict))})"
    if causes & agree or (not agree and not causes):
        return f"{named}: agrees" + (" (no valve cause beyond the band)" if not agree else "")
    return f"{named}: no claim" + (" (model does not explain the loop)" if unexplained else "")


def isdb_table() -> None:
    """Deliverable 5 of issue 16: per ISDB loop the final test NRMSE, every finding's
    sentence, the "does not explain" sentence, and agreement with the database's cause."""
    from bench_isdb import isdb_loops

    from engine.diagnose import diagnose

    print("| loop | label | S (source) | baseline | final | findings (validation / test gain) | database's cause |")
    print("|---|---|---|---|---|---|---|")
    notes = []
    for name, loop, label in isdb_loops():
        d = diagnose(loop)
        mc = d.model_check
        if mc is None:
            print(f"| {name} | {label} | - | - | - | no model check ({d.reason}) | - |")
            continue
        causes = {f.cause for f in mc.findings}
        finds = ", ".join(f"{f.cause} {f.gain_validation:.2f} / {f.gain:.2f}" for f in mc.findings) or "-"
        print(f"| {name} | {label} | {d.S:.3g} ({d.S_source}) | {mc.baseline.nrmse:.2f} | {mc.final.nrmse:.2f} | {finds} | "
              f"{_agreement(name, causes, mc.unexplained) or '-'} |")
        notes += [f"- {name} {f.cause}: {f.evidence}; {f.extension}" for f in mc.findings]
        if mc.unexplained:
            notes.append(f"- {name}: {mc.unexplained}")
    print("\n".join(notes))


def speed(n: int = 20000, repeats: int = 5) -> None:
    from engine.simulate import PI, simulate_loop, thesis_process
    from engine.valves import Choudhury

    print(f"\nspeed on {n}-sample simulated loops (thesis process, PI 0.15/1, Choudhury valve)")
    for S, J in ((6.0, 4.0), (4.0, 2.0)):
        sim = simulate_loop(thesis_process(), PI(0.15, 1.0, 1.0), Choudhury(S, J), n,
                            sp=1.0, noise_var=1e-4, rng=1)
        loop = sim.to_loop(name="sim", with_mv=False)
        check_model(loop, S)  # compile / warm caches
        identify_hammerstein(loop.op, loop.pv, loop.ts, S0=S, split=make_split(loop.n))
        t_mc, t_id, c_mc, c_id = [], [], [], []
        for _ in range(repeats):
            mc, w, c = _timed(check_model, loop, S)
            t_mc.append(w)
            c_mc.append(c)
            fit, w, c = _timed(identify_hammerstein, loop.op, loop.pv, loop.ts, S0=S, split=make_split(loop.n))
            t_id.append(w)
            c_id.append(c)
        tot = [a + b for a, b in zip(c_mc, c_id, strict=True)]
        print(f"  S={S:g} J={J:g}: decimation {mc.decimation}, findings "
              f"{[f.cause for f in mc.findings] or '-'}, model-check J {mc.J:.2f}, "
              f"identified J {fit.J:.2f}")
        # the minimum over repeats is the least disturbed by other work on the machine
        print(f"    model check  cpu min {1000 * min(c_mc):6.1f} ms  median "
              f"{1000 * statistics.median(c_mc):6.1f} ms  (wall median {1000 * statistics.median(t_mc):6.1f})")
        print(f"    identify     cpu min {1000 * min(c_id):6.1f} ms  median "
              f"{1000 * statistics.median(c_id):6.1f} ms  (wall median {1000 * statistics.median(t_id):6.1f})")
        print(f"    both         cpu min {1000 * min(tot):6.1f} ms  median {1000 * statistics.median(tot):6.1f} ms "
              f"(of the 250 ms report budget; model check aim <= 80 ms)")


def j_accuracy(n: int = 4000) -> None:
    from engine.simulate import PI, fopdt, simulate_loop, thesis_process
    from engine.valves import Choudhury

    cases = [
        ("thesis", thesis_process(), PI(0.15, 1.0, 1.0)),
        ("fopdt K1.5 tau8 th3", fopdt(1.5, 8.0, 3.0), PI(0.4, 10.0, 1.0)),
        ("fopdt K0.8 tau20 th5", fopdt(0.8, 20.0, 5.0), PI(0.5, 20.0, 1.0)),
        ("fopdt K2 tau15 th4", fopdt(2.0, 15.0, 4.0), PI(0.3, 15.0, 1.0)),
    ]
    rng = np.random.default_rng(2)
    steps = np.repeat(rng.uniform(-2.0, 2.0, n // 200 + 1), 200)[:n]
    print(f"\nslip jump J identified on {n}-sample engine.simulate loops (Choudhury valve, noise var 1e-3, "
          "S0 = 1.05 S)")
    print(f"  {'process':22s} {'S':>4s} {'J':>4s}  {'sp steps: J':>12s} {'err':>6s}  {'sp const: J':>12s} {'err':>6s}")
    errs = {"steps": [], "const": []}
    for name, proc, pi in cases:
        for S, J in ((6.0, 4.0), (4.0, 2.0), (5.0, 1.0), (3.0, 3.0)):
            row = []
            for key, sp in (("steps", steps), ("const", 1.0)):
                sim = simulate_loop(proc, pi, Choudhury(S, J), n, sp=sp, noise_var=1e-3, rng=1)
                fit = identify_hammerstein(sim.op, sim.pv, 1.0, S0=1.05 * S, split=make_split(sim.op.size))
                e = (fit.J - J) / J
                errs[key].append(abs(e))
                row.append(f"{fit.J:12.2f} {100 * e:+5.0f}%")
            print(f"  {name:22s} {S:4g} {J:4g}  {row[0]}  {row[1]}")
    for key, e in errs.items():
        print(f"  sp {key}: within 40 % on {sum(x <= 0.4 for x in e)}/{len(e)}, median |err| "
              f"{100 * statistics.median(e):.0f} %, max {100 * max(e):.0f} %")


def j_sweep(n: int = 5000, with_check: bool = True, skip: int = 0) -> None:
    """Blind set for J on constant-setpoint, limit-cycle-only loops (issue 4).

    Choudhury and Kano valves, four processes, PI tunings that limit-cycle,
    noise var 1e-3 and 0.01, five (S, J), two seeds; the prior band S0 is the
    truth times a factor drawn in [0.9, 1.1] per case (a quantify estimate
    is never exact). Prints the J of identify_hammerstein (and of the model
    check, which the report carries) per case and the share within 40 %.
    ``skip``: samples of the simulation dropped before the record starts. With
    0 the record holds the loop's start-up from rest (the valve's start state
    is then the identification's own); a historian window starts mid-cycle
    with the valve in a state the record does not show (``--skip 300``).
    """
    from engine.simulate import PI, DiscreteProcess, fopdt, simulate_loop, thesis_process
    from engine.valves import Choudhury, Kano

    procs = [
        ("thesis", thesis_process(), PI(0.15, 1.0, 1.0)),
        ("fopdt K1 tau10 th2", fopdt(1.0, 10.0, 2.0), PI(0.5, 10.0, 1.0)),
        ("fopdt K1.5 tau20 th4", fopdt(1.5, 20.0, 4.0), PI(0.3, 20.0, 1.0)),
        ("2nd order 0.8^2 d2", DiscreteProcess((0.02, 0.018), (1.0, -1.6, 0.64), 2, 1.0),
         PI(0.4, 10.0, 1.0)),
    ]
    valves = [("choudhury", Choudhury), ("kano", Kano)]
    SJ = ((4.0, 2.0), (6.0, 4.0), (8.0, 8.0), (10.0, 5.0), (5.0, 3.0))
    rng = np.random.default_rng(12345)
    print(f"\nJ sweep: {n}-sample constant-setpoint loops (limit cycle only), S0 = S x U(0.9, 1.1), "
          + (f"first {skip} samples dropped (a mid-record window)" if skip else "from the start-up"))
    print(f"  {'process':22s} {'valve':9s} {'noise':>6s} {'S':>3s} {'J':>3s} {'seed':>4s} {'S0':>5s} "
          f"{'opstd':>5s} {'J id':>6s} {'err':>5s} {'J mc':>6s} {'err':>5s}")
    e_id, e_mc, t_id = [], [], []
    for pname, proc, pi in procs:
        for vname, V in valves:
            for noise in (1e-3, 0.01):
                for S, J in SJ:
                    for seed in (1, 2):
                        f0 = float(rng.uniform(0.9, 1.1))
                        sim = simulate_loop(proc, pi, V(S, J), n + skip, sp=1.0, noise_var=noise, rng=seed)
                        if skip:
                            sim = dataclasses.replace(sim, **{k: getattr(sim, k)[skip:] for k in
                                                              ("t", "sp", "pv", "op", "mv")})
                        fit, _, c = _timed(identify_hammerstein, sim.op, sim.pv, 1.0, S0=f0 * S,
                                           split=make_split(sim.op.size))
                        t_id.append(c)
                        e = (fit.J - J) / J
                        e_id.append(abs(e))
                        mc_txt = ""
                        if with_check:
                            mc = check_model(sim.to_loop(name="sweep", with_mv=False), f0 * S)
                            em = (mc.J - J) / J
                            e_mc.append(abs(em))
                            mc_txt = f"{mc.J:6.2f} {100 * em:+4.0f}%"
                        print(f"  {pname:22s} {vname:9s} {noise:6g} {S:3g} {J:3g} {seed:4d} {f0 * S:5.2f} "
                              f"{np.std(sim.op):5.2f} {fit.J:6.2f} {100 * e:+4.0f}% {mc_txt}")
    for key, e in (("identify", e_id), ("model check", e_mc)):
        if e:
            print(f"  {key}: within 40 % on {sum(x <= 0.4 for x in e)}/{len(e)}, median |err| "
                  f"{100 * statistics.median(e):.0f} %, max {100 * max(e):.0f} %")
    print(f"  identify cpu median {1000 * statistics.median(t_id):.0f} ms per {n}-sample loop")


def s_sweep(n: int = 4000) -> None:
    """The reported S against the ellipse/cluster S (issue 4: identification refines S).

    Thesis Tables 4.5/4.6 loops (2500 samples, no MV) and 60 slow loops: two
    FOPDTs and a second-order process, Choudhury and Kano valves, five (S, J),
    noise var 1e-3 and 0.01, no MV. Prints per loop the ellipse/cluster S
    (thesis 4.5), the reported S and its source, and the error summaries.
    """
    from engine.diagnose import DiagnoseConfig, diagnose
    from engine.simulate import PI, DiscreteProcess, fopdt, simulate_loop, thesis_process
    from engine.valves import Choudhury, Kano

    fast = DiagnoseConfig(model_check=False, compensation=False)
    cases = [(f"thesis S{S}J{J}", thesis_process(), PI(0.15, 1.0, 1.0), Choudhury(S, J), 0.0, S, 2500)
             for S, J in ((10.0, 5.0), (10.0, 8.0), (12.0, 4.0), (1.0, 1.0), (8.0, 8.0))]
    cases += [(f"thesis S6J4 var{v}", thesis_process(), PI(0.15, 1.0, 1.0), Kano(6.0, 4.0), v, 6.0, 2500)
              for v in (0.05, 0.1, 0.2, 0.4, 0.5)]
    procs = [("fopdt K1 tau10 th2", fopdt(1.0, 10.0, 2.0), PI(0.5, 10.0, 1.0)),
             ("fopdt K1.5 tau20 th4", fopdt(1.5, 20.0, 4.0), PI(0.3, 20.0, 1.0)),
             ("2nd order 0.8^2 d2", DiscreteProcess((0.02, 0.018), (1.0, -1.6, 0.64), 2, 1.0),
              PI(0.4, 10.0, 1.0))]
    for pname, proc, pi in procs:
        for V in (Choudhury, Kano):
            for S, J in ((4.0, 2.0), (6.0, 4.0), (8.0, 8.0), (10.0, 5.0), (5.0, 3.0)):
                for v in (1e-3, 0.01):
                    cases.append((f"{pname} {V.__name__} S{S:g}J{J:g} var{v:g}", proc, pi, V(S, J), v, S, n))
    print("\nS: ellipse/cluster (thesis 4.5) against the reported S (refined by identification)")
    groups: dict[str, list[tuple[float, float]]] = {"thesis": [], "slow": []}
    for name, proc, pi, valve, v, S, m in cases:
        sim = simulate_loop(proc, pi, valve, m + 200, noise_var=v, rng=3)
        loop = Loop(pv=sim.pv[200:], op=sim.op[200:], sp=sim.sp[200:], ts=1.0, name=name)
        d = diagnose(loop, fast)
        q = float(getattr(d.quantification, "S", np.nan))
        e_q, e_r = 100 * (q - S) / S, 100 * (d.S - S) / S
        groups["thesis" if name.startswith("thesis") else "slow"].append((abs(e_q), abs(e_r)))
        print(f"  {name:40s} {d.verdict:12s} ellipse/cluster {q:6.2f} ({e_q:+5.1f} %)  reported {d.S:6.2f} "
              f"({e_r:+5.1f} %) from {d.S_source or '-'}  J {d.J:5.2f}")
    for key, rows in groups.items():
        eq = [a for a, _ in rows]
        er = [b for _, b in rows]
        print(f"  {key}: {len(rows)} loops; median |err| ellipse/cluster {statistics.median(eq):.1f} % -> reported "
              f"{statistics.median(er):.1f} %; within 10 %: {sum(x <= 10 for x in eq)} -> {sum(x <= 10 for x in er)}; "
              f"within 20 %: {sum(x <= 20 for x in eq)} -> {sum(x <= 20 for x in er)}")


def held_out(offsets: tuple[int, ...] = (100, 200)) -> None:
    """The seven hidden causes and the clean loops of the model-check tests, other seeds.

    Every case of ``tests.engine.test_model_check.HIDDEN`` (one effect hidden in
    a simulated loop without MV) and ``CLEAN`` (nothing hidden) rerun with its
    seed shifted by each offset: the hidden cause must be the top finding with
    gain > 0.05, a clean loop must give no finding. Prints the misses and the
    tally per cause.
    """
    from tests.engine.test_model_check import CLEAN, HIDDEN, _loop

    hits: dict[str, list[bool]] = {}
    print(f"\nheld-out seeds (+{', +'.join(map(str, offsets))}) of the model-check test cases")
    for cause, kw in HIDDEN:
        for off in offsets:
            k = dict(kw)
            k["seed"] = k.get("seed", 0) + off
            S_given = k.pop("S_given", k.get("S", 4.0))
            mc = check_model(_loop(**k), S_given)
            top = mc.findings[0] if mc.findings else None
            ok = top is not None and top.cause == cause and top.gain > 0.05
            hits.setdefault(cause, []).append(ok)
            if not ok:
                print(f"  miss {cause:22s} {k} baseline {mc.baseline.nrmse:.3f} found "
                      f"{[(f.cause, round(f.gain, 3)) for f in mc.findings]}")
    clean = []
    for kw in CLEAN:
        for off in offsets:
            k = dict(kw)
            k["seed"] = k.get("seed", 0) + off
            mc = check_model(_loop(**k), k.get("S", 4.0))
            clean.append(not mc.findings)
            if mc.findings:
                print(f"  clean loop with a finding {k}: {[(f.cause, round(f.gain, 3)) for f in mc.findings]}")
    print("  top finding right: " + ", ".join(f"{c} {sum(v)}/{len(v)}" for c, v in hits.items())
          + f"; clean loops without a finding {sum(clean)}/{len(clean)}")


if __name__ == "__main__":
    if "--isdb" in sys.argv:
        isdb_table()
    elif "--held-out" in sys.argv:
        held_out()
    elif "--s-sweep" in sys.argv:
        s_sweep()
    elif "--j-sweep" in sys.argv:
        skip = int(sys.argv[sys.argv.index("--skip") + 1]) if "--skip" in sys.argv else 0
        j_sweep(with_check="--no-check" not in sys.argv, skip=skip)
    else:
        isdb()
        speed()
        j_accuracy()

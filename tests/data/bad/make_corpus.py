"""Regenerate the committed bad-input corpus (run from the repo root).

``python tests/data/bad/make_corpus.py`` rewrites the small files next to this
script; the expected outcome of each is in ``manifest.json``. The two large
cases (a 10 MB single line, 10,000 columns) are generated at test time by
``tests/app/test_bad_inputs.py`` instead of being committed.
"""

from __future__ import annotations

import pathlib

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
N = 600


def _signals(seed: int, n: int = N) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    k = np.arange(n)
    op = 50 + 10 * np.sin(2 * np.pi * k / 60) + rng.normal(0, 0.3, n)
    pv = 40 + 8 * np.sin(2 * np.pi * (k - 5) / 60) + rng.normal(0, 0.3, n)
    sp = np.full(n, 40.0)
    return sp, pv, op


def _wide(sp, pv, op, sep=",", dec=".", fmt="{:.4f}") -> str:
    lines = [sep.join(["t", "sp", "pv", "op"])]
    for i in range(len(pv)):
        cells = [str(i)] + [fmt.format(v).replace(".", dec) for v in (sp[i], pv[i], op[i])]
        lines.append(sep.join(cells))
    return "\n".join(lines) + "\n"


def main() -> None:
    sp, pv, op = _signals(1)
    (HERE / "empty.csv").write_bytes(b"")
    (HERE / "header_only.csv").write_text("t,sp,pv,op\n")
    rng = np.random.default_rng(7)
    (HERE / "binary.csv").write_bytes(bytes(rng.integers(0, 256, 4096, dtype=np.uint8)))
    (HERE / "semicolon.csv").write_text(_wide(sp, pv, op, sep=";"))
    (HERE / "decimal_comma.csv").write_text(_wide(sp, pv, op, sep=";", dec=","))
    (HERE / "space_delimited.csv").write_text(_wide(sp, pv, op, sep=" "))
    (HERE / "bom.csv").write_bytes(b"\xef\xbb\xbf" + _wide(sp, pv, op).encode())
    body = _wide(sp, pv, op).splitlines()
    latin = ["t,sp,pv,op,Temp \xb0C Kessel \xc4"] + [ln + ",20.5" for ln in body[1:]]
    (HERE / "latin1.csv").write_bytes(("\n".join(latin) + "\n").encode("latin-1"))
    mixed = body[:]
    for i in (10, 50, 51, 300):
        c = mixed[i].split(",")
        c[2] = ["abc", "12.3.4", "n/a", "--"][i % 4]
        mixed[i] = ",".join(c)
    (HERE / "mixed_types.csv").write_text("\n".join(mixed) + "\n")
    naninf = body[:]
    for i, tok in ((20, "NaN"), (21, "nan"), (100, "inf"), (200, "-inf"), (201, "")):
        c = naninf[i].split(",")
        c[3 if i % 2 else 2] = tok
        naninf[i] = ",".join(c)
    (HERE / "nan_inf.csv").write_text("\n".join(naninf) + "\n")
    rows = body[1:]
    order = np.random.default_rng(3).permutation(len(rows))
    shuffled = [rows[i] for i in order] + rows[100:110]  # unsorted, and 10 duplicate time stamps
    (HERE / "duplicate_unsorted.csv").write_text("\n".join([body[0], *shuffled]) + "\n")
    (HERE / "one_sample.csv").write_text("t,sp,pv,op\n0,40,40.1,50\n")
    const = ["t,sp,pv,op"] + [f"{i},40,40.0,50.0" for i in range(N)]
    (HERE / "constant.csv").write_text("\n".join(const) + "\n")
    only_pv = ["t,pv"] + [f"{i},{pv[i]:.4f}" for i in range(N)]
    (HERE / "only_pv.csv").write_text("\n".join(only_pv) + "\n")
    sp2, pv2, op2 = _signals(2)
    multi = ["timestamp,FIC101.SP,FIC101.PV,FIC101.OP,FIC101.POS,LIC7.PV,TIC3.SP,TIC3.PV,TIC3.OP"]
    t0 = np.datetime64("2026-03-01T00:00:00")
    for i in range(N):
        ts = str(t0 + np.timedelta64(5 * i, "s")) + "Z"
        multi.append(f"{ts},{sp[i]:.4f},{pv[i]:.4f},{op[i]:.4f},{op[i] - 0.5:.4f},{pv2[i]:.4f},"
                     f"{sp2[i]:.4f},{pv2[i]:.4f},{op2[i]:.4f}")
    (HERE / "multi_loop_only_pv.csv").write_text("\n".join(multi) + "\n")
    states = body[:]
    for i, s in ((30, "I/O Timeout"), (31, "I/O Timeout"), (150, "Bad"), (400, "Shutdown"), (401, "Calc Failed")):
        c = states[i].split(",")
        c[2] = s
        states[i] = ",".join(c)
    (HERE / "digital_state.csv").write_text("\n".join(states) + "\n")
    long = ["timestamp,tag,value,quality"]
    for i in range(N):
        stamp = f"{(i // 3600):02d}:{(i // 60) % 60:02d}:{i % 60:02d}"
        for tag, v in (("PC9.PV", pv[i]), ("PC9.OP", op[i])):
            val, q = f"{v:.4f}", "Good"
            if tag == "PC9.PV" and i in (77, 78):
                val, q = "I/O Timeout", "Bad"
            if tag == "PC9.OP" and i == 99:
                q = "Bad"
            long.append(f"01-Mar-2026 {stamp}.000,{tag},{val},{q}")
    (HERE / "long_states.csv").write_text("\n".join(long) + "\n")
    # Issue 20: a few rows that span 20 M s (over LOOPSCOPE_MAX_LOOP_SAMPLES at 1 s), and a
    # long-format loop with a 9 h hole (over LOOPSCOPE_MAX_INTERP_GAP_S: it stays a gap).
    sparse = body[:201] + [f"20000000,{sp[0]:.4f},{pv[0]:.4f},{op[0]:.4f}"]
    (HERE / "sparse_span.csv").write_text("\n".join(sparse) + "\n")
    hole = ["timestamp,tag,value"]
    for i in [*range(300), *range(300 + 9 * 3600, 600 + 9 * 3600)]:
        k = i % N
        for tag, v in (("LH1.PV", pv[k]), ("LH1.OP", op[k])):
            hole.append(f"{i},{tag},{v:.4f}")
    (HERE / "long_hole.csv").write_text("\n".join(hole) + "\n")


if __name__ == "__main__":
    main()

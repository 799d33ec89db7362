"""The sticky loops of the test family a seed offset misses: verdict, P(stiction) and the votes.

Development use only (issue 17, det17): ``--seed-offset`` must be one of the development
offsets (11000, 12000, 13000; the others are the lead's test figures). Prints one line per
missed sticky loop (class, process, valve, loop type, oscillating, verdict, P) and its
evidence rows that did not say n/a; ``--all`` prints every loop, ``--healthy`` the healthy
ones called stiction or inconclusive too; ``--json FILE`` writes every loop's rows.

Run: ``.venv/bin/python bench/missed_sticky.py --seed-offset 13000 [--classes h_model_check]``
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from engine.diagnose import diagnose  # noqa: E402
from evaluation.family import family  # noqa: E402

DEVELOPMENT_OFFSETS = (11000, 12000, 13000)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed-offset", type=int, required=True, choices=DEVELOPMENT_OFFSETS)
    ap.add_argument("--classes", help="comma-separated classes (default: all)")
    ap.add_argument("--all", action="store_true", help="print every loop, not only the misses")
    ap.add_argument("--healthy", action="store_true", help="also print healthy loops not cleared")
    ap.add_argument("--json", help="write every loop's verdict and rows here")
    args = ap.parse_args(argv)
    out = []
    for c in family(args.classes.split(",") if args.classes else None, None, args.seed_offset):
        tr, loop = c.truth, c.loop
        d = diagnose(loop)
        rows = [(e.test, e.says, round(float(e.value), 3), e.reason) for e in d.evidence]
        rec = dict(name=c.name, cls=c.cls, label=tr["label"], process=tr.get("process", ""),
                   valve=tr.get("valve", ""), effect=tr.get("effect", ""), loop_type=loop.loop_type,
                   oscillating=bool(d.oscillation is not None and d.oscillation.detected),
                   verdict=d.verdict, p=float(d.probability), reason=d.reason, rows=rows)
        out.append(rec)
        miss = (tr["label"] == "sticky" and d.verdict != "stiction") or (
            args.healthy and tr["label"] == "healthy" and d.verdict != "no_stiction")
        if args.all or miss:
            print(f"{c.name:24s} {tr['label']:8s} {rec['process']:13s} {rec['valve']:10s} {rec['effect']:22s} "
                  f"{loop.loop_type:6s} osc={int(rec['oscillating'])} {d.verdict:13s} P={d.probability:.2f}")
            for t, s, v, why in rows:
                if s != "n/a":
                    print(f"      {t:20s} {s:12s} {v:8.3g}  {why[:150]}")
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(out))


if __name__ == "__main__":
    main()

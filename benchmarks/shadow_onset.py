"""When in a phase the policy starts to agree with the expert: `germ eval --shadow` CSVs by time since onset.

    python benchmarks/shadow_onset.py --eval runs/v48/shadow_1m --eval runs/v48/shadow_2m \
        [--family stop --phase intercept --field vy --window 0.6 --windows 9]

`germ eval --shadow` rates each field over a whole phase. This splits one phase into windows of
time since it began (the tick the expert switched to it) and, per window, counts the ticks the
expert moves the field, how often the policy moves it at all, and how often the same way. It
also tabulates the two signs on each phase's first tick. A decision the images cannot support
yet (stop's first sidestep, on the tick the search turn finds the ball) shows as a policy that
moves on every first tick but the same way only at chance, or always to one side.
Last line: one JSON object of the figures.
"""
from __future__ import annotations

import argparse
import json
from collections import Counter
from pathlib import Path

import numpy as np

from germ_policy import shadow

SIGN = {-1: "-", 0: "0", 1: "+"}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--eval", action="append", required=True, help="a `germ eval --shadow` output folder (repeatable)")
    ap.add_argument("--family", default="stop")
    ap.add_argument("--phase", default="intercept", help="the expert's phase (Expert.phase)")
    ap.add_argument("--field", default="vy", choices=shadow.VELOCITIES)
    ap.add_argument("--window", type=float, default=0.6, help="seconds per window")
    ap.add_argument("--windows", type=int, default=9, help="the last window takes every later tick")
    ap.add_argument("--hz", type=float, default=5.0, help="decision rate the episodes ran at")
    a = ap.parse_args()
    if a.window <= 0 or a.windows < 1:
        ap.error("--window must be > 0 and --windows >= 1")
    ticks = max(1, round(a.window * a.hz))
    files = sorted(f for d in a.eval for f in Path(d, "shadow").glob(f"*_{a.family}_*.csv"))
    if not files:
        raise SystemExit(f"no {a.family} episodes under {[str(Path(d, 'shadow')) for d in a.eval]}: "
                         "run `germ eval --shadow` first")
    sums = {k: np.zeros(a.windows, dtype=int) for k in ("moving", "policy_moves", "same_way")}
    first: Counter = Counter()
    for f in files:
        _, phases, policy, expert = shadow.read_csv(f)
        s = shadow.onset_sums(phases, policy, expert, a.phase, a.field, ticks, a.windows)
        for k in sums:
            sums[k] += s[k]
        first.update(s["first"])
    if not first:
        raise SystemExit(f"no tick of phase {a.phase!r} in {len(files)} {a.family} episodes")

    def pct(x, n):
        return 100.0 * x / n if n else float("nan")
    step = ticks / a.hz
    print(f"{a.family}, phase {a.phase}, {a.field}: {len(files)} episodes, {sum(first.values())} onsets")
    print(f"{'since onset (s)':>16} | {'expert moves':>12} | {'policy moves':>12} | {'same way':>8}")
    for w in range(a.windows):
        span = f"{w * step:.1f}-{(w + 1) * step:.1f}" if w < a.windows - 1 else f">= {w * step:.1f}"
        n = sums["moving"][w]
        print(f"{span:>16} | {n:>12d} | {pct(sums['policy_moves'][w], n):>11.0f}% | {pct(sums['same_way'][w], n):>7.0f}%")
    print("\nfirst tick of the phase, policy sign (rows) by expert sign (columns):")
    print("        " + "".join(f"{'expert ' + SIGN[e]:>10}" for e in (-1, 0, 1)))
    for p in (-1, 0, 1):
        print(f"policy {SIGN[p]}" + "".join(f"{first[(p, e)]:>10d}" for e in (-1, 0, 1)))
    onsets = sum(first.values())
    expert_moves = sum(v for (p, e), v in first.items() if e)
    later = slice(1, None)
    print(json.dumps({
        "episodes": len(files), "onsets": onsets,
        "first_window_same_way_pct": round(pct(sums["same_way"][0], sums["moving"][0]), 1),
        "first_window_policy_moves_pct": round(pct(sums["policy_moves"][0], sums["moving"][0]), 1),
        "later_same_way_pct": round(pct(sums["same_way"][later].sum(), sums["moving"][later].sum()), 1),
        "later_policy_moves_pct": round(pct(sums["policy_moves"][later].sum(), sums["moving"][later].sum()), 1),
        "first_tick_same_way_pct": round(pct(sum(v for (p, e), v in first.items() if e and p == e), expert_moves), 1),
        "first_tick_policy_positive_pct": round(pct(sum(v for (p, _), v in first.items() if p > 0), onsets), 1),
        "first_tick_expert_positive_pct": round(pct(sum(v for (_, e), v in first.items() if e > 0), onsets), 1)}))


if __name__ == "__main__":
    main()

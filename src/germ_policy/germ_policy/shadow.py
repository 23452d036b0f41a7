"""The policy beside the privileged expert on the policy's own trajectory (`germ eval --shadow`).

At every decision of a closed-loop episode the expert also decides, on the true state, what it
would command here; the policy's command is the one executed.  Offline figures (how often the
greedy bins match the expert's on held-out demonstrations, benchmarks/expert_bin_match.py)
score the policy on the expert's states; this scores it on the states it drives itself into,
where its errors compound.  Figures are per velocity field and per expert phase (``Expert.phase``:
search, walk, intercept, brace, ...), so a family's failures can be traced to the decision that
goes wrong: for example stop's sidestep (the expert ``intercept``s sideways, the policy stands).

Stats are plain sums (``tick_stats`` per episode, ``merge`` across episodes), so per-family
figures are exact over any set of episodes and the workers' results can be merged in any order.
"""
from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from low_level_ctrl.command_space import FIELDS, INDEX

VELOCITIES = ("vx", "vy", "wz")
# Below these the field counts as "not moving" (m/s, m/s, rad/s): the expert's small corrections
# (face_tol's turns, pure pursuit's drift) are not decisions a policy should be held to.
MOVING = {"vx": 0.05, "vy": 0.05, "wz": 0.1}
# A policy value within this of the expert's counts as agreeing (about a speed word's step).
TOLERANCE = {"vx": 0.1, "vy": 0.1, "wz": 0.25}
_SUMS = ("n", "moving", "same_way", "still", "held", "within", "abs_err", "sp", "se", "spp", "see", "spe")


def tick_stats(phases: list[str], policy: np.ndarray, expert: np.ndarray) -> dict:
    """Sums over one episode's ticks: ``{phase or "all": {field: {sum name: value}}}``.

    ``policy`` and ``expert`` are [T, 12] commands, ``phases`` the expert's phase at each tick.
    """
    policy, expert = np.asarray(policy, dtype=np.float64), np.asarray(expert, dtype=np.float64)
    if policy.shape != expert.shape or policy.ndim != 2 or policy.shape[1] != len(FIELDS) or len(phases) != len(policy):
        raise ValueError(f"shadow: policy {policy.shape}, expert {expert.shape} and {len(phases)} phases disagree")
    out: dict = {}
    groups = {"all": np.ones(len(phases), dtype=bool)}
    for ph in dict.fromkeys(phases):
        groups[ph] = np.array([p == ph for p in phases], dtype=bool)
    for name, m in groups.items():
        out[name] = {}
        for f in VELOCITIES:
            p, e = policy[m, INDEX[f]], expert[m, INDEX[f]]
            e_moves, p_moves = np.abs(e) > MOVING[f], np.abs(p) > MOVING[f]
            out[name][f] = {
                "n": int(m.sum()), "moving": int(e_moves.sum()),
                "same_way": int((e_moves & p_moves & (np.sign(p) == np.sign(e))).sum()),
                "still": int((~e_moves).sum()), "held": int((~e_moves & ~p_moves).sum()),
                "within": int((np.abs(p - e) <= TOLERANCE[f]).sum()), "abs_err": float(np.abs(p - e).sum()),
                "sp": float(p.sum()), "se": float(e.sum()), "spp": float((p * p).sum()),
                "see": float((e * e).sum()), "spe": float((p * e).sum())}
        t = policy[m, INDEX["terminate"]] > 0.5, expert[m, INDEX["terminate"]] > 0.5
        out[name]["terminate"] = {"n": int(m.sum()), "expert_ends": int(t[1].sum()),
                                  "agree": int((t[0] == t[1]).sum())}
    return out


def merge(stats: list[dict]) -> dict:
    """The sums of several episodes' ``tick_stats``."""
    out: dict = {}
    for s in stats:
        for ph, fields in s.items():
            dst = out.setdefault(ph, {})
            for f, sums in fields.items():
                d = dst.setdefault(f, dict.fromkeys(sums, 0))
                for k, v in sums.items():
                    d[k] = d.get(k, 0) + v
    return out


def by_family(results: list[dict], families: list[str]) -> tuple[dict, dict]:
    """Evaluation results (each with its episode's ``tick_stats`` under "shadow") merged per family,
    in ``families`` order, and per family and outcome: ``({family: stats},
    {family: {"succeeded" / "failed": stats}})``; episodes without stats are left out."""
    per_family, by_outcome = {}, {}
    for f in families:
        rs = [r for r in results if r["family"] == f and "shadow" in r]
        if not rs:
            continue
        per_family[f] = merge([r["shadow"] for r in rs])
        by_outcome[f] = {name: merge([r["shadow"] for r in rs if r["success"] == ok])
                         for name, ok in (("succeeded", True), ("failed", False))
                         if any(r["success"] == ok for r in rs)}
    return per_family, by_outcome


def agreement(stats: dict) -> dict:
    """One family's merged stats as rates: ``{phase or "all": {velocity field: figures}}``."""
    return {ph: {f: figures(sums) for f, sums in fields.items() if f in VELOCITIES} for ph, fields in stats.items()}


def figures(sums: dict) -> dict:
    """One field's sums as rates: correlation, mean |error|, same way when the expert moves,
    still when it stands, within tolerance (NaN where there are no ticks to rate)."""
    n = sums["n"]

    def rate(a, b):
        return a / b if b else math.nan
    var_p = sums["spp"] - sums["sp"] ** 2 / n if n else 0.0
    var_e = sums["see"] - sums["se"] ** 2 / n if n else 0.0
    cov = sums["spe"] - sums["sp"] * sums["se"] / n if n else 0.0
    corr = cov / math.sqrt(var_p * var_e) if var_p > 1e-12 and var_e > 1e-12 else math.nan
    return {"ticks": n, "corr": corr, "mae": rate(sums["abs_err"], n), "same_way": rate(sums["same_way"], sums["moving"]),
            "held": rate(sums["held"], sums["still"]), "within": rate(sums["within"], n),
            "expert_moving": rate(sums["moving"], n)}


def write_csv(path: str | Path, times: list[float], phases: list[str], policy, expert) -> None:
    """Every tick: time, the expert's phase, the policy's 12 fields and the expert's."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t", "phase", *(f"policy_{f}" for f in FIELDS), *(f"expert_{f}" for f in FIELDS)])
        for t, ph, p, e in zip(times, phases, policy, expert):
            w.writerow([f"{t:.2f}", ph, *(f"{v:.4g}" for v in p), *(f"{v:.4g}" for v in e)])


def read_csv(path: str | Path) -> tuple[list[float], list[str], np.ndarray, np.ndarray]:
    """What ``write_csv`` wrote: times, phases, the policy's [T, 12] commands and the expert's."""
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))

    def commands(who: str) -> np.ndarray:
        return np.array([[float(r[f"{who}_{f}"]) for f in FIELDS] for r in rows]).reshape(len(rows), len(FIELDS))
    return [float(r["t"]) for r in rows], [r["phase"] for r in rows], commands("policy"), commands("expert")


def onset_sums(phases: list[str], policy, expert, phase: str, field: str, window_ticks: int, windows: int) -> dict:
    """One episode's agreement on ``field`` by time since each start of ``phase``.

    Per window of ``window_ticks`` ticks since the phase began (the last window takes every later
    tick): ``moving`` (the expert moves the field), ``policy_moves`` (of those, the policy moves it
    too) and ``same_way``.  ``first``: (policy sign, expert sign) at each start, signs -1 / 0 / +1.
    A phase that starts well before it can be judged (stop's first sidestep, when the robot has
    just found the ball) shows here as chance agreement in the first window.
    """
    p = np.asarray(policy, dtype=np.float64)[:, INDEX[field]]
    e = np.asarray(expert, dtype=np.float64)[:, INDEX[field]]

    def sign(v: float) -> int:
        return int(np.sign(v)) if abs(v) > MOVING[field] else 0
    out = {"moving": [0] * windows, "policy_moves": [0] * windows, "same_way": [0] * windows, "first": []}
    start = None
    for i, ph in enumerate(phases):
        if ph != phase:
            start = None
            continue
        if start is None:
            start = i
            out["first"].append((sign(p[i]), sign(e[i])))
        w = min((i - start) // window_ticks, windows - 1)
        if sign(e[i]):
            out["moving"][w] += 1
            out["policy_moves"][w] += sign(p[i]) != 0
            out["same_way"][w] += sign(p[i]) == sign(e[i])
    return out


def _pct(x: float) -> str:
    return "–" if math.isnan(x) else f"{100 * x:.0f}%"


def report_lines(per_family: dict[str, dict], by_outcome: dict[str, dict[str, dict]] | None = None) -> list[str]:
    """Markdown: per family and field, then per family and the expert's phase, then (with
    ``by_outcome``: ``{family: {"succeeded" / "failed": merged stats}}``) the episodes that
    succeeded beside those that failed."""
    lines = ["", "## The policy beside the expert (`--shadow`)", "",
             "At every decision the privileged expert also decided on the true state; the policy's "
             "command was executed. *Same way*: of the ticks the expert moves that field, the policy "
             "moves it in the same direction; *held*: of those it keeps it still, the policy does too; "
             f"*within*: the policy is within {TOLERANCE['vx']:g} m/s ({TOLERANCE['wz']:g} rad/s for wz) of it. "
             "Per tick, in the policy's own states.", "",
             "| family | field | ticks | expert moves it | same way | held | within | corr | mean abs error |",
             "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for fam, st in per_family.items():
        for f in VELOCITIES:
            g = figures(st["all"][f])
            corr = "–" if math.isnan(g["corr"]) else f"{g['corr']:.2f}"
            lines.append(f"| {fam} | {f} | {g['ticks']} | {_pct(g['expert_moving'])} | {_pct(g['same_way'])} | "
                         f"{_pct(g['held'])} | {_pct(g['within'])} | {corr} | {g['mae']:.3f} |")
    lines += ["", "By the expert's phase (what it was doing at that tick): share of the family's ticks, "
              "and how often each field was within tolerance.", "",
              "| family | expert phase | share of ticks | vx within | vy within | wz within | vx same way | vy same way | wz same way |",
              "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for fam, st in per_family.items():
        total = st["all"]["vx"]["n"]
        phases = sorted((p for p in st if p != "all"), key=lambda p: -st[p]["vx"]["n"])
        for ph in phases:
            g = {f: figures(st[ph][f]) for f in VELOCITIES}
            lines.append(f"| {fam} | {ph} | {_pct(st[ph]['vx']['n'] / total)} | "
                         + " | ".join(_pct(g[f]["within"]) for f in VELOCITIES) + " | "
                         + " | ".join(_pct(g[f]["same_way"]) for f in VELOCITIES) + " |")
    if by_outcome:
        lines += ["", "Episodes that succeeded beside those that failed (same way / within, per field):", "",
                  "| family | episodes | ticks | vx | vy | wz |", "| --- | --- | ---: | ---: | ---: | ---: |"]
        for fam, groups in by_outcome.items():
            for outcome, st in groups.items():
                g = {f: figures(st["all"][f]) for f in VELOCITIES}
                lines.append(f"| {fam} | {outcome} | {g['vx']['ticks']} | "
                             + " | ".join(f"{_pct(g[f]['same_way'])} / {_pct(g[f]['within'])}" for f in VELOCITIES) + " |")
    return lines

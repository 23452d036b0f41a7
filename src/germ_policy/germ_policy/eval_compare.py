"""`germ compare`: two policies on the same seeded episodes, paired.

Success rates of two checkpoints evaluated on the same episodes (``germ eval`` with the
same ``--seed``, ``--episodes``, ``--split`` and ``--gaits``) differ by chance far less
than two independent samples would: most episodes both complete or both fail, and only
the discordant ones carry the difference.  This pairs the episodes of two sets of
evaluation runs and reports, per family and overall, how many only A and only B
completed, McNemar's z = (only B - only A) / sqrt(only A + only B) and the exact
two-sided sign-test p (binomial, 1/2) over the discordant episodes, and a 95 % interval
for the difference B - A in success rate (Agresti and Min's adjusted Wald interval for
paired proportions: half an episode added to each cell of the 2 x 2 table).

    germ compare --a runs/base_1m runs/base_2m --b runs/new_1m runs/new_2m [--out compare.md]

Each argument is a ``germ eval --out`` folder (or its results.json).  Episodes are matched
by family, seed, split, gait word and the instruction as run; episodes in only one side,
and episodes whose instruction could not be grounded, are counted and left out.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path

from germ_policy.evaluate import family_order


@dataclass
class Paired:
    """The discordance counts of one family (or of all)."""
    episodes: int = 0
    a: int = 0          # successes of A
    b: int = 0
    only_a: int = 0
    only_b: int = 0

    def add(self, sa: bool, sb: bool) -> None:
        self.episodes += 1
        self.a += sa
        self.b += sb
        self.only_a += sa and not sb
        self.only_b += sb and not sa

    @property
    def z(self) -> float:
        n = self.only_a + self.only_b
        return (self.only_b - self.only_a) / math.sqrt(n) if n else 0.0

    @property
    def p_exact(self) -> float:
        """Two-sided sign test over the discordant episodes: P(as uneven or more | no difference)."""
        n, k = self.only_a + self.only_b, min(self.only_a, self.only_b)
        if n == 0:
            return 1.0
        tail = sum(math.comb(n, i) for i in range(k + 1)) / 2 ** n
        return min(1.0, 2 * tail)

    def diff_ci95(self, z: float = 1.96) -> tuple[float, float]:
        """95 % interval of B's success rate minus A's (Agresti & Min 2005: each of the four
        cells + 0.5; the plain Wald interval collapses to a point when no episode is discordant)."""
        b, c, n = self.only_b + 0.5, self.only_a + 0.5, self.episodes + 2
        d = (b - c) / n
        half = z * math.sqrt(max(0.0, (b + c) - (b - c) ** 2 / n)) / n
        return max(-1.0, d - half), min(1.0, d + half)


def load_results(paths) -> tuple[dict[tuple, bool], str, int]:
    """Episodes of the given eval folders -> ({key: success}, checkpoint label, invalid count)."""
    episodes: dict[tuple, bool] = {}
    labels, invalid = [], 0
    for p in paths:
        f = Path(p)
        f = f / "results.json" if f.is_dir() else f
        try:
            data = json.loads(f.read_text())
            results = data["results"]
        except FileNotFoundError:
            raise ValueError(f"{p}: no results.json (is it a `germ eval --out` folder?)") from None
        except (json.JSONDecodeError, KeyError, TypeError) as err:
            raise ValueError(f"{f}: not a germ eval results.json ({err})") from None
        labels.append(data.get("checkpoint") or data.get("driver", "?"))
        for r in results:
            if r.get("status") == "invalid":
                invalid += 1
                continue
            key = (r["family"], r["seed"], r.get("split", "seen"), r.get("gait", ""), r["instruction"])
            if key in episodes:
                raise ValueError(f"{f}: episode {key[0]} seed {key[1]} ('{key[4]}') is already in an earlier folder")
            episodes[key] = bool(r["success"])
    return episodes, " + ".join(dict.fromkeys(labels)), invalid


def compare(a: dict[tuple, bool], b: dict[tuple, bool]) -> dict[str, Paired]:
    """Per-family and overall (key "all") discordance of the episodes both sides ran."""
    shared = sorted(set(a) & set(b), key=lambda k: (k[0], k[1]))
    if not shared:
        raise ValueError("the two sides share no episode: evaluate both with the same --seed, --episodes, "
                         "--split and --gaits")
    out = {f: Paired() for f in family_order(k[0] for k in shared)}
    out["all"] = Paired()
    for k in shared:
        out[k[0]].add(a[k], b[k])
        out["all"].add(a[k], b[k])
    return out


def report(table: dict[str, Paired], label_a: str, label_b: str, unpaired: int, invalid: int) -> str:
    lines = [f"A = {label_a}", f"B = {label_b}", "",
             "| family | paired | A | B | only A | only B | z | exact p | B - A, 95 % interval (points) |",
             "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for f, t in table.items():
        name = "**all**" if f == "all" else f
        lo, hi = t.diff_ci95()
        lines.append(f"| {name} | {t.episodes} | {t.a} ({100 * t.a / t.episodes:.1f}%) | "
                     f"{t.b} ({100 * t.b / t.episodes:.1f}%) | {t.only_a} | {t.only_b} | "
                     f"{t.z:+.2f} | {t.p_exact:.3f} | {100 * lo:+.0f} to {100 * hi:+.0f} |")
    t = table["all"]
    verdict = ("within chance" if t.p_exact >= 0.05 else
               f"{'B' if t.only_b > t.only_a else 'A'} ahead (p < 0.05)")
    lo, hi = t.diff_ci95()
    lines += ["", f"B - A: {t.b - t.a:+d} of {t.episodes} paired episodes "
              f"({100 * (t.b - t.a) / t.episodes:+.1f} points, 95 % interval {100 * lo:+.1f} to {100 * hi:+.1f}), "
              f"z = {t.z:+.2f}, exact p = {t.p_exact:.3f}: {verdict}."]
    if unpaired or invalid:
        lines.append(f"Left out: {unpaired} episode(s) run by one side only, {invalid} that could not be grounded.")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="germ compare", description=__doc__.splitlines()[0])
    ap.add_argument("--a", nargs="+", required=True, metavar="EVAL", help="eval folders of policy A")
    ap.add_argument("--b", nargs="+", required=True, metavar="EVAL", help="eval folders of policy B")
    ap.add_argument("--out", default="", help="also write the table to this markdown file")
    args = ap.parse_args(argv)
    try:
        a, label_a, inv_a = load_results(args.a)
        b, label_b, inv_b = load_results(args.b)
        table = compare(a, b)
    except ValueError as err:
        print(f"germ compare: {err}", file=sys.stderr)
        return 2
    text = report(table, label_a, label_b, len(set(a) ^ set(b)), inv_a + inv_b)
    print(text, end="")
    if args.out:
        Path(args.out).write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())

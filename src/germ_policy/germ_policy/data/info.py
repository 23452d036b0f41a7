"""`germ data info BAGS...`: what a dataset holds, as a table and a chart.

Episodes per task family, outcome and source, their frames, policy steps and
size on disk, plus every bag that was skipped and why.  The chart (PNG)
shows the same like the paper's dataset figure: episodes per family split
into demonstrations and sub-optimal data, and the demo / sub-optimal share.
Uses the dataset index, so a second run on the same folder is instant.
"""
from __future__ import annotations

import argparse
import json
import sys
from collections import Counter, defaultdict
from pathlib import Path

from germ_policy.data.dataset import BagEntry, index_bags

OUTCOMES = ("success", "failure", "timeout")
SOURCES = ("demo", "auto", "eval")


def summarize(entries: list[BagEntry]) -> dict:
    """Counts per family: episodes by outcome and source, frames, steps, bytes, seconds."""
    fam: dict[str, Counter] = defaultdict(Counter)
    for e in entries:
        if not e.ok:
            continue
        c = fam[e.meta.get("family") or "?"]
        c["episodes"] += 1
        c[e.outcome or e.meta.get("outcome", "?")] += 1
        c[e.meta.get("source", "?")] += 1
        c["frames"] += e.frames
        c["steps"] += e.steps
        c["labelled"] += e.expert_labels  # DAgger bags: training takes their expert labels as demos
        c["demo_steps"] += e.steps if e.meta.get("source") == "demo" or e.expert_labels else 0
        c["bytes"] += e.size_bytes
        c["seconds"] += e.duration_s
    total = sum(fam.values(), Counter())
    # Why episodes did not succeed, most common first (EpisodeStatus.detail).
    why = Counter(e.meta.get("detail") or "?" for e in entries if e.ok and e.outcome != "success")
    return {"families": {k: dict(v) for k, v in sorted(fam.items())}, "total": dict(total),
            "not_successful": why.most_common(), "skipped": [(e.name, e.error) for e in entries if not e.ok]}


def format_table(summary: dict) -> str:
    cols = ["episodes", *OUTCOMES, *SOURCES, "labelled", "frames", "steps"]
    head = f"{'family':<12}" + "".join(f"{c:>9}" for c in cols) + f"{'MB':>9}{'h':>7}"
    lines = [head, "-" * len(head)]
    rows = [*summary["families"].items(), ("total", summary["total"])]
    for i, (name, c) in enumerate(rows):
        if i == len(rows) - 1:
            lines.append("-" * len(head))
        lines.append(f"{name:<12}" + "".join(f"{int(c.get(k, 0)):>9}" for k in cols)
                     + f"{c.get('bytes', 0) / 1e6:>9.1f}{c.get('seconds', 0) / 3600:>7.2f}")
    n = summary["total"].get("episodes", 0)
    if n:
        lines.append(f"\n{summary['total'].get('bytes', 0) / 1e6 / n:.2f} MB per episode, "
                     f"{summary['total'].get('frames', 0) / n:.0f} frames per episode")
    if summary["not_successful"]:
        lines.append("\nwhy episodes did not succeed:")
        lines += [f"  {n:>5}  {why}" for why, n in summary["not_successful"][:8]]
    if summary["skipped"]:
        lines.append(f"\nskipped {len(summary['skipped'])} bag(s):")
        lines += [f"  {name}: {why}" for name, why in summary["skipped"]]
    return "\n".join(lines)


def draw_chart(summary: dict, path: Path, title: str = "") -> Path:
    import matplotlib
    matplotlib.use("Agg")  # headless: files only
    import matplotlib.pyplot as plt

    fams = list(summary["families"])
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4.2), gridspec_kw={"width_ratios": [2.2, 1]})
    bottom = [0] * len(fams)
    # Demonstrations, then sub-optimal data (auto) by outcome, then evaluation runs.
    for src, label, color in [("demo", "demonstrations", "#3a7dc9"), ("auto", "sub-optimal (auto)", "#e08a2e"),
                              ("eval", "evaluation", "#9a9a9a")]:
        vals = [summary["families"][f].get(src, 0) for f in fams]
        if any(vals):
            ax.bar(fams, vals, bottom=bottom, label=label, color=color)
            bottom = [b + v for b, v in zip(bottom, vals)]
    for i, f in enumerate(fams):
        c = summary["families"][f]
        ax.text(i, bottom[i], f"{c.get('success', 0)}/{c['episodes']} ok", ha="center", va="bottom", fontsize=8)
    ax.set_ylabel("episodes")
    ax.set_title("episodes per task family (label: successes / episodes)")
    ax.legend(frameon=False)
    ax.set_ylim(0, max(bottom) * 1.15)  # room for the labels
    tot = summary["total"]
    steps = {"demonstrations": tot.get("demo_steps", 0), "sub-optimal": tot.get("steps", 0) - tot.get("demo_steps", 0)}
    labels = [k for k, v in steps.items() if v > 0]
    if labels:
        ax2.pie([steps[k] for k in labels], labels=labels, autopct="%.2f%%",
                colors=["#3a7dc9" if k == "demonstrations" else "#e08a2e" for k in labels])
    ax2.set_title("share of policy steps")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = argparse.ArgumentParser(prog="germ data", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    info = sub.add_parser("info", help="episodes per family / outcome / source, frames, size, chart")
    info.add_argument("bags", nargs="+", type=Path, help="dataset folders (bags/NAME) or single episode bags")
    info.add_argument("--png", type=Path, default=None, help="chart path (default: FIRST_BAGS/dataset_info.png)")
    info.add_argument("--no-chart", action="store_true", help="print the table only")
    info.add_argument("--json", action="store_true", help="also print the summary as JSON (last line)")
    args = ap.parse_args(argv)

    missing = [str(p) for p in args.bags if not p.exists()]
    if missing:
        print(f"germ data info: no such bag folder: {', '.join(missing)}", file=sys.stderr)
        return 2
    entries = index_bags(args.bags, progress=True)
    summary = summarize(entries)
    print(format_table(summary))
    if not args.no_chart and summary["families"]:
        first = args.bags[0]
        folder = first.parent if (first / "metadata.yaml").is_file() else first  # never write into a bag
        png = args.png or folder / "dataset_info.png"
        print(f"\nchart: {draw_chart(summary, png, title=', '.join(p.name for p in args.bags))}")
    if args.json:
        print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())

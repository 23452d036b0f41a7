"""Which decision limits each family? The policy with one command field lent by the expert.

    python benchmarks/expert_dims.py --checkpoint checkpoints/germ_tiny        # 5 families x 5 cells, 40 episodes each
    python benchmarks/expert_dims.py --checkpoint runs/x --families stop --dims vx vy --replace

Every cell is a closed-loop evaluation (``germ eval --expert-dims FIELD``, in-process MuJoCo) of the
same seeded episodes: ``none`` is the policy alone; ``vx`` has the privileged expert decide the
forward speed, forced into the policy's greedy decode so that the later dims (decoded after it,
``GermConfig.action_order``) are decided on the expert's value; ``--replace`` adds the cells where
the expert's value only replaces the policy's in the command (``--expert-replace``: the policy's
other dims are its own). A field that lifts a family far explains that family's failures; the gap
between a forced and a replaced cell is what the field's value tells the later dims.

Prints the success table, the paired counts against ``none`` (episodes only the policy / only the
cell completes), writes ``expert_dims.png`` (the table as a picture) and ``expert_dims.json`` into
``--out``, and ends with one JSON line of every cell's success in percent.  Each cell's evaluation
keeps its folder under ``--out``; run again, the benchmark reads back the cells already evaluated
exactly so (the same episodes, and every option results.json records) instead of running them again.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from tqdm import tqdm

from germ_policy import evaluate as ev


def done_before(cfg: ev.EvalConfig) -> list[dict] | None:
    """The results of an earlier run of exactly this evaluation in its folder (a killed benchmark
    goes on where it stopped), or None."""
    path = cfg.out / "results.json"
    if not path.exists():
        return None
    rep = json.loads(path.read_text())
    same = all(rep.get(k) == v for k, v in ev.report_meta(cfg).items())
    planned = [(j.family, j.seed, j.gait) for j in ev.plan(cfg)]
    if not same or sorted(planned) != sorted((r["family"], r["seed"], r["gait"]) for r in rep["results"]):
        return None
    return rep["results"]


def run_cell(a, family: str, dims: tuple[str, ...], replace: bool) -> dict[tuple[int, str], bool]:
    """One cell over every seed block -> {(seed, gait): success}."""
    out = {}
    for seed in a.seeds:
        cfg = ev.EvalConfig(driver="policy", checkpoint=a.checkpoint, families=(family,), episodes=a.episodes,
                            seed=seed, gaits=tuple(a.gaits), workers=a.workers, videos=0,
                            out=Path(a.out) / f"{family}_{'_'.join(dims) or 'none'}{'_rep' if replace else ''}_{seed}",
                            expert_dims=dims, expert_replace=replace)
        results = done_before(cfg)
        if results is None:
            ev.evaluate(cfg, progress=False)
            results = json.loads((cfg.out / "results.json").read_text())["results"]
        for r in results:
            out[(r["seed"], r["gait"])] = bool(r["success"])
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", default="checkpoints/germ_tiny")
    ap.add_argument("--families", nargs="+", default=list(ev.FAMILIES), choices=ev.FAMILIES)
    ap.add_argument("--dims", nargs="+", default=["vx", "vy", "wz", "terminate"], choices=ev.COMMAND_FIELDS)
    ap.add_argument("--replace", action="store_true", help="also the cells where the field is replaced, not decoded on")
    ap.add_argument("--episodes", type=int, default=20, help="per family and seed block")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1_000_000, 2_000_000], help="first seed of each block")
    ap.add_argument("--gaits", nargs="+", default=["trotting", "bounding"])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default="runs/expert_dims")
    a = ap.parse_args(argv)

    cells = [("none", (), False)] + [(d, (d,), False) for d in a.dims]
    if a.replace:
        cells += [(f"{d} replaced", (d,), True) for d in a.dims]
    todo = [(f, c) for f in a.families for c in cells]
    results: dict[str, dict[str, dict]] = {f: {} for f in a.families}
    for family, (name, dims, replace) in tqdm(todo, desc="cells", unit="cell"):
        results[family][name] = run_cell(a, family, dims, replace)

    n = a.episodes * len(a.seeds)
    names = [c[0] for c in cells]
    print(f"\n{Path(a.checkpoint).name}: success with one field decided by the expert "
          f"({n} episodes per cell; paired against none: only none / only the cell)\n")
    print("| family | " + " | ".join(names) + " |")
    print("| --- |" + " ---: |" * len(names))
    figures, pct = {}, {}
    for f in a.families:
        base = results[f]["none"]
        row = []
        for name in names:
            r = results[f][name]
            k = sum(r.values())
            pct[(f, name)] = 100.0 * k / n
            figures[f"{f}_{name.replace(' ', '_')}_pct"] = round(pct[(f, name)], 1)
            cell = f"{pct[(f, name)]:.0f}%"
            if name != "none":
                cell += f" ({sum(base[e] and not r[e] for e in r)} / {sum(r[e] and not base[e] for e in r)})"
            row.append(cell)
        print(f"| {f} | " + " | ".join(row) + " |")

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    grid = np.array([[pct[(f, name)] for name in names] for f in a.families])
    fig, ax = plt.subplots(figsize=(max(7.0, 1.3 * len(names) + 2), 0.55 * len(a.families) + 1.6))
    ax.imshow(grid, vmin=0, vmax=100, cmap="viridis", aspect="auto")
    ax.set_xticks(range(len(names)), [f"expert {x}" if x != "none" else "policy alone" for x in names],
                  rotation=20, ha="right")
    ax.set_yticks(range(len(a.families)), a.families)
    for i in range(len(a.families)):
        for j in range(len(names)):
            ax.text(j, i, f"{grid[i, j]:.0f}%", ha="center", va="center",
                    color="white" if grid[i, j] < 60 else "black")
    ax.set_title(f"{Path(a.checkpoint).name}: one command field from the expert, {n} episodes a cell",
                 fontsize=10)
    fig.tight_layout()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    fig.savefig(out / "expert_dims.png", dpi=120)
    plt.close(fig)
    (out / "expert_dims.json").write_text(json.dumps({"checkpoint": a.checkpoint, "episodes_per_cell": n,
                                                      "success_pct": figures}, indent=2))
    print(f"\npicture: {out / 'expert_dims.png'}")
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

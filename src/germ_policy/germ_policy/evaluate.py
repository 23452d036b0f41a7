"""`germ eval` / `ros2 run germ_policy evaluate`: closed-loop success rates.

Runs seeded episodes of the task families with a driver (a GeRM checkpoint,
or the privileged expert as a reference) and writes, into ``--out``:

* ``results.json`` - every episode (family, seed, instruction, outcome) and the rates
* ``results.md``   - the per-family success table, and how the episodes ended (timeouts spent
  spinning on the spot, share of ticks with the target in view, closest approach; from the
  per-episode ``trace`` of quard_sim.tasks.episode_trace, in-process runs only)
* ``success.png``  - the same as a bar chart
* ``episodes.jsonl`` - the episodes as run, an ``--episodes-file`` that runs exactly them again
  (family, seed, gait word, split: a line with an ``instruction`` instead parses it and skips the
  seed's draws of target, speed and gait, so the same seed gives another layout)
* ``videos/``      - head camera beside a chase view for the first ``--videos`` episodes
* ``shadow/``      - with ``--shadow``: every decision's policy command beside the privileged
  expert's on the same true state (one CSV per episode), and in results.md how often they
  agree per family, field and expert phase (germ_policy.shadow)

In-process by default (fast, several workers); ``--ros`` runs the same
episodes through the real node graph (sim_node, locomotion_node,
policy_node) instead.  ``--episodes-file`` takes JSON lines
``{"family": ..., "seed": ..., "instruction": ..., "target": ..., "scene": {SceneConfig overrides}}``
so anyone can evaluate on their own phrasings and objects.  ``--scenes-from BAGS``
re-runs the scenes of recorded episodes (family, seed and gait word from each bag's
metadata; checked to regenerate the recorded instruction): a policy's success on the
scenes it was trained on, beside the held-out seeds, tells fitting from generalising.

    germ eval --checkpoint checkpoints/germ_tiny --episodes 20 --split seen
    germ eval --driver expert --families go_to stop --episodes 5
    germ eval --checkpoint checkpoints/germ_tiny --scenes-from bags/demo --episodes 20
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path

from low_level_ctrl.command_space import FIELDS as COMMAND_FIELDS, stand
from tqdm import tqdm

FAMILIES = ("go_to", "go_avoid", "stop", "distinguish", "go_through")
SPLIT_ALIASES = {"seen": "seen", "unseen": "held_out", "held_out": "held_out"}


@dataclass
class EvalEpisode:
    """One episode to evaluate; ``instruction`` overrides family/target when set."""
    family: str = ""
    seed: int = 0
    instruction: str = ""
    target: str = ""
    split: str = "seen"
    scene: dict = field(default_factory=dict)    # SceneConfig overrides
    timeout: float = 0.0                         # > 0: this many sim seconds instead of the family's
    gait: str = ""                               # gait word replacing the drawn one ("" = drawn)


@dataclass
class EvalConfig:
    driver: str = "policy"                 # policy | expert
    checkpoint: str = ""
    families: tuple[str, ...] = FAMILIES
    episodes: int = 10                     # per family
    seed: int = 1_000_000                  # far from the training seeds of `germ collect`
    split: str = "seen"
    episodes_file: str = ""
    scenes_from: tuple[str, ...] = ()      # bag folders: re-run their episodes' scenes (first N per family)
    gaits: tuple[str, ...] = ()            # gait words to cycle through; () = drawn per scene
    workers: int = 2
    videos: int = 5
    out: Path = Path("runs/eval")
    ros: bool = False
    latency_ms: float = 0.0                # in-process: apply each decision this late (sim time)
    ros_rtf: float = 1.0                   # --ros: the simulator's real-time factor (0 = as fast as it can)
    smooth_bins: int = 0                   # in-process: decode the best window of 2s+1 bins (GermModel._argmax)
    beam_width: int = 1                    # in-process: beam search over the 12 dims (GermModel.beam_decode)
    sample_temperature: float = 0.0        # in-process, > 0: draw sample_fields' bins (numpy_decode.sample_bin),
    sample_fields: tuple[str, ...] = ("vx", "vy", "wz")  # each episode's draws seeded by its seed
    sample_feed_argmax: bool = False       # ... the later dims conditioned on the argmax, not the draw
    ensemble: tuple[str, ...] = ()         # in-process: more checkpoints deciding with `checkpoint`
                                           # (their values averaged per dim, policies/germ/ensemble.py)
    decide_hz: float = 5.0                 # in-process: decisions per second (a multiple of the bags' 5 Hz;
                                           # the image history stays 0.2 s apart, PolicyRuntime)
    expert_dims: tuple[str, ...] = ()      # in-process: these command fields come from the privileged
                                           # expert, forced into the policy's decode (GermPolicy.act)
    expert_replace: bool = False           # ... or decoded freely and only replaced in the command
    expert_phases: tuple[str, ...] = ()    # ... only while the expert is in one of these phases (() = all)
    expert_onset: float = 0.0              # ... only in the first this many seconds of each phase (0 = all of it)
    lend_stand: bool = False               # ... and those fields take the stand command's values, not the
                                           # expert's: the policy made to wait (velocities 0) there
    shadow: bool = False                   # in-process: the expert decides beside the policy at every
                                           # tick (not executed); agreement in results.md, shadow/*.csv


def load_episodes_file(path: str | os.PathLike) -> list[EvalEpisode]:
    """JSON lines -> episodes; a bad line is reported with its number."""
    known = {f.name for f in dataclasses.fields(EvalEpisode)}
    episodes = []
    for n, line in enumerate(Path(path).read_text().splitlines(), 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        try:
            d = json.loads(line)
            if not isinstance(d, dict):
                raise ValueError("not a JSON object")
            unknown = set(d) - known
            if unknown:
                raise ValueError(f"unknown keys {sorted(unknown)}")
            ep = EvalEpisode(**d)
            ep.split = SPLIT_ALIASES[ep.split]
            if not isinstance(ep.scene, dict):
                raise ValueError("'scene' must be an object of SceneConfig overrides")
            if not ep.family and not ep.instruction:
                raise ValueError("needs a family or an instruction")
        except (ValueError, KeyError, TypeError) as err:
            raise ValueError(f"{path}:{n}: {err}") from err
        episodes.append(ep)
    if not episodes:
        raise ValueError(f"{path}: no episodes")
    return episodes


def write_episodes_file(jobs: list[EvalEpisode], path: str | os.PathLike) -> None:
    """The episodes as JSON lines that ``load_episodes_file`` reads back to the same episodes
    (fields at their defaults left out)."""
    default = dataclasses.asdict(EvalEpisode())
    lines = [json.dumps({k: v for k, v in dataclasses.asdict(j).items() if v != default[k]}) for j in jobs]
    Path(path).write_text("\n".join(lines) + "\n")


def scenes_from_bags(folders, families=FAMILIES, per_family: int = 10) -> list[EvalEpisode]:
    """The scenes of the episodes recorded in ``folders``: the first ``per_family`` (by seed) of
    each family.  A bag's metadata holds family, seed and instruction; the gait word (which
    `germ collect --gaits` may have replaced) and the split follow from the instruction.  Each
    scene is regenerated and must give the recorded instruction, or the bag was recorded with
    other scene settings and is refused.  Unreadable bags are skipped with a message."""
    from germ_policy.data.episode_bag import BagError, EpisodeBagReader, list_episode_bags
    from quard_sim.tasks.instructions import InstructionError, parse
    from quard_sim.tasks.scenes import episode_scene

    metas = []
    for path in list_episode_bags(folders):
        try:
            r = EpisodeBagReader(path)
        except BagError as err:
            print(f"germ eval: skipping {err}", file=sys.stderr)
            continue
        r.close()
        if r.meta.family in families:
            metas.append((path, r.meta))
    episodes, taken = [], {f: 0 for f in families}
    for path, meta in sorted(metas, key=lambda m: (families.index(m[1].family), m[1].seed)):
        if taken[meta.family] >= per_family:
            continue
        seed = meta.seed
        try:
            spec = parse(meta.instruction)
        except InstructionError as err:
            raise ValueError(f"{path.name}: its instruction cannot be parsed: {err}") from err
        regenerated = episode_scene(meta.family, seed, split=spec.split, gait=spec.gait).instruction
        if regenerated != meta.instruction:
            raise ValueError(f"{path.name}: seed {seed} gives the scene {regenerated!r}, the bag recorded "
                             f"{meta.instruction!r} (recorded with other scene settings?)")
        episodes.append(EvalEpisode(family=meta.family, seed=seed, split=spec.split, gait=spec.gait))
        taken[meta.family] += 1
    if not episodes:
        raise ValueError(f"no episode bags of the families {', '.join(families)} in {', '.join(map(str, folders))}")
    return episodes


def plan(cfg: EvalConfig) -> list[EvalEpisode]:
    if cfg.episodes_file:
        return load_episodes_file(cfg.episodes_file)
    if cfg.scenes_from:
        return scenes_from_bags(cfg.scenes_from, cfg.families, cfg.episodes)
    split = SPLIT_ALIASES[cfg.split]
    return [EvalEpisode(family=f, seed=cfg.seed + i, split=split,
                        gait=cfg.gaits[i % len(cfg.gaits)] if cfg.gaits else "")
            for f in cfg.families for i in range(cfg.episodes)]


# ------------------------------------------------------------------ one episode, in-process
_DRIVER = {}


def _policy(checkpoint: str, smooth_bins: int = 0, beam_width: int = 1, ensemble: tuple[str, ...] = (),
            sample_temperature: float = 0.0, sample_fields: tuple[str, ...] = (), sample_feed_argmax: bool = False):
    if "policy" not in _DRIVER:          # loaded once per worker process
        import torch
        from germ_policy.policies.germ.modeling_germ import GermPolicy
        torch.set_num_threads(1)
        if ensemble:
            from germ_policy.policies.germ.ensemble import EnsemblePolicy
            _DRIVER["policy"] = EnsemblePolicy.load([checkpoint, *ensemble])
        else:
            _DRIVER["policy"] = GermPolicy.load(checkpoint, smooth_bins=smooth_bins, beam_width=beam_width,
                                                sample_temperature=sample_temperature, sample_fields=sample_fields,
                                                sample_feed_argmax=sample_feed_argmax)
    return _DRIVER["policy"]


def run_episode(job: EvalEpisode, cfg: EvalConfig, video: Path | None = None,
                shadow_csv: Path | None = None) -> dict:
    """Run one episode to its end; the policy sees the head camera exactly as in the bags."""
    from germ_policy import action_tokenizer
    from germ_policy.policy_runtime import PolicyRuntime, RuntimeConfig
    from quard_sim.tasks.episode import Episode, EpisodeConfig
    from quard_sim.tasks.episode_trace import EpisodeTrace
    from quard_sim.tasks.expert import Expert
    from quard_sim.tasks.scenes import SceneConfig
    from quard_sim.tasks.success import SuccessConfig
    from quard_sim.video import VideoWriter, side_by_side

    success = SuccessConfig()
    if job.timeout > 0:
        success.timeouts = {f: job.timeout for f in success.timeouts}
    ep = Episode(EpisodeConfig(split=job.split, scene=SceneConfig(**job.scene), success=success,
                               policy_hz=cfg.decide_hz if cfg.driver == "policy" else 5.0))
    try:
        scene = ep.reset(family=job.family, seed=job.seed, target=job.target, instruction=job.instruction,
                         split=job.split, gait=job.gait)
    except ValueError as err:   # an instruction we cannot ground: reported, not fatal
        return {**dataclasses.asdict(job), "status": "invalid", "success": False, "detail": str(err), "elapsed": 0.0}
    world = ep.world
    writer = VideoWriter(video, fps=10.0) if video else None
    shadow_log: dict[str, list] = {"t": [], "phase": [], "policy": [], "expert": []}

    if cfg.driver == "expert":
        expert = Expert(scene)

        def on_frame(t, rgb):
            if writer:
                writer.add(side_by_side(rgb, world.render("chase", (240, 320))))

        def act(state):
            return expert.act(state)
    else:
        policy = _policy(cfg.checkpoint, cfg.smooth_bins, cfg.beam_width, cfg.ensemble,
                         cfg.sample_temperature, cfg.sample_fields, cfg.sample_feed_argmax)
        if cfg.sample_temperature:
            policy.reseed(job.seed)   # the same episode draws the same bins, whichever worker runs it
        runtime = PolicyRuntime(policy, RuntimeConfig(image_size=tuple(policy.model.config.image_size),
                                                      period=1.0 / cfg.decide_hz))
        runtime.set_instruction(scene.instruction)
        # The expert also runs (on the true state) when it lends the policy some of its decisions,
        # or to be compared with it (--shadow).
        oracle = Expert(scene) if cfg.expert_dims or cfg.shadow else None
        forced_dims = [COMMAND_FIELDS.index(name) for name in cfg.expert_dims]
        phase_began = [None, 0.0]   # the expert's phase and when it began (--expert-onset)

        def on_frame(t, rgb):
            if runtime.last_image_time is not None and t <= runtime.last_image_time + 1e-6:
                return   # this instant's frame is already in (rendered by act below)
            if runtime.ego_motion:   # what the simulator's /odom says now
                base = world.base_state()
                runtime.add_odometry(base.pos[0], base.pos[1], base.rpy[2], t)
            runtime.add_frame(rgb, t)
            if writer:
                writer.add(side_by_side(rgb, world.render("chase", (240, 320))))

        def act(state):
            # The frame of this very tick joins the history before the decision,
            # as the collector records it (one frame per 5 Hz tick; per decision at --decide-hz).
            on_frame(world.time, world.render("head"))
            if oracle is None:
                return runtime.decide(world.time)
            wanted = oracle.act(state)
            bins = action_tokenizer.encode(stand(like=wanted) if cfg.lend_stand else wanted)
            if oracle.phase != phase_began[0]:
                phase_began[:] = [oracle.phase, world.time]
            lends = ((not cfg.expert_phases or oracle.phase in cfg.expert_phases)
                     and (not cfg.expert_onset or world.time - phase_began[1] < cfg.expert_onset - 1e-6))
            cmd = runtime.decide(world.time, forced={d: int(bins[d]) for d in forced_dims} if lends else {},
                                 feed_forced=not cfg.expert_replace)
            if cfg.shadow:
                for k, v in (("t", world.time), ("phase", oracle.phase), ("policy", cmd), ("expert", wanted)):
                    shadow_log[k].append(v)
            return cmd

    trace = EpisodeTrace(scene, pixels_of=world.head_pixels_of)   # occlusion-aware "visible" too
    try:
        # Without a video the loop's own 10 Hz camera frames are never decided on (act renders
        # the decision's frame itself): not rendering them saves ~15 % of an episode's time.
        report = ep.run(act, on_frame=on_frame if writer else None, on_tick=trace.add,
                        command_delay=cfg.latency_ms / 1000.0)
    finally:
        if writer:
            writer.close()
        ep.close()
    result = {**dataclasses.asdict(job), "family": report.family, "instruction": report.instruction,
              "status": report.status.name.lower(), "success": report.status.name == "SUCCESS",
              "detail": report.detail, "elapsed": round(report.elapsed, 2), "trace": trace.summary()}
    if cfg.shadow and shadow_log["t"]:
        from germ_policy import shadow
        result["shadow"] = shadow.tick_stats(shadow_log["phase"], shadow_log["policy"], shadow_log["expert"])
        if shadow_csv:
            shadow.write_csv(shadow_csv, shadow_log["t"], shadow_log["phase"], shadow_log["policy"],
                             shadow_log["expert"])
    return result


def _work(args):
    job, cfg, video, shadow_csv = args
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    return run_episode(job, cfg, video, shadow_csv)


# ------------------------------------------------------------------ reporting
def family_order(families) -> list[str]:
    """The distinct families, in FAMILIES order (others last)."""
    return sorted(set(families), key=lambda f: FAMILIES.index(f) if f in FAMILIES else len(FAMILIES))


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval of a success rate (95 % at z = 1.96).

    Why Wilson: with 20-40 episodes per family the rates sit near 0 or 1, where the normal
    approximation's interval leaves [0, 1] or shrinks to nothing (0 of 20 is not "0 % ± 0")."""
    if n <= 0 or not 0 <= successes <= n:
        raise ValueError(f"need 0 <= successes <= n and n > 0, got {successes} of {n}")
    p, z2 = successes / n, z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z / (1 + z2 / n) * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    return max(0.0, centre - half), min(1.0, centre + half)


def summarise(results: list[dict]) -> dict:
    """Per-family rates with their 95 % intervals; episodes whose instruction could not be
    grounded are counted apart.  The mean's interval is the pooled episodes' one, which is the
    mean's own only when every family ran as many episodes (otherwise it is None)."""
    invalid = [r for r in results if r["status"] == "invalid"]
    results = [r for r in results if r["status"] != "invalid"]
    fams = family_order(r["family"] for r in results)
    rates = {}
    for f in fams:
        rs = [r for r in results if r["family"] == f]
        k = sum(bool(r["success"]) for r in rs)
        rates[f] = {"episodes": len(rs), "successes": k, "success_rate": k / len(rs),
                    "ci95": [round(v, 4) for v in wilson_interval(k, len(rs))]}
    mean = sum(v["success_rate"] for v in rates.values()) / max(1, len(rates))
    even = len({v["episodes"] for v in rates.values()}) == 1
    mean_ci = ([round(v, 4) for v in wilson_interval(sum(v["successes"] for v in rates.values()), len(results))]
               if even else None)
    return {"per_family": rates, "mean_success_rate": mean, "mean_ci95": mean_ci,
            "episodes": len(results) + len(invalid), "invalid_episodes": len(invalid)}


def percent_interval(ci) -> str:
    """[0.57, 0.84] -> '57–84%' (markdown tables); None -> '–'."""
    return f"{100 * ci[0]:.0f}–{100 * ci[1]:.0f}%" if ci else "–"


WALKED_OFF_M = 2.0


def failure_table(results: list[dict]) -> list[str]:
    """How the episodes ended, per family, with the in-process traces (episode_trace.py):
    a timeout that spent >= 80 % of its ticks turning on the spot counts as spinning (with the
    target in view on ~21 % of its ticks, it turned past the target again and again); one that
    ended more than ``WALKED_OFF_M`` further from the target than its closest approach walked
    off (it kept walking once the target had left the view)."""
    traced = [r for r in results if r.get("trace") and r["status"] != "invalid"]
    if not traced:
        return []
    lines = ["", "## How episodes ended", "",
             "| family | success | timeout | of which spinning | of which walked off | other failure "
             "| target in view | target visible | min distance (m) |",
             "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for f in family_order(r["family"] for r in traced):
        rs = [r for r in traced if r["family"] == f]
        timeouts = [r for r in rs if r["status"] == "timeout"]
        spinning = sum(r["trace"]["spin_frac"] >= 0.8 for r in timeouts)
        walked_off = sum(r["trace"]["final_dist_m"] - r["trace"]["min_dist_m"] > WALKED_OFF_M for r in timeouts)
        view = sum(r["trace"]["in_view_frac"] for r in rs) / len(rs)
        # Results written before the occlusion-aware figure have no visible_frac.
        shown = [r["trace"]["visible_frac"] for r in rs if "visible_frac" in r["trace"]]
        visible = f"{100 * sum(shown) / len(shown):.0f}%" if len(shown) == len(rs) else "-"
        dist = sorted(r["trace"]["min_dist_m"] for r in rs)[len(rs) // 2]
        lines.append(f"| {f} | {sum(r['success'] for r in rs)} | {len(timeouts)} | {spinning} | {walked_off} | "
                     f"{sum(r['status'] == 'failure' for r in rs)} | {100 * view:.0f}% | {visible} | {dist:.2f} |")
    lines += ["", "Target in view: mean share of ticks with the target inside the head camera's view; "
              "target visible: of ticks on which the camera shows it (at least 4 pixels, what stands in front "
              "of it drawn); min distance: median over the episodes of the closest approach to the target's surface."]
    gaps = {ok: sorted(r["trace"]["obstacle_m"] for r in traced if "obstacle_m" in r["trace"] and r["success"] == ok)
            for ok in (True, False)}
    if gaps[True] or gaps[False]:
        def med(xs):
            return f"{xs[len(xs) // 2]:.2f} m ({len(xs)})" if xs else "-"
        lines += ["", f"Obstacle (go_avoid): median closest approach of the base centre to its surface, "
                  f"successes {med(gaps[True])}, failures {med(gaps[False])}; the body reaches ~0.15 m "
                  f"sideways of that centre, ~0.33 m ahead."]
    return lines


def report_meta(cfg: EvalConfig) -> dict:
    """How the episodes were driven, as results.json records it (what makes two runs comparable)."""
    return {"driver": cfg.driver, "checkpoint": cfg.checkpoint, "split": cfg.split, "ros": cfg.ros,
            "latency_ms": cfg.latency_ms, "smooth_bins": cfg.smooth_bins, "beam_width": cfg.beam_width,
            "decide_hz": cfg.decide_hz, "ensemble": list(cfg.ensemble), "expert_dims": list(cfg.expert_dims),
            "expert_replace": cfg.expert_replace, "ros_rtf": cfg.ros_rtf if cfg.ros else None,
            # only when set, so that results written before these options still compare equal
            **({"expert_phases": list(cfg.expert_phases)} if cfg.expert_phases else {}),
            **({"expert_onset": cfg.expert_onset} if cfg.expert_onset else {}),
            **({"lend_stand": True} if cfg.lend_stand else {}),
            **({"sample_temperature": cfg.sample_temperature, "sample_fields": list(cfg.sample_fields),
                "sample_feed_argmax": cfg.sample_feed_argmax} if cfg.sample_temperature else {})}


def write_reports(out: Path, cfg: EvalConfig, results: list[dict], wall_s: float) -> dict:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    summary = summarise(results)
    label = " + ".join((cfg.checkpoint, *cfg.ensemble)) if cfg.driver == "policy" else "privileged expert"
    # --shadow only watches (the episodes are the same without it): recorded, not part of report_meta
    meta = {**report_meta(cfg), "shadow": cfg.shadow, "wall_s": round(wall_s, 1)}
    shadowed = None
    if cfg.shadow:
        from germ_policy import shadow
        shadowed = shadow.by_family(results, family_order(r["family"] for r in results))
        summary["shadow_agreement"] = {f: shadow.agreement(st) for f, st in shadowed[0].items()}
    (out / "results.json").write_text(json.dumps({**meta, **summary, "results": results}, indent=2))
    sampled = (", " + " ".join(cfg.sample_fields) + f" sampled at T = {cfg.sample_temperature:g}"
               + (" (the later dims fed the argmax)" if cfg.sample_feed_argmax else "") if cfg.sample_temperature else "")
    lines = [f"# Evaluation: {label}", "", f"split `{cfg.split}`, {summary['episodes']} episodes, "
             f"{'ROS graph' if cfg.ros else 'in-process'}"
             f"{f', commands {cfg.latency_ms:g} ms late' if cfg.latency_ms else ''}"
             f"{f', bins smoothed over {2 * cfg.smooth_bins + 1}' if cfg.smooth_bins else ''}"
             f"{f', beam search of {cfg.beam_width}' if cfg.beam_width > 1 else ''}"
             f"{sampled}"
             f"{f', deciding at {cfg.decide_hz:g} Hz' if cfg.decide_hz != 5.0 else ''}"
             f"{f', an ensemble with {len(cfg.ensemble)} more' if cfg.ensemble else ''}"
             f"{', the expert deciding ' + ' '.join(cfg.expert_dims) if cfg.expert_dims else ''}"
             f"{' (replaced in the command, not decoded on)' if cfg.expert_replace else ''}"
             f"{' set to standing still' if cfg.lend_stand else ''}"
             f"{' in its phases ' + ' '.join(cfg.expert_phases) if cfg.expert_phases else ''}"
             f"{f', the first {cfg.expert_onset:g} s of each' if cfg.expert_onset else ''}, {wall_s:.0f} s wall", "",
             "| family | episodes | successes | success rate | 95 % interval |", "| --- | ---: | ---: | ---: | ---: |"]
    for f, v in summary["per_family"].items():
        lines.append(f"| {f} | {v['episodes']} | {v['successes']} | {100 * v['success_rate']:.0f}% | "
                     f"{percent_interval(v['ci95'])} |")
    lines.append(f"| **mean** | | | **{100 * summary['mean_success_rate']:.0f}%** | "
                 f"{percent_interval(summary['mean_ci95'])} |")
    lines += ["", "95 % interval: Wilson's, of the episodes' success (the mean's: of all episodes pooled). "
              "Two policies on the same episodes differ by chance far less: `germ compare` pairs them."]
    if summary["invalid_episodes"]:
        lines += ["", f"{summary['invalid_episodes']} episode(s) had instructions that could not be grounded "
                  "(see results.json)."]
    lines += failure_table(results)
    if shadowed and shadowed[0]:
        lines += shadow.report_lines(*shadowed)
    (out / "results.md").write_text("\n".join(lines) + "\n")
    fig, ax = plt.subplots(figsize=(6, 3.2))
    fams = list(summary["per_family"])
    pf = summary["per_family"]
    rates = [100 * pf[f]["success_rate"] for f in fams]
    err = [[r - 100 * pf[f]["ci95"][0] for f, r in zip(fams, rates)],
           [100 * pf[f]["ci95"][1] - r for f, r in zip(fams, rates)]]
    ax.bar(fams, rates, color="#3b7dd8", yerr=err, capsize=4, ecolor="#555555")
    ax.set_ylim(0, 110)
    ax.set_ylabel("success rate (%), 95 % interval")
    ax.set_title(f"{Path(label).name} - {cfg.split}")
    for i, f in enumerate(fams):
        ax.text(i + 0.08, rates[i] + 2, f"{pf[f]['successes']}/{pf[f]['episodes']}", ha="left")
    fig.tight_layout()
    fig.savefig(out / "success.png", dpi=120)
    plt.close(fig)
    return summary


def evaluate(cfg: EvalConfig, progress: bool = True) -> dict:
    jobs = plan(cfg)
    out = Path(cfg.out)
    (out / "videos").mkdir(parents=True, exist_ok=True)
    write_episodes_file(jobs, out / "episodes.jsonl")   # before running: a killed run can be re-run
    videos = [out / "videos" / f"{i:03d}_{j.family or 'instr'}_{j.seed}.mp4" if i < cfg.videos else None
              for i, j in enumerate(jobs)]
    t0 = time.monotonic()
    if cfg.ros:
        from germ_policy.eval_graph_node import run_through_graph
        results = run_through_graph(jobs, cfg, progress)
    else:
        results = []
        bar = tqdm(total=len(jobs), desc="eval", unit="ep", disable=not progress)
        work = [(j, cfg, v, out / "shadow" / f"{i:03d}_{j.family or 'instr'}_{j.seed}.csv" if cfg.shadow else None)
                for i, (j, v) in enumerate(zip(jobs, videos))]
        if cfg.workers <= 1:
            stream = map(_work, work)
        else:
            pool = ProcessPoolExecutor(cfg.workers, mp_context=get_context("spawn"))
            stream = pool.map(_work, work)
        for r in stream:
            results.append(r)
            bar.update(1)
            bar.set_postfix(success=f"{sum(x['success'] for x in results) / len(results):.0%}")
        bar.close()
        if cfg.workers > 1:
            pool.shutdown()
    return write_reports(out, cfg, results, time.monotonic() - t0)


def parse_args(argv) -> EvalConfig:
    ap = argparse.ArgumentParser(prog="germ eval", description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", default="", help="GeRM checkpoint (or training run) directory")
    ap.add_argument("--driver", choices=["policy", "expert"], default="policy")
    ap.add_argument("--families", nargs="+", default=list(FAMILIES), choices=FAMILIES)
    ap.add_argument("--episodes", type=int, default=10, help="per family")
    ap.add_argument("--seed", type=int, default=1_000_000)
    ap.add_argument("--split", choices=sorted(SPLIT_ALIASES), default="seen")
    ap.add_argument("--episodes-file", default="", help="JSON lines of episodes to run instead")
    ap.add_argument("--scenes-from", nargs="+", default=[], metavar="BAGS",
                    help="re-run the scenes of the episodes in these bag folders (the first --episodes per "
                         "family by seed; e.g. a model's training data)")
    ap.add_argument("--gaits", nargs="+", default=[], help="gait words to cycle through (default: drawn)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--videos", type=int, default=5, help="write videos of the first N episodes")
    ap.add_argument("--out", default="runs/eval")
    ap.add_argument("--ros", action="store_true", help="through the real node graph instead of in-process")
    ap.add_argument("--ros-rtf", type=float, default=1.0,
                    help="--ros: real-time factor of the simulator (0 = as fast as the graph sustains; "
                         "the policy node is not waited for, so faster than real time it decides late)")
    ap.add_argument("--latency-ms", type=float, default=0.0,
                    help="in-process: apply each command this many ms of sim time after its camera frame "
                         "(as a node graph does; 0 = at once, as the training bags were recorded)")
    ap.add_argument("--smooth-bins", type=int, default=0,
                    help="in-process: each dim takes the centre of its best window of 2N+1 neighbouring bins "
                         "(mean Q, or probability) instead of its best single bin (0 = plain argmax)")
    ap.add_argument("--beam-width", type=int, default=1,
                    help="in-process: keep the N best partial actions over the 12 dims and take the best "
                         "whole one (Q of the last dim, or summed log-probability) instead of greedy decoding")
    ap.add_argument("--sample-temperature", type=float, default=0.0, metavar="T",
                    help="in-process, > 0: draw the --sample-fields' bins instead of taking the best one, "
                         "P proportional to Q^(1/T) (imitation: softmax(logit / T)), each episode's draws "
                         "seeded by its seed; 0 = greedy")
    ap.add_argument("--sample-fields", nargs="+", default=["vx", "vy", "wz"], metavar="FIELD",
                    choices=COMMAND_FIELDS, help="with --sample-temperature: the command fields drawn")
    ap.add_argument("--sample-feed-argmax", action="store_true",
                    help="with --sample-temperature: the dims decoded after a drawn one are conditioned on "
                         "that dim's argmax bin, not on the draw (the command still takes the draw)")
    ap.add_argument("--decide-hz", type=float, default=5.0,
                    help="in-process: decide this many times a second, a whole multiple of the bags' 5 Hz "
                         "(the image history stays one frame per 0.2 s, as trained; 10 reacts twice as soon)")
    ap.add_argument("--ensemble", nargs="+", default=[], metavar="CHECKPOINT",
                    help="in-process: these checkpoints decide together with --checkpoint, their per-dim "
                         "values averaged (Q for Q-learning models, probabilities for imitation ones)")
    ap.add_argument("--expert-dims", nargs="+", default=[], metavar="FIELD", choices=COMMAND_FIELDS,
                    help="in-process: these command fields (vx vy wz ... terminate) are the privileged "
                         "expert's, forced into the policy's greedy decode so that the other dims are "
                         "conditioned on them: how much of a family's failure one decision explains")
    ap.add_argument("--shadow", action="store_true",
                    help="in-process: the privileged expert also decides at every tick on the true state (not "
                         "executed); results.md says how often the policy agrees with it per family, field "
                         "and expert phase, shadow/ holds every tick's two commands")
    ap.add_argument("--expert-replace", action="store_true",
                    help="with --expert-dims: the policy decodes every dim itself and the expert's values "
                         "only replace those fields in its command (no later dim is conditioned on them)")
    ap.add_argument("--expert-phases", nargs="+", default=[], metavar="PHASE",
                    help="with --expert-dims: lend the fields only while the expert is in one of these phases "
                         "(Expert.phase: search, walk, intercept, ...)")
    ap.add_argument("--expert-onset", type=float, default=0.0, metavar="S",
                    help="with --expert-dims: lend the fields only in the first S seconds of each of the "
                         "expert's phases (0 = throughout): is it the phase's first decision that fails?")
    ap.add_argument("--lend-stand", action="store_true",
                    help="with --expert-dims: those fields take the stand command's values (velocity 0) "
                         "instead of the expert's: does the policy decide better after waiting?")
    a = ap.parse_args(argv)
    if a.driver == "policy" and not a.checkpoint:
        ap.error("--checkpoint is required with --driver policy")
    if a.episodes < 1:
        ap.error("--episodes must be >= 1")
    if a.scenes_from and (a.episodes_file or a.gaits):
        ap.error("--scenes-from takes each scene's gait word from its bag: not with --episodes-file or --gaits")
    if not 0 <= a.latency_ms < 200:
        ap.error("--latency-ms must be in [0, 200) (one 5 Hz policy period)")
    k = a.decide_hz / 5.0
    if a.decide_hz <= 0 or abs(k - round(k)) > 1e-6 or a.decide_hz > 50:
        ap.error("--decide-hz must be a whole multiple of 5 (the bags' rate), at most 50")
    if a.decide_hz != 5.0 and (a.ros or a.latency_ms or a.driver != "policy"):
        ap.error("--decide-hz is for in-process policy runs without --latency-ms "
                 "(through the graph: policy_node's rate_hz)")
    if a.ensemble and (a.ros or a.driver != "policy" or a.smooth_bins or a.beam_width > 1):
        ap.error("--ensemble is for in-process policy runs with greedy decoding")
    if a.expert_dims and (a.ros or a.driver != "policy" or a.smooth_bins or a.beam_width > 1 or a.ensemble):
        ap.error("--expert-dims is for in-process policy runs with greedy decoding (one checkpoint)")
    if a.shadow and (a.ros or a.driver != "policy"):
        ap.error("--shadow is for in-process policy runs")
    if a.expert_replace and not a.expert_dims:
        ap.error("--expert-replace needs --expert-dims")
    if (a.expert_phases or a.expert_onset or a.lend_stand) and not a.expert_dims:
        ap.error("--expert-phases, --expert-onset and --lend-stand need --expert-dims")
    if a.expert_phases:   # (the expert's module loads MuJoCo: only when asked)
        from quard_sim.tasks.expert import PHASES
        if set(a.expert_phases) - set(PHASES):
            ap.error(f"--expert-phases: unknown {sorted(set(a.expert_phases) - set(PHASES))}; "
                     f"the expert's are {', '.join(PHASES)}")
    if not (a.expert_onset >= 0 and math.isfinite(a.expert_onset)):
        ap.error(f"--expert-onset must be >= 0 seconds, got {a.expert_onset}")
    if a.ros_rtf < 0:
        ap.error("--ros-rtf must be >= 0")
    if a.latency_ms and a.ros:
        ap.error("--latency-ms is for in-process runs; the node graph has its own latency")
    if a.smooth_bins < 0 or (a.smooth_bins and a.ros):
        ap.error("--smooth-bins must be >= 0, and is for in-process runs")
    if a.beam_width < 1 or (a.beam_width > 1 and (a.ros or a.smooth_bins)):
        ap.error("--beam-width must be >= 1, is for in-process runs and not beside --smooth-bins")
    if not (a.sample_temperature >= 0 and math.isfinite(a.sample_temperature)) or (
            a.sample_temperature and (a.ros or a.driver != "policy" or a.smooth_bins or a.beam_width > 1
                                      or a.ensemble)):
        ap.error("--sample-temperature must be >= 0, and is for in-process runs of one policy "
                 "(not beside --smooth-bins, --beam-width or --ensemble)")
    if a.sample_feed_argmax and not a.sample_temperature:
        ap.error("--sample-feed-argmax needs --sample-temperature")
    return EvalConfig(driver=a.driver, checkpoint=a.checkpoint, families=tuple(a.families), episodes=a.episodes,
                      seed=a.seed, split=a.split, episodes_file=a.episodes_file, gaits=tuple(a.gaits),
                      scenes_from=tuple(a.scenes_from),
                      workers=a.workers,
                      videos=a.videos, out=Path(a.out), ros=a.ros, latency_ms=a.latency_ms, ros_rtf=a.ros_rtf,
                      smooth_bins=a.smooth_bins, beam_width=a.beam_width, decide_hz=a.decide_hz,
                      sample_temperature=a.sample_temperature, sample_fields=tuple(dict.fromkeys(a.sample_fields)),
                      sample_feed_argmax=a.sample_feed_argmax,
                      ensemble=tuple(a.ensemble), expert_dims=tuple(dict.fromkeys(a.expert_dims)),
                      expert_replace=a.expert_replace, expert_phases=tuple(dict.fromkeys(a.expert_phases)),
                      expert_onset=a.expert_onset, lend_stand=a.lend_stand, shadow=a.shadow)


def main(argv=None) -> int:
    cfg = parse_args(argv)
    try:
        summary = evaluate(cfg)
    except ValueError as err:
        print(f"germ eval: {err}", file=sys.stderr)
        return 2
    print((Path(cfg.out) / "results.md").read_text())
    print(f"germ eval: reports in {cfg.out} (results.md, results.json, success.png, videos/)")
    return 0 if summary["episodes"] else 1


if __name__ == "__main__":
    sys.exit(main())

"""Do a model's image tokens say where the stop ball will pass?

    python benchmarks/ball_motion_probe.py --run checkpoints/germ_tiny [--run ...] \
        [--train bags/v28/demo --train ...] [--test bags/v28/heldout_stop]

Every policy picks the side to step to in stop at chance (docs/results.md, thirtieth
session), and that side - where the ball's line passes the robot, left or right in the body
frame, or through it (within 0.2 m: no need to step; ``grounding_labels.ball_pass_sides``) - is
in no single frame: the image history's drift shows it.  This fits linear probes (softmax
regression, L2 picked on a fifth of the training episodes) that predict it from a run's frame tokens (FiLM-EfficientNet + TokenLearner, on the
instruction) of the current frame alone and of the policy's whole image history, on every stop
step of the training bags where the ball is in view and still coming, and scores them on the
held-out bags.  Beside them, the same probe on privileged figures: the ball's true bearing in
the current frame; its bearings and the robot's heading over the history (the drift a perfect
encoder could pass on); and those with the robot's own displacement over the history (which
the policy sees only as the floor's flow: it gets no odometry).  If the history's tokens do no better than the current frame's,
the encoder does not pass the drift on and no action head can step the right way.

Each probe is also scored apart on the steps before the expert has stepped sideways in the
window and on those after: once it steps, its own motion carries its decision, so a feature
of that motion (odometry, or its past commands, the last row) partly reads the label back.
Last line: one JSON object of the figures.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from germ_policy.data import grounding_labels as gl
from germ_policy.data.dataset import EpisodeDataset
from germ_policy.data.episode_bag import EpisodeBagReader
from germ_policy.modules.text_encoder import TextEncoder
from germ_policy.policies.germ.modeling_germ import load_pretrained, resolve_checkpoint

DEFAULT_TRAIN = ["bags/v28/demo", "bags/v28/demo2", "bags/v28/demo3", "bags/v28/dart2"]
DEFAULT_TEST = ["bags/v28/heldout_stop"]
L2_GRID = (1e-2, 1e-1, 1.0, 10.0, 100.0, 1000.0)   # x |w|^2 / steps: the history has 6144 features
SIDES = ("left", "centre", "right")      # the probes' classes: ball_pass_sides less PASS_LEFT
STEPPING = 0.05                          # m/s: the expert steps sideways


def read_stop_episodes(roots: list[str], history: int) -> list[dict]:
    """Per stop episode: frames, instruction, labelled steps, their history windows, the expert's vy,
    and the privileged drift (ball bearings and robot headings over each window)."""
    ds = EpisodeDataset(roots, families=("stop",), progress=False)
    out = []
    for entry in tqdm(ds.episodes, desc=f"read {', '.join(Path(r).name for r in roots)}", unit="episode"):
        m = entry.episode
        with EpisodeBagReader(entry.path) as r:
            steps = r.read_steps(odom=True)
        per_step = steps.frame_index_per_step()
        frame_t = steps.frame_t[per_step]
        labels = gl.ball_pass_sides(m.family, m.seed, m.instruction, frame_t, steps.odom_t, steps.odom_pose,
                                    steps.start_t)
        keep = np.flatnonzero(labels != gl.UNKNOWN)
        if not len(keep):
            continue
        scene = gl.regenerated_scene(m.family, int(m.seed), m.instruction)
        base, yaw = gl.poses_at(frame_t, steps.odom_t, steps.odom_pose)
        d = scene.ball_roll((frame_t - steps.start_t) * 1e-9) - base
        bearing = gl.wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - yaw)
        windows = np.clip(keep[:, None] + np.arange(1 - history, 1)[None, :], 0, None)      # oldest first
        drift = np.concatenate([bearing[windows], gl.wrap_angle(yaw[windows] - yaw[keep][:, None])], axis=1)
        c, s = np.cos(yaw[keep])[:, None], np.sin(yaw[keep])[:, None]
        dx, dy = (base[windows] - base[keep][:, None]).transpose(2, 0, 1)
        moved = np.concatenate([c * dx + s * dy, c * dy - s * dx], axis=1)   # in the current body frame
        before = np.clip(windows - 1, 0, None)                 # the commands that led to each frame
        past_commands = steps.commands[before][:, :, :3].reshape(len(keep), -1)
        not_stepped = np.abs(steps.commands[before][:, :, 1]).max(axis=1) <= STEPPING
        out.append({"frames": steps.frames[per_step], "instruction": m.instruction, "steps": keep,
                    "windows": windows, "label": labels[keep] - gl.PASS_LEFT,     # 0 left, 1 centre, 2 right
                    "vy": steps.commands[keep, 1], "bearing": bearing[keep, None], "drift": drift,
                    "drift_moved": np.concatenate([drift, moved], axis=1),
                    "past_commands": past_commands, "not_stepped": not_stepped,
                    "episode": entry.name})
    return out


@torch.no_grad()
def token_features(model, text: TextEncoder, episodes: list[dict]) -> tuple[np.ndarray, np.ndarray]:
    """(current frame's tokens [N, S*d], the history's tokens [N, H*S*d]) of every labelled step."""
    current, hist = [], []
    for ep in tqdm(episodes, desc="tokens", unit="episode"):
        frames = torch.from_numpy(np.ascontiguousarray(ep["frames"]))[:, None]
        emb = text.encode([ep["instruction"]]).expand(len(frames), -1)
        tok = model.frame_tokens(frames, emb)[:, 0].flatten(1).float().numpy()          # [T, S*d]
        current.append(tok[ep["steps"]])
        hist.append(tok[ep["windows"]].reshape(len(ep["steps"]), -1))
    return np.concatenate(current), np.concatenate(hist)


def fit_probe(x: np.ndarray, y: np.ndarray, l2: float, iters: int = 200) -> tuple[torch.Tensor, torch.Tensor]:
    """Softmax regression on standardised features (full-batch L-BFGS): (weights, bias)."""
    xt, yt = torch.from_numpy(x).float(), torch.from_numpy(y)
    w = torch.zeros(x.shape[1], len(SIDES), requires_grad=True)
    b = torch.zeros(len(SIDES), requires_grad=True)
    opt = torch.optim.LBFGS([w, b], max_iter=iters, line_search_fn="strong_wolfe")

    def closure():
        opt.zero_grad()
        loss = torch.nn.functional.cross_entropy(xt @ w + b, yt) + l2 * (w * w).sum() / len(y)
        loss.backward()
        return loss

    opt.step(closure)
    return w.detach(), b.detach()


def accuracy(w, b, x, y) -> float:
    return float(((torch.from_numpy(x).float() @ w + b).argmax(1).numpy() == y).mean())


def probe(x_train, y_train, groups, x_test, y_test, not_stepped) -> dict:
    """Pick the L2 weight on a fifth of the training episodes, refit on all, score the test steps
    (all, and apart those before and after the expert's first sidestep in the window)."""
    mean, std = x_train.mean(0), x_train.std(0) + 1e-6
    xs, xt = (x_train - mean) / std, (x_test - mean) / std
    val = groups % 5 == 0
    scores = {l2: accuracy(*fit_probe(xs[~val], y_train[~val], l2), xs[val], y_train[val]) for l2 in L2_GRID}
    best = max(scores, key=scores.get)
    w, b = fit_probe(xs, y_train, best)
    return {"val": scores[best], "l2": best, "train": accuracy(w, b, xs, y_train), "test": accuracy(w, b, xt, y_test),
            "before": accuracy(w, b, xt[not_stepped], y_test[not_stepped]),
            "after": accuracy(w, b, xt[~not_stepped], y_test[~not_stepped])}


def stacked(episodes: list[dict], key: str) -> np.ndarray:
    return np.concatenate([ep[key] for ep in episodes])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--run", action="append", default=None, help="run or checkpoint (default checkpoints/germ_tiny)")
    p.add_argument("--train", action="append", default=None, help=f"bag folder (default {' '.join(DEFAULT_TRAIN)})")
    p.add_argument("--test", action="append", default=None, help=f"bag folder (default {' '.join(DEFAULT_TEST)})")
    p.add_argument("--threads", type=int, default=2)
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    t0 = time.monotonic()
    runs = a.run or ["checkpoints/germ_tiny"]
    models = {run: load_pretrained(resolve_checkpoint(run)).eval() for run in runs}
    history = {m.config.history for m in models.values()}
    if len(history) != 1:
        raise SystemExit(f"the runs' image histories differ ({sorted(history)}): probe them one by one")
    H = history.pop()
    train, test = read_stop_episodes(a.train or DEFAULT_TRAIN, H), read_stop_episodes(a.test or DEFAULT_TEST, H)
    if not train or not test:
        raise SystemExit("no labelled stop steps in the training or the test bags")
    y_train, y_test = stacked(train, "label"), stacked(test, "label")
    groups = np.repeat(np.arange(len(train)), [len(ep["label"]) for ep in train])
    not_stepped = stacked(test, "not_stepped")

    def fit(x_train, x_test):
        return probe(x_train, y_train, groups, x_test, y_test, not_stepped)

    privileged = {  # row: (episode field, figure name)
        "true bearing, current frame": ("bearing", "bearing_current"),
        f"true bearings + headings, {H} frames": ("drift", "bearing_history"),
        f"true bearings + headings + own motion, {H} frames": ("drift_moved", "bearing_motion"),
        f"the expert's own past commands (vx, vy, wz), {H} frames": ("past_commands", "expert_commands")}
    rows = {name: fit(stacked(train, key), stacked(test, key)) for name, (key, _) in privileged.items()}
    text = TextEncoder()
    for run, model in models.items():
        cur_tr, hist_tr = token_features(model, text, train)
        cur_te, hist_te = token_features(model, text, test)
        rows[f"{run}: tokens, current frame"] = fit(cur_tr, cur_te)
        rows[f"{run}: tokens, {H} frames"] = fit(hist_tr, hist_te)
    vy = stacked(test, "vy")
    side = y_test != SIDES.index("centre")
    stepping = side & (np.abs(vy) > STEPPING)
    towards = np.where(vy > 0, SIDES.index("left"), SIDES.index("right"))     # vy > 0: to the left
    expert_side = float((towards[stepping] == y_test[stepping]).mean())
    expert_still = float((np.abs(vy[~side]) <= STEPPING).mean())
    shares = np.bincount(y_test, minlength=len(SIDES)) / len(y_test)

    print(f"\nWhere the stop ball will pass, {len(y_train)} training steps ({len(train)} episodes), "
          f"{len(y_test)} test steps ({len(test)} episodes); {time.monotonic() - t0:.0f} s")
    print("test steps: " + ", ".join(f"{n} {f:.3f}" for n, f in zip(SIDES, shares))
          + f"; the expert steps to the ball's side on {expert_side:.3f} of its {int(stepping.sum())} sideways "
          f"left / right steps and stands (|vy| <= {STEPPING}) on {expert_still:.3f} of the centre ones; "
          f"{int(not_stepped.sum())} test steps come before its first sidestep in the window (majority "
          f"{np.bincount(y_test[not_stepped], minlength=len(SIDES)).max() / max(int(not_stepped.sum()), 1):.3f})\n")
    print(f"{'features':<72}{'L2':>8}{'train':>8}{'val':>8}{'test':>8}{'before':>8}{'after':>8}")
    for name, r in rows.items():
        print(f"{name:<72}{r['l2']:>8g}{r['train']:>8.3f}{r['val']:>8.3f}{r['test']:>8.3f}"
              f"{r['before']:>8.3f}{r['after']:>8.3f}")
    print("before / after: test steps before / after the expert's first sidestep in the window")
    figures = {"train_steps": int(len(y_train)), "test_steps": int(len(y_test)), "majority_frac": round(shares.max(), 3),
               "expert_side_frac": round(expert_side, 3), "expert_still_frac": round(expert_still, 3),
               "not_stepped_test_steps": int(not_stepped.sum())}
    for name, (_, figure) in privileged.items():
        for part in ("test", "before", "after"):
            figures[f"{figure}_{part}_frac"] = round(rows[name][part], 3)
    for run in runs:
        name = Path(run).name
        for part in ("test", "before", "after"):
            figures[f"{name}_tokens_current_{part}_frac"] = round(rows[f"{run}: tokens, current frame"][part], 3)
            figures[f"{name}_tokens_history_{part}_frac"] = round(rows[f"{run}: tokens, {H} frames"][part], 3)
    print(json.dumps(figures))


if __name__ == "__main__":
    main()

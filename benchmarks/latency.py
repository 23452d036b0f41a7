"""Policy decision latency: one greedy decode of all 12 dims (KV cache) on one CPU thread.

Each call brings one new camera frame (as at 5 Hz with a 6-frame history; the
other frames' tokens are cached) and decodes the 12 action dims.  The policy decodes
its one-token steps in NumPy on CPU (policies/germ/numpy_decode.py); the rows marked
"torch" decode the same model with GermModel.greedy_decode, in the same run, and the
ratio between them is the NumPy path's gain.

    source tools/env.sh && python benchmarks/latency.py [--calls 50] [--paper-calls 8]
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch


def measure(preset: str, model: str, calls: int, warmup: int = 3, **overrides) -> dict[str, dict]:
    """The same model decoded both ways, calls interleaved (a busy moment of the shared cores
    hits both alike) -> {"numpy": figures, "torch": figures}.  ``overrides``: GermConfig fields."""
    from germ_policy.policies.germ.configuration_germ import GermConfig
    from germ_policy.policies.germ.modeling_germ import GermModel, GermPolicy

    cfg = GermConfig.from_preset(preset, model, pretrained_backbone=False, **overrides)
    torch.manual_seed(0)
    net = GermModel(cfg).eval()
    policies = {"numpy": GermPolicy(net), "torch": GermPolicy(net, numpy_decode=False)}
    assert policies["numpy"].numpy_decoder is not None
    h, w = cfg.image_size
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 255, (h, w, 3), dtype=np.uint8) for _ in range(cfg.history)]
    text = "Go to the red cube quickly with a trotting gait."
    times = {name: [] for name in policies}
    cpu = {name: 0.0 for name in policies}
    for i in range(warmup + calls):
        frames = frames[1:] + [rng.integers(0, 255, (h, w, 3), dtype=np.uint8)]
        for name, policy in policies.items():
            t0, c0 = time.perf_counter(), time.process_time()
            policy.act(np.stack(frames), text)
            if i >= warmup:
                times[name].append((time.perf_counter() - t0) * 1000)
                cpu[name] += time.process_time() - c0
    out = {}
    for name, ts in times.items():
        p50 = float(np.percentile(ts, 50))
        # CPU time of all the process's threads per wall second: ~1 when one thread did the work
        out[name] = {"p50_ms": p50, "p95_ms": float(np.percentile(ts, 95)), "hz": 1000.0 / p50,
                     "cpu_per_wall": cpu[name] * 1000 / sum(ts)}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=50)
    ap.add_argument("--paper-calls", type=int, default=8)
    args = ap.parse_args()
    torch.set_num_threads(1)
    rows = []
    # "germ_os16": the encoder at output stride 16 (an 8 x 8 map at 128 px, docs/germ_model.md)
    for preset, model, calls, warmup, over in (
            ("tiny", "germ", args.calls, 3, {}), ("tiny", "rt1", args.calls, 3, {}),
            ("tiny", "germ_os16", args.calls, 3, {"output_stride": 16}), ("paper", "germ", args.paper_calls, 1, {})):
        both = measure(preset, model.removesuffix("_os16"), calls, warmup, **over)
        rows += [(preset, model, path, both[path]) for path in ("numpy", "torch")]
    print(f"{'preset':<8} {'model':<9} {'decode':<7} {'p50 ms':>9} {'p95 ms':>9} {'rate Hz':>8} {'cpu/wall':>9}"
          "   (1 CPU thread, 12 dims, KV cache)")
    for preset, model, path, r in rows:
        print(f"{preset:<8} {model:<9} {path:<7} {r['p50_ms']:>9.1f} {r['p95_ms']:>9.1f} {r['hz']:>8.1f}"
              f" {r['cpu_per_wall']:>9.2f}")
    out = {}
    for preset, model, path, r in rows:
        key = f"{preset}_{model}" + ("_torch_decode" if path == "torch" else "")
        out[f"{key}_p50_ms"] = round(r["p50_ms"], 1)
        out[f"{key}_p95_ms"] = round(r["p95_ms"], 1)
        out[f"{key}_rate_hz"] = round(r["hz"], 2)
    for preset, model in (("tiny", "germ"), ("tiny", "rt1"), ("tiny", "germ_os16"), ("paper", "germ")):
        key = f"{preset}_{model}"
        out[f"{key}_numpy_speedup_x"] = round(out[f"{key}_torch_decode_p50_ms"] / out[f"{key}_p50_ms"], 2)
        print(f"{preset} {model}: a decision with NumPy decoding {out[f'{key}_numpy_speedup_x']:.2f}x faster (p50)")
    print(json.dumps(out))


if __name__ == "__main__":
    main()

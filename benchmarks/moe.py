"""Sparse MoE layer vs a dense FFN with the same active parameters, and tiny-preset training speed.

    python benchmarks/moe.py [--quick] [--layers-only]

1. MoE FFN (8 experts, top-2, hidden h) against a dense FFN of hidden 2h (the
   same parameters per token), forward on CPU, one thread, at 1 token (greedy
   decoding) and 256 tokens (training-sized), for the paper's width (512,
   h=896) and the tiny preset's (128, h=128).  Goals: <= 1.3x at 1 token,
   <= 1.1x at 256 tokens.  Least thread CPU time of many interleaved calls (the
   cores are shared, see best_times).  At 1 token also the same two layers as the
   policy runs them when it decodes on CPU (NumPy, policies/germ/numpy_decode.py).
   Also, without a goal, one training step of the layer alone (train mode,
   forward + backward) at 256 tokens.
   And the matmul floor at 256 tokens under each GEMM library this machine has (MKL through
   torch, MKL with pre-packed weights, oneDNN with its own weight layout, OpenBLAS through
   NumPy), each against the dense FFN's matmuls in the same library: whether another library
   makes ~64-row GEMMs cheaper per flop than 256-row ones.
2. Tiny preset training throughput (samples/s, batch 16, --train-threads, default 2) of `germ`
   (MoE + Q-learning: online + EMA target network) and `rt1` (dense +
   imitation) on synthetic 128 px episodes, frozen-feature cache warm.
Last line: one JSON object of the figures.
"""
from __future__ import annotations

import argparse
import json
import time

import torch

from threadpoolctl import threadpool_limits

from germ_policy.modules.moe import DenseFFN, GroupedAddmm, SparseMoE
from germ_policy.modules.transformer import DecoderBlock
from germ_policy.policies.germ.numpy_decode import NumpyDecoderLayer


def best_times(fns, calls: int, rounds: int) -> list[float]:
    """Least time per call of each function, in thread CPU time, measured interleaved.

    The cores are shared with other jobs: wall-clock time would mostly measure how long
    this thread waited for a core.  With torch at one thread all the work runs on the
    calling thread, so its CPU time is the cost of the call; interleaving makes the
    remaining interference (shared caches, memory bandwidth) hit every function alike."""
    for fn in fns:
        for _ in range(3):
            fn()
    best = [float("inf")] * len(fns)
    for _ in range(rounds):
        for i, fn in enumerate(fns):
            t = time.thread_time()
            for _ in range(calls):
                fn()
            best[i] = min(best[i], (time.thread_time() - t) / calls)
    return best


def routed_moe(d: int, h: int) -> SparseMoE:
    """A seeded MoE layer with a trained-looking router: tokens spread over the experts."""
    torch.manual_seed(0)
    moe = SparseMoE(d, h, num_experts=8, top_k=2).eval()
    with torch.no_grad():
        moe.w_gate.normal_()
    return moe


def grouped_rows(moe: SparseMoE, x: torch.Tensor) -> tuple[torch.Tensor, list[int]]:
    """x's rows copied once per routing slot and sorted by expert, and each expert's row count."""
    with torch.no_grad():
        flat = moe.route(x, with_probs=False).experts.flatten()
    counts = torch.bincount(flat, minlength=moe.num_experts).tolist()
    return x[flat.argsort(stable=True) // moe.top_k], counts


def bench_layers(rounds: int) -> dict:
    torch.set_num_threads(1)
    threadpool_limits(1, user_api="blas")  # NumPy's BLAS too: thread CPU time counts only this thread
    out = {}
    print(f"{'layer':<22} {'tokens':>6} {'mode':<18} {'moe_ms':>9} {'dense_ms':>9} {'ratio':>7}  goal")

    def row(name, tokens, mode, key, tm, td, goal=None):
        out.update({f"{key}_moe_ms": round(tm * 1e3, 4), f"{key}_dense_ms": round(td * 1e3, 4),
                    f"{key}_ratio_x": round(tm / td, 3)})
        verdict = "-" if goal is None else f"<= {goal}x {'ok' if tm / td <= goal else 'MISSED'}"
        print(f"{name:<22} {tokens:>6} {mode:<18} {tm * 1e3:>9.4f} {td * 1e3:>9.4f} {tm / td:>6.2f}x  {verdict}")

    for name, d, h in (("paper d512 h896", 512, 896), ("tiny d128 h128", 128, 128)):
        moe = routed_moe(d, h)
        dense = DenseFFN(d, 2 * h).eval()  # same active parameters: k experts of width h = one of 2h
        width = name.split()[0]
        with torch.no_grad():
            x = torch.randn(1, d)
            tm, td = best_times([lambda: moe(x), lambda: dense(x)], 20, rounds)
            row(name, 1, "eval no_grad fwd", f"{width}_1tok", tm, td, 1.3)
            # The same layers as the policy runs them when it decodes (numpy_decode.py).
            np_moe, np_dense = (NumpyDecoderLayer(DecoderBlock(d, 8, ffn), 1) for ffn in (moe, dense))
            a = x[0].numpy()
            tm, td = best_times([lambda: np_moe.ffn(a), lambda: np_dense.ffn(a)], 20, rounds)
            row(name, 1, "numpy (decoding)", f"{width}_1tok_numpy", tm, td, 1.3)
            # The layer and its matmul floor in the same rounds, so that both see the same load.
            x = torch.randn(256, d)
            experts_mm, hot_mm, dense_mm = matmuls_only(moe, dense, x)
            tm, td, tfm, thm, tfd = best_times([lambda: moe(x), lambda: dense(x), experts_mm, hot_mm, dense_mm],
                                               1, rounds)
            row(name, 256, "eval no_grad fwd", f"{width}_256tok", tm, td, 1.1)
            row(name, 256, "matmuls only", f"{width}_256tok_matmuls", tfm, tfd)
            row(name, 256, "matmuls, 1 expert", f"{width}_256tok_matmuls_one_expert", thm, tfd)

        moe.train(), dense.train()  # training: noisy gating, balancing loss, backward

        def step(m):
            y, aux = m(x)
            m.zero_grad(set_to_none=True)
            (y.square().mean() + aux).backward()
        tm, td = best_times([lambda: step(moe), lambda: step(dense)], 1, max(rounds // 3, 3))
        row(name, 256, "train fwd+bwd", f"{width}_256tok_train", tm, td)
    return out


def matmuls_only(moe: SparseMoE, dense: DenseFFN, x: torch.Tensor):
    """The floor under the dispatch: only the 2E expert matmuls on rows already grouped by
    expert, and the dense FFN's 2 matmuls (same multiply-adds).  What the whole layer costs
    above this ratio is routing, gather, GELU and scatter.

    Also the same grouped matmuls with every group using expert 0's weights (3.7 MB at the
    paper's width, which stay in L2): the same GEMM shapes without the 4x weight bytes that
    8 experts bring.  What the real experts cost above that is moving their weights."""
    xs, counts = grouped_rows(moe, x)
    h, ys = xs.new_empty(xs.shape[0], moe.w1.shape[2]), torch.empty_like(xs)
    hd, yd = x.new_empty(x.shape[0], dense.fc1.out_features), torch.empty_like(x)

    def experts_mm(w1=moe.w1, b1=moe.b1, w2=moe.w2, b2=moe.b2):
        GroupedAddmm.apply(xs, w1, b1, counts, h)
        GroupedAddmm.apply(h, w2, b2, counts, ys)

    hot = [p[:1].expand_as(p) for p in (moe.w1, moe.b1, moe.w2, moe.b2)]  # views, no copies

    def one_expert_mm():
        experts_mm(*hot)

    def dense_mm():
        torch.addmm(dense.fc1.bias, x, dense.fc1.weight.T, out=hd)
        torch.addmm(dense.fc2.bias, hd, dense.fc2.weight.T, out=yd)
    return experts_mm, one_expert_mm, dense_mm


def gemm_libraries(rounds: int) -> dict:
    """Paper width, 256 tokens routed as in bench_layers: the 2E expert matmuls on their grouped
    rows against the dense FFN's 2, without bias or GELU, in each library.  A library this
    build lacks prints n/a."""
    import numpy as np
    d, h = 512, 896
    moe = routed_moe(d, h)
    x = torch.randn(256, d)
    xs, counts = grouped_rows(moe, x)
    w1 = [w.detach().clone() for w in moe.w1]                 # [in, out] each
    w2 = [w.detach().clone() for w in moe.w2]
    dw1, dw2 = torch.cat(w1, 1)[:, :2 * h].clone(), torch.cat(w2, 0)[:2 * h].clone()  # a dense FFN's shapes
    groups = xs.split(counts)

    def pair(mm, prep):
        """(dense, experts) callables: mm(rows, prepared weight) in one library."""
        p1, p2 = prep(dw1, len(x)), prep(dw2, len(x))
        e1, e2 = [prep(w, len(g)) for w, g in zip(w1, groups)], [prep(w, len(g)) for w, g in zip(w2, groups)]
        xd, xg = prep.rows(x), [prep.rows(g) for g in groups]
        return (lambda: mm(mm(xd, p1), p2),
                lambda: [mm(mm(g, a), b) for g, a, b in zip(xg, e1, e2)])

    class Same:  # weights and rows as they are; prep(w, rows it will multiply)
        def __call__(self, w, n): return w
        def rows(self, t): return t

    class Transposed(Same):  # [out, in], as nn.Linear stores them
        def __call__(self, w, n): return w.T.contiguous()

    class Numpy(Same):
        def __call__(self, w, n): return w.numpy()
        def rows(self, t): return t.numpy()

    class MklPacked(Same):  # MKL's packed-GEMM format, packed for the row count it meets
        def __call__(self, w, n):
            wt = w.T.contiguous()
            return wt, torch.ops.mkl._mkl_reorder_linear_weight(wt, n)

    class OneDnn(Same):
        def __call__(self, w, n): return w.T.contiguous().to_mkldnn()

    zero_bias = {n: torch.zeros(n) for n in (d, h, 2 * h)}
    libraries = {
        "mkl_addmm": (torch.mm, Same()),
        "mkl_linear": (lambda a, w: torch.nn.functional.linear(a, w), Transposed()),
        "mkl_packed": (lambda a, w: torch.ops.mkl._mkl_linear(a, w[1], w[0], zero_bias[w[0].shape[0]], a.shape[0]),
                       MklPacked()),
        "onednn": (lambda a, w: torch.ops.mkldnn._linear_pointwise(a, w, None, "none", [], ""), OneDnn()),
        "openblas_numpy": (np.matmul, Numpy()),
    }
    out = {}
    print(f"\n{'GEMM library (256 tok)':<22} {'experts_ms':>10} {'dense_ms':>9} {'ratio':>7}")
    for name, (mm, prep) in libraries.items():
        try:
            fns = pair(mm, prep)
            for f in fns:
                f()
        except (RuntimeError, AttributeError, NotImplementedError) as exc:
            print(f"{name:<22} {'n/a':>10} ({type(exc).__name__})")
            continue
        te, td = best_times(fns[::-1], 1, rounds)
        out[f"paper_256tok_matmuls_{name}_ratio_x"] = round(te / td, 3)
        out[f"paper_256tok_matmuls_{name}_experts_ms"] = round(te * 1e3, 3)
        print(f"{name:<22} {te * 1e3:>10.3f} {td * 1e3:>9.3f} {te / td:>6.2f}x")
    return out


def bench_training(steps: int, batch: int = 16, threads: int = 2) -> dict:
    from germ_policy.policies.germ.configuration_germ import GermConfig
    from germ_policy.policies.germ.modeling_germ import GermModel
    from germ_policy.synthetic_dataset import SyntheticEpisodeDataset, collate
    from germ_policy.train import TrainConfig, TrainingObjective, make_optimizer

    torch.set_num_threads(threads)
    ds = SyntheticEpisodeDataset(6, seed=0, image_size=(128, 128))
    g = torch.Generator().manual_seed(0)
    batches = [collate([ds[int(i)] for i in torch.randint(0, len(ds), (batch,), generator=g)]) for _ in range(steps + 1)]
    out = {}
    print(f"\n{'model (tiny, 128 px)':<22} {'batch':>6} {'threads':>7} {'samples/s':>10} {'s/step':>8}")
    for name in ("germ", "rt1"):
        torch.manual_seed(0)
        model = GermModel(GermConfig.from_preset("tiny", name)).train()
        obj = TrainingObjective(model, TrainConfig())
        opt = make_optimizer(model, TrainConfig())
        text = torch.randn(batch, 384)

        def step(b):
            loss, _ = obj(b["images"], text, b["actions"], b["reward"], b["done"], b["mc_return"])
            opt.zero_grad()
            loss.backward()
            opt.step()
            obj.update_target()

        for b in batches:  # warm the frozen-feature cache (every frame seen once, as after epoch 1)
            with torch.no_grad():
                model.frame_tokens(b["images"], text)
        step(batches[0])
        t = time.perf_counter()
        for b in batches[1:]:
            step(b)
        dt = (time.perf_counter() - t) / steps
        out[f"tiny_{name}_train_{threads}thr_samples_per_s"] = round(batch / dt, 2)
        print(f"{name:<22} {batch:>6} {threads:>7} {batch / dt:>10.2f} {dt:>8.3f}")
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="fewer repeats and steps")
    p.add_argument("--layers-only", action="store_true", help="skip the (slow) training measurement")
    p.add_argument("--train-threads", type=int, default=2, help="torch threads of the training measurement")
    a = p.parse_args()
    figures = bench_layers(rounds=15 if a.quick else 100)
    figures.update(gemm_libraries(rounds=10 if a.quick else 60))
    if not a.layers_only:
        figures.update(bench_training(steps=3 if a.quick else 8, threads=a.train_threads))
    print(json.dumps(figures))


if __name__ == "__main__":
    main()

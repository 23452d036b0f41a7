"""`germ model-info`: total and active parameters per component of a preset and model.

"Active" counts what one token uses: every parameter, except that a sparse MoE
layer contributes its router plus top_k / num_experts of its experts.  The
frozen sentence encoder (all-MiniLM-L6-v2, 22.7 M) is not part of the model's
weights and is listed apart, as the paper's table leaves out its text encoder.
"""
from __future__ import annotations

import argparse
import json

import torch

from .policies.germ.configuration_germ import MODELS, PRESETS, GermConfig, parse_overrides

# GeRM paper, parameter table (millions): total / active.
PAPER_TABLE = {"germ": (83.48, 39.31), "rt1": (33.50, 33.50)}
TEXT_ENCODER_PARAMS = 22_713_216  # all-MiniLM-L6-v2 (measured)


def _n(params) -> int:
    return sum(p.numel() for p in params)


def count_parameters(model) -> list[dict]:
    """Rows of {component, total, active, trainable} for a GermModel."""
    c = model.config
    enc = model.encoder
    film = _n(enc.films.parameters())
    backbone = [p for n, p in enc.net.named_parameters()]
    rows = [
        dict(component=f"image encoder {c.backbone} ({c.frozen_blocks} blocks frozen)", total=_n(backbone),
             trainable=_n(p for p in backbone if p.requires_grad)),
        dict(component=f"FiLM ({len(enc.films)} layers, after each trainable MBConv)", total=film, trainable=film),
        dict(component="1x1 projection + TokenLearner", total=_n(enc.proj.parameters()) + _n(model.token_learner.parameters())),
        dict(component="action / position / start embeddings",
             total=_n(model.action_embed.parameters()) + model.pos_embed.numel() + model.start_token.numel()
             + (model.action_code.numel() if model.action_code is not None else 0)),
    ]
    attn = norms = ffn_total = ffn_active = router = 0
    for blk in model.decoder.blocks:
        attn += _n(blk.attn.parameters())
        norms += _n(blk.ln1.parameters()) + _n(blk.ln2.parameters())
        f = blk.ffn
        if hasattr(f, "w_gate"):
            experts = _n([f.w1, f.b1, f.w2, f.b2])
            router += f.w_gate.numel() + f.w_noise.numel()
            ffn_total += experts
            ffn_active += experts * f.top_k // f.num_experts
        else:
            ffn_total += _n(f.parameters())
            ffn_active += _n(f.parameters())
    norms += _n(model.decoder.ln_f.parameters())
    rows += [
        dict(component=f"decoder self-attention ({c.num_layers} layers, {c.num_heads} heads, d={c.d_model})", total=attn),
        dict(component="decoder LayerNorms", total=norms),
    ]
    if c.use_moe:
        rows += [
            dict(component=f"MoE experts ({c.num_experts} x {c.num_layers} layers, hidden {c.expert_hidden}, top-{c.top_k})",
                 total=ffn_total, active=ffn_active),
            dict(component="MoE routers (gate + noise)", total=router),
        ]
    else:
        rows.append(dict(component=f"dense FFN ({c.num_layers} layers, hidden {c.dense_hidden})", total=ffn_total))
    rows.append(dict(component=f"action head (d -> {c.num_bins} bins)", total=_n(model.head.parameters())))
    for r in rows:
        r.setdefault("active", r["total"])
        r.setdefault("trainable", r["total"])
    total = sum(r["total"] for r in rows)
    if total != _n(model.parameters()):
        raise AssertionError("model-info missed some parameters")
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="germ model-info", description=__doc__.split("\n")[0])
    p.add_argument("--preset", choices=PRESETS, default="paper")
    p.add_argument("--model", choices=MODELS, action="append",
                   help="model(s) to count (repeatable; default: germ and rt1)")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="override a config field as `germ train --set` does, e.g. --set d_model=256")
    p.add_argument("--json", action="store_true", help="also print one JSON object as the last line")
    a = p.parse_args(argv)
    from .policies.germ.modeling_germ import GermModel
    try:
        overrides = parse_overrides(a.set)
        configs = {name: GermConfig.from_preset(a.preset, name, **{"pretrained_backbone": False, **overrides})
                   for name in a.model or ["germ", "rt1"]}
    except (TypeError, ValueError) as exc:
        p.error(str(exc))
    torch.manual_seed(0)
    summary = {}
    for name, cfg in configs.items():
        model = GermModel(cfg)
        rows = count_parameters(model)
        total = sum(r["total"] for r in rows)
        active = sum(r["active"] for r in rows)
        trainable = sum(r["trainable"] for r in rows)
        print(f"\n{name} / preset {a.preset}" + "".join(f", {item}" for item in a.set))
        print(f"  {'component':<72} {'total':>11} {'active':>11}")
        for r in rows:
            print(f"  {r['component']:<72} {r['total'] / 1e6:>10.2f}M {r['active'] / 1e6:>10.2f}M")
        print(f"  {'TOTAL':<72} {total / 1e6:>10.2f}M {active / 1e6:>10.2f}M   (trainable {trainable / 1e6:.2f}M)")
        print(f"  {'frozen sentence encoder all-MiniLM-L6-v2 (not counted)':<72} {TEXT_ENCODER_PARAMS / 1e6:>10.2f}M")
        if a.preset == "paper" and name in PAPER_TABLE:
            pt, pa = PAPER_TABLE[name]
            print(f"  paper: {pt:.2f}M total / {pa:.2f}M active  ->  ours differ by "
                  f"{100 * (total / 1e6 - pt) / pt:+.1f}% / {100 * (active / 1e6 - pa) / pa:+.1f}%")
        summary[name] = {"total_m": round(total / 1e6, 3), "active_m": round(active / 1e6, 3)}
    if a.json:
        print(json.dumps({f"{k}_{m}": v for k, d in summary.items() for m, v in d.items()}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

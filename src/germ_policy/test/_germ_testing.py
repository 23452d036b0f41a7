"""Shared helpers of the GeRM tests: a small model configuration that builds in well under a second."""
from __future__ import annotations

import torch

from germ_policy.policies.germ.configuration_germ import GermConfig

torch.set_num_threads(1)  # 2 shared cores: one thread per test process

SMALL = dict(d_model=32, num_layers=2, num_heads=2, expert_hidden=32, dense_hidden=64,
             image_size=(64, 64), tokens_per_image=4, token_learner_hidden=16)


def small_config(model: str = "germ", **overrides) -> GermConfig:
    return GermConfig.from_preset("tiny", model, **{**SMALL, **overrides})


def never_terminates(model):
    """A random model says terminate on about half its decisions, and a policy that has said it
    stands from then on; tests of the running policy want it to keep deciding. The head is
    shared by all dims, so this also rules out the last bin of every other dim."""
    with torch.no_grad():
        model.head.bias[-1] = -1e4
    return model


def trained_looking(model, seed: int = 1):
    """Gates start at zero (every expert ties); spread them as training does, so that the
    top-2 choice is decided by the token, and give the head distinct biases."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for blk in model.decoder.blocks:
            if hasattr(blk.ffn, "w_gate"):
                blk.ffn.w_gate.copy_(torch.randn(blk.ffn.w_gate.shape, generator=g))
        model.head.bias.copy_(torch.randn(model.head.bias.shape, generator=g))
    return model


def random_batch(cfg: GermConfig, batch: int = 2, frames: int | None = None, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    F = cfg.history + 1 if frames is None else frames
    images = torch.randint(0, 256, (batch, F, 48, 48, 3), dtype=torch.uint8, generator=g)
    text = torch.randn(batch, cfg.text_dim, generator=g)
    actions = torch.randint(0, cfg.num_bins, (batch, cfg.action_dims), generator=g)
    return images, text, actions


def ddp_worker(rank: int, world: int, rdv: str, batch_path: str, out_dir: str) -> None:
    """One DDP rank: the trainer's objective on this rank's half of the batch; saves its gradients."""
    import torch.distributed as dist
    from torch.nn.parallel import DistributedDataParallel

    from germ_policy.policies.germ.modeling_germ import GermModel
    from germ_policy.train import TrainConfig, TrainingObjective

    dist.init_process_group("gloo", init_method=f"file://{rdv}", rank=rank, world_size=world)
    batch = torch.load(batch_path, weights_only=True)
    torch.manual_seed(0)
    model = GermModel(small_config("germ", noisy_gating=False)).train()
    objective = TrainingObjective(model, TrainConfig(aux_weight=0.0))
    net = DistributedDataParallel(objective, find_unused_parameters=True)
    part = {k: v[rank::world] for k, v in batch.items()}
    loss, _ = net(part["images"], part["text"], part["actions"], part["reward"], part["done"], part["mc_return"])
    loss.backward()
    grads = {n: p.grad.clone() for n, p in model.named_parameters() if p.grad is not None}
    torch.save(grads, f"{out_dir}/grads_{rank}.pt")
    dist.destroy_process_group()

import pytest
import torch
from torch.utils.flop_counter import FlopCounterMode

from germ_policy.modules.moe import DenseFFN, GroupedAddmm, SparseMoE


def make_moe(seed=0, top_k=2, **kw):
    torch.manual_seed(seed)
    moe = SparseMoE(16, 24, num_experts=8, top_k=top_k, **kw)
    with torch.no_grad():
        moe.w_gate.normal_()  # a router with opinions
    return moe


def test_each_token_uses_exactly_its_top2_experts():
    moe = make_moe().eval()
    x = torch.randn(37, 16)
    y, _ = moe(x)
    r = moe.route(x)
    assert r.experts.shape == (37, 2) and torch.all(r.experts[:, 0] != r.experts[:, 1])
    manual = torch.stack([
        sum(r.weights[t, j] * moe.expert(int(e), x[t:t + 1])[0] for j, e in enumerate(r.experts[t]))
        for t in range(37)])
    torch.testing.assert_close(y, manual, rtol=1e-5, atol=1e-5)
    # Changing an expert no token picked leaves the output unchanged; changing a picked one does not.
    used = set(r.experts.flatten().tolist())
    x1 = x[:1]
    r1 = moe.route(x1)
    unused = next(e for e in range(8) if e not in set(r1.experts.flatten().tolist()))
    before, _ = moe(x1)
    with torch.no_grad():
        moe.w1[unused] += 1.0
    torch.testing.assert_close(moe(x1)[0], before)
    with torch.no_grad():
        moe.w1[int(r1.experts[0, 0])] += 1.0
    assert not torch.allclose(moe(x1)[0], before)
    assert len(used) > 2


def test_decoding_path_follows_new_weights_dtypes_and_copies():
    # The one-token path keeps views of each expert between calls: they must not go stale.
    import copy
    moe = make_moe().eval()
    x = torch.randn(1, 16)
    with torch.no_grad():
        moe(x)
        other = make_moe(seed=1).eval()
        moe.load_state_dict(other.state_dict())            # copied in place: same storage
        torch.testing.assert_close(moe(x)[0], reference(moe, x, moe.route(x)))
        twin = copy.deepcopy(moe)                           # the EMA target network is a deepcopy
        assert "_views" not in twin.__dict__
        twin.w2.mul_(2.0)
        torch.testing.assert_close(twin(x)[0], reference(twin, x, twin.route(x)))
        assert not torch.allclose(twin(x)[0], moe(x)[0])    # the copy's views are its own
        moe.double()                                        # new tensors: the views are rebuilt
        xd = x.double()
        torch.testing.assert_close(moe(xd)[0], reference(moe, xd, moe.route(xd)))


def test_gradients_reach_gate_and_only_the_selected_experts():
    moe = make_moe().train()
    moe.noisy_gating = False
    x = torch.randn(3, 16)
    y, aux = moe(x)
    (y.pow(2).sum() + aux).backward()
    selected = set(moe.route(x).experts.flatten().tolist())
    assert moe.w_gate.grad is not None and moe.w_gate.grad.abs().sum() > 0
    for e in range(8):
        g = moe.w1.grad[e].abs().sum() + moe.w2.grad[e].abs().sum()
        assert (g > 0) == (e in selected), f"expert {e}"


def reference(moe, x, r):
    """The definition, one token at a time: y_t = sum_j G_tj E_{e_tj}(x_t)."""
    return torch.stack([sum(r.weights[t, j] * moe.expert(int(e), x[t:t + 1])[0] for j, e in enumerate(r.experts[t]))
                        for t in range(x.shape[0])])


@pytest.mark.parametrize("top_k", [1, 2, 3])
def test_every_dispatch_path_matches_the_definition(top_k):
    # 1-4 tokens without grad take the per-token path, the rest the grouped one; with grad
    # everything is grouped.  5 tokens leave some of the 8 experts idle.
    moe = make_moe(top_k=top_k).eval()
    for tokens in (1, 3, 4, 5, 37):
        x = torch.randn(tokens, 16)
        want = reference(moe, x, moe.route(x)).detach()
        for grad in (False, True):
            with torch.set_grad_enabled(grad):
                y, _ = moe(x)
            torch.testing.assert_close(y, want, rtol=1e-5, atol=1e-5, msg=f"{tokens} tokens, grad={grad}")
        # Leading dimensions are flattened into tokens and restored.
        torch.testing.assert_close(moe(x.view(1, tokens, 16))[0].detach(), want.view(1, tokens, 16), rtol=1e-5, atol=1e-5)


def test_gradients_match_the_definition():
    moe = make_moe().train()
    moe.noisy_gating = False  # deterministic routing, so both passes route alike
    x = torch.randn(29, 16, requires_grad=True)
    y, aux = moe(x)
    (y.square().sum() + aux).backward()
    got = [x.grad] + [p.grad for p in (moe.w_gate, moe.w1, moe.b1, moe.w2, moe.b2)]
    x.grad = None
    moe.zero_grad()
    r = moe.route(x)
    (reference(moe, x, r).square().sum() + moe.balancing_loss(r)).backward()
    want = [x.grad] + [p.grad for p in (moe.w_gate, moe.w1, moe.b1, moe.w2, moe.b2)]
    for name, g, w in zip(["x", "w_gate", "w1", "b1", "w2", "b2"], got, want):
        torch.testing.assert_close(g, w, rtol=1e-4, atol=1e-5, msg=name)


def test_grouped_addmm_gradcheck_with_idle_experts():
    torch.manual_seed(0)
    xs = torch.randn(7, 3, dtype=torch.double, requires_grad=True)
    w = torch.randn(4, 3, 5, dtype=torch.double, requires_grad=True)
    b = torch.randn(4, 5, dtype=torch.double, requires_grad=True)
    counts = [3, 0, 4, 0]  # experts 1 and 3 get no rows
    assert torch.autograd.gradcheck(lambda *a: GroupedAddmm.apply(*a, counts), (xs, w, b))
    GroupedAddmm.apply(xs, w, b, counts).sum().backward()
    assert w.grad[1].abs().sum() == 0 and w.grad[3].abs().sum() == 0 and b.grad[[1, 3]].abs().sum() == 0
    assert w.grad[0].abs().sum() > 0 and w.grad[2].abs().sum() > 0


@pytest.mark.parametrize("grad", [False, True])
def test_compute_grows_with_k_not_with_the_number_of_experts(grad):
    tokens, dim, hidden = 37, 16, 24
    expert_flops = {}
    for num_experts in (4, 16):
        torch.manual_seed(0)
        moe = SparseMoE(dim, hidden, num_experts=num_experts, top_k=2).eval()
        counter = FlopCounterMode(display=False)
        with counter, torch.set_grad_enabled(grad):
            moe(torch.randn(tokens, dim))
        counts = counter.get_flop_counts()["Global"]
        expert_flops[num_experts] = counts[torch.ops.aten.addmm]  # the gate is aten.mm
    # Two matmuls per (token, selected expert), nothing for the other experts.
    assert expert_flops[4] == expert_flops[16] == 2 * tokens * 2 * (dim * hidden + hidden * dim)


@pytest.mark.parametrize("input_dtype", [torch.float32, torch.bfloat16])
def test_runs_under_bf16_autocast_like_cuda_training(input_dtype):
    # Training on CUDA runs under bf16 autocast, where the FFN input can already be bf16.  The
    # out= / in-place matmuls are not cast by autocast, so the layer must cast by itself.
    moe = make_moe()
    moe.noisy_gating = False
    for tokens, train in ((37, True), (37, False), (1, False)):
        moe.train(train)
        x = torch.randn(tokens, 16)
        want = reference(moe, x, moe.route(x)).detach()
        xi = x.to(input_dtype).requires_grad_(train)
        with torch.set_grad_enabled(train), torch.autocast("cpu", dtype=torch.bfloat16):
            y, aux = moe(xi)
        assert y.dtype == torch.bfloat16
        torch.testing.assert_close(y.float(), want, rtol=0.05, atol=0.05)  # bf16: ~3 significant digits
        if train:
            moe.zero_grad()
            (y.float().square().sum() + aux).backward()
            assert moe.w1.grad.dtype == torch.float32 and moe.w1.grad.abs().sum() > 0
            assert xi.grad.dtype == input_dtype and torch.isfinite(xi.grad).all()


def test_dropout_only_in_training():
    for layer in (make_moe(dropout=0.5, noisy_gating=False), DenseFFN(16, 32, dropout=0.5)):
        x = torch.randn(64, 16)
        layer.train()
        zeros = (layer(x)[0] == 0).float().mean().item()
        assert 0.4 < zeros < 0.6, type(layer).__name__
        layer.eval()
        with torch.no_grad():
            assert torch.equal(layer(x)[0], layer(x)[0]) and (layer(x)[0] != 0).all()


def test_wrong_feature_size_is_a_clear_error():
    with pytest.raises(ValueError, match="16 features"):
        make_moe()(torch.randn(3, 15))


def test_noisy_gating_only_in_training_with_softplus_scale():
    moe = make_moe()
    with torch.no_grad():
        moe.w_noise.fill_(0.5)
    x = torch.randn(200, 16).abs()  # positive inputs: the sign of x @ w_noise follows w_noise
    moe.eval()
    assert torch.equal(moe.route(x).experts, moe.route(x).experts)
    moe.train()
    assert not torch.equal(moe.route(x).experts, moe.route(x).experts)
    with torch.no_grad():
        moe.w_noise.fill_(-1e4)  # softplus(-big) ~ 0: noise vanishes
    moe.eval()
    clean = moe.route(x).experts
    moe.train()
    assert torch.equal(moe.route(x).experts, clean)


def test_balancing_loss_evens_a_skewed_router():
    torch.manual_seed(0)
    moe = SparseMoE(16, 8, num_experts=8, top_k=2, noisy_gating=False).train()
    x = torch.randn(512, 16)
    x[:, 0] = 1.0  # a constant feature the router can use to favour experts
    with torch.no_grad():
        moe.w_gate.normal_(std=0.1)
        moe.w_gate[0, 0] = 5.0   # experts 0 and 1 take almost everything
        moe.w_gate[0, 1] = 4.0

    def load():
        counts = torch.bincount(moe.route(x).experts.flatten(), minlength=8).float()
        return counts / counts.sum()

    start_max, start_aux = load().max().item(), moe.balancing_loss(moe.route(x)).item()
    opt = torch.optim.Adam([moe.w_gate], lr=0.05)
    for _ in range(300):
        opt.zero_grad()
        moe.balancing_loss(moe.route(x)).backward()
        opt.step()
    end_load = load()
    end_aux = moe.balancing_loss(moe.route(x)).item()
    assert start_max > 0.45 and start_aux > 3.0
    assert end_load.max().item() < 0.2, end_load      # even would be 1/8 per expert
    assert end_load.min().item() > 0.05, end_load
    assert end_aux < 1.1                              # 1.0 is perfectly even


def test_dense_ffn_has_no_balancing_loss():
    y, aux = DenseFFN(16, 32)(torch.randn(2, 5, 16))
    assert y.shape == (2, 5, 16) and aux.item() == 0.0

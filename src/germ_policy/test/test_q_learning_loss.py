import itertools

import numpy as np
import pytest
import torch

from germ_policy.rl.imitation_loss import demo_cross_entropy, imitation_loss
from germ_policy.rl.q_learning_loss import q_learning_loss, q_learning_targets

torch.set_num_threads(1)


def chain_mdp(n_states=5, gamma=0.9):
    """Deterministic chain: dim 0 picks a direction (left / stay / right), dim 1 a step size (0, 1, 2).
    Reaching the last state gives reward 1 and ends the episode."""
    data = []
    for s, a0, a1 in itertools.product(range(n_states - 1), range(3), range(3)):
        s2 = int(np.clip(s + (a0 - 1) * a1, 0, n_states - 1))
        done = s2 == n_states - 1
        data.append((s, a0, a1, float(done), float(done), s2))
    # Optimal factorised Q by value iteration on the Bellman equations of the paper.
    v = np.zeros(n_states)
    for _ in range(200):
        q1 = np.zeros((n_states, 3, 3))
        for s, a0, a1, r, d, s2 in data:
            q1[s, a0, a1] = r + gamma * (1 - d) * v[s2]
        q0 = q1.max(axis=2)
        v = q0.max(axis=1)
        v[-1] = 0.0
    return data, q0, q1


@pytest.mark.parametrize("td_loss", ["mse", "bce"])
def test_q_learning_converges_to_the_optimal_q_of_a_chain_mdp(td_loss):
    torch.manual_seed(0)
    n, gamma = 5, 0.9
    data, q0_star, q1_star = chain_mdp(n, gamma)
    s, a0, a1, r, d, s2 = (torch.tensor(c) for c in zip(*data))
    # Tabular "network": logits of dim 0 given s, logits of dim 1 given (s, a0).
    online = [torch.zeros(n, 3, requires_grad=True), torch.zeros(n, 3, 3, requires_grad=True)]
    target = [t.detach().clone() for t in online]
    opt = torch.optim.Adam(online, lr=0.1)
    actions = torch.stack([a0, a1], dim=1)

    def logits(net, s, a0):
        return torch.stack([net[0][s], net[1][s, a0]], dim=1)      # [B, 2, 3]

    for _ in range(1000):
        y = q_learning_targets(logits(target, s, a0), target[0][s2], r.float(), d.float(),
                               torch.zeros(len(data)), gamma)
        loss, _ = q_learning_loss(logits(online, s, a0), actions, y, alpha=0.0, td_loss=td_loss)
        opt.zero_grad()
        loss.backward()
        opt.step()
        with torch.no_grad():
            for t, o in zip(target, online):
                t.lerp_(o, 0.1)
    q0 = torch.sigmoid(online[0][: n - 1]).detach().numpy()
    q1 = torch.sigmoid(online[1][: n - 1]).detach().numpy()
    assert np.abs(q0 - q0_star[: n - 1]).max() < 0.05
    assert np.abs(q1 - q1_star[: n - 1]).max() < 0.05


@pytest.mark.parametrize("td_loss", ["mse", "bce"])
def test_conservative_term_lowers_unseen_bins_only(td_loss):
    B, D, K = 16, 2, 8
    actions = torch.full((B, D), 3)
    targets = torch.ones(B, D)
    results = {}
    for alpha in (0.0, 1.0):
        logits = torch.zeros(B, D, K, requires_grad=True)
        opt = torch.optim.Adam([logits], lr=0.1)
        for _ in range(200):
            loss, m = q_learning_loss(logits, actions, targets, alpha, td_loss=td_loss)
            opt.zero_grad()
            loss.backward()
            opt.step()
        results[alpha] = torch.sigmoid(logits.detach())
    unseen = torch.ones(K, dtype=torch.bool)
    unseen[3] = False
    assert torch.allclose(results[0.0][..., unseen], torch.tensor(0.5))   # no term: unseen bins untouched
    assert results[1.0][..., unseen].max() < 0.2                           # with it: pushed toward 0
    assert results[1.0][..., 3].min() > 0.8                                # the data bin still fits its target


def test_both_td_losses_share_the_fixed_point_of_a_state_seen_with_two_actions():
    # One state, 10 samples: 9 took bin 0, 1 took the rare bin 1, all with target 0.8.  Per bin the
    # minimiser is Q = w_data y / (w_data + alpha' w_unseen), alpha' = alpha / 3 unseen bins.
    actions = torch.tensor([[0]] * 9 + [[1]])
    targets = torch.full((10, 1), 0.8)
    alpha = 3.0
    want = {0: 0.9 * 0.8 / (0.9 + 0.1), 1: 0.1 * 0.8 / (0.1 + 0.9)}
    for td_loss in ("mse", "bce"):
        shared = torch.zeros(1, 1, 4, requires_grad=True)
        opt = torch.optim.Adam([shared], lr=0.05)
        for _ in range(1500):
            loss, _ = q_learning_loss(shared.expand(10, 1, 4), actions, targets, alpha, td_loss=td_loss)
            opt.zero_grad()
            loss.backward()
            opt.step()
        q = torch.sigmoid(shared.detach())[0, 0]
        for b, v in want.items():
            assert abs(q[b].item() - v) < 0.01, (td_loss, b, q)


def test_the_cross_entropy_td_gradient_does_not_fade_for_a_bin_near_zero():
    logits = torch.full((1, 1, 4), -6.0, requires_grad=True)   # Q = 0.0025, target 0.8
    grads = {}
    for td_loss in ("mse", "bce"):
        logits.grad = None
        loss, m = q_learning_loss(logits, torch.tensor([[1]]), torch.tensor([[0.8]]), 0.0, td_loss=td_loss)
        loss.backward()
        grads[td_loss] = logits.grad[0, 0, 1].item()
    assert grads["bce"] < 0 and grads["mse"] < 0                      # both lift the data bin ...
    assert grads["bce"] / grads["mse"] > 100                          # ... MSE through Q (1 - Q) only
    torch.testing.assert_close(grads["bce"], torch.sigmoid(torch.tensor(-6.0)).item() - 0.8)
    # a perfect fit scores 0 under both, as it does for the TD metric people read in the logs
    fit = torch.logit(torch.tensor(0.8)).expand(1, 1, 4).clone()
    for td_loss in ("mse", "bce"):
        assert abs(q_learning_loss(fit, torch.tensor([[1]]), torch.tensor([[0.8]]), 0.0,
                                   td_loss=td_loss)[1]["td_loss"].item()) < 1e-6
    with pytest.raises(ValueError, match="td_loss"):
        q_learning_loss(fit, torch.tensor([[1]]), torch.tensor([[0.8]]), 0.0, td_loss="huber")


def _fit_shared(actions, targets, K, **kw):
    """Q of one state's bins after fitting every sample of it (Adam, to convergence)."""
    shared = torch.zeros(1, 1, K, requires_grad=True)
    opt = torch.optim.Adam([shared], lr=0.05)
    for _ in range(1500):
        loss, _ = q_learning_loss(shared.expand(len(actions), 1, K), actions, targets, **kw)
        opt.zero_grad()
        loss.backward()
        opt.step()
    return torch.sigmoid(shared.detach())[0, 0]


def test_neighbour_bins_lift_an_action_spread_over_many_bins_and_keep_a_single_bin_peaked():
    K = 64
    # 24 samples take bin 50 (a search turn: always one bin), 16 a corrective turn spread over bins 14..29
    actions = torch.tensor([[50]] * 24 + [[b] for b in range(14, 30)])
    targets = torch.full((40, 1), 0.8)
    plain = _fit_shared(actions, targets, K, alpha=30.0)
    near = _fit_shared(actions, targets, K, alpha=30.0, neighbour_bins=4)
    spread = slice(14, 30)
    assert plain[spread].max() < 0.1                                # each bin held down by all the others
    assert near[spread].max() > 2.5 * plain[spread].max()           # pooled over its neighbours
    assert near.argmax() == 50 and plain.argmax() == 50             # the frequent bin still wins here ...
    # ... and where the data always takes one bin, the neighbours form a tent below it: no ties
    alone = _fit_shared(torch.tensor([[50]] * 8), torch.full((8, 1), 0.8), K, alpha=30.0, neighbour_bins=4)
    torch.testing.assert_close(alone[48:53], torch.tensor([0.48, 0.64, 0.8, 0.64, 0.48]), atol=0.01, rtol=0)
    assert alone[:45].max() < 0.05 and alone[56:].max() < 0.05    # beyond the tent: pushed to 0


def test_neighbour_bins_change_nothing_for_a_flag_and_reject_negative_widths():
    torch.manual_seed(0)
    B, K = 6, 16
    valid = torch.zeros(1, K, dtype=torch.bool)
    valid[0, [0, K - 1]] = True                              # a flag: bins 0 and K-1 only
    logits, actions = torch.randn(B, 1, K), torch.tensor([[0], [K - 1]] * 3)
    targets = torch.rand(B, 1)
    base, m0 = q_learning_loss(logits, actions, targets, 30.0, valid)
    for k in (1, 3, K // 2):                                 # neighbours beyond the ends or invalid: ignored
        loss, m = q_learning_loss(logits, actions, targets, 30.0, valid, neighbour_bins=k)
        torch.testing.assert_close(loss, base)
        torch.testing.assert_close(m["conservative_loss"], m0["conservative_loss"])
    with pytest.raises(ValueError, match="neighbour_bins"):
        q_learning_loss(logits, actions, targets, 30.0, valid, neighbour_bins=-1)


def test_targets_follow_the_paper_equations():
    torch.manual_seed(0)
    B, D, K = 4, 3, 5
    t_logits, nxt = torch.randn(B, D, K), torch.randn(B, K)
    reward = torch.tensor([0.0, 1.0, 0.0, 0.0])
    done = torch.tensor([0.0, 1.0, 0.0, 1.0])
    mc = torch.tensor([0.0, 1.0, 0.99, 0.0])
    y = q_learning_targets(t_logits, nxt, reward, done, mc, gamma=0.9, use_mc_lower_bound=False)
    q = torch.sigmoid(t_logits)
    torch.testing.assert_close(y[:, 0], q[:, 1].amax(-1))                   # max over the next dim
    torch.testing.assert_close(y[:, 1], q[:, 2].amax(-1))
    torch.testing.assert_close(y[:, 2], reward + 0.9 * (1 - done) * torch.sigmoid(nxt).amax(-1))
    assert y[3, 2] == 0.0 and y[1, 2] == 1.0                                 # episode ends: no bootstrap
    y_mc = q_learning_targets(t_logits, nxt, reward, done, mc, gamma=0.9)
    assert torch.all(y_mc >= mc[:, None]) and torch.all(y_mc >= y)
    torch.testing.assert_close(y_mc[2], torch.full((D,), 0.99).maximum(y[2]))


def test_the_mc_mixture_pulls_every_step_of_a_failure_towards_zero():
    """A failed episode's steps bootstrap a high value from the target net; with mc_mix they are
    pulled to the (zero) Monte-Carlo return in proportion, a success's towards its return, and
    the lower bound still holds."""
    torch.manual_seed(0)
    B, D, K = 3, 3, 5
    t_logits, nxt = torch.full((B, D, K), 3.0), torch.full((B, K), 3.0)   # Q' ~ 0.95 everywhere
    reward, done = torch.zeros(B), torch.zeros(B)
    mc = torch.tensor([0.0, 0.0, 0.9])                                     # two failures, one success
    td = q_learning_targets(t_logits, nxt, reward, done, mc, gamma=0.99)
    half = q_learning_targets(t_logits, nxt, reward, done, mc, gamma=0.99, mc_mix=0.5)
    full = q_learning_targets(t_logits, nxt, reward, done, mc, gamma=0.99, mc_mix=1.0, use_mc_lower_bound=False)
    torch.testing.assert_close(half[:2], 0.5 * td[:2])                    # failures: halfway to 0
    torch.testing.assert_close(half[2], torch.maximum(0.5 * td[2] + 0.45, torch.tensor(0.9)))
    torch.testing.assert_close(full, mc[:, None].expand(B, D))             # lambda = 1: the return itself
    assert torch.all(half >= mc[:, None])
    with pytest.raises(ValueError, match="mc_mix"):
        q_learning_targets(t_logits, nxt, reward, done, mc, gamma=0.99, mc_mix=1.5)


def test_imitation_loss_is_cross_entropy_of_the_data_bins():
    logits = torch.randn(3, 12, 256)
    actions = torch.randint(0, 256, (3, 12))
    loss, m = imitation_loss(logits, actions)
    nll = -torch.log_softmax(logits, -1).gather(-1, actions[..., None]).squeeze(-1)
    torch.testing.assert_close(loss, nll.sum(1).mean())
    perfect = torch.nn.functional.one_hot(actions, 256).float() * 50
    assert imitation_loss(perfect, actions)[1]["bin_accuracy"] == 1.0


def test_demo_cross_entropy_imitates_demonstrations_only_over_valid_bins():
    torch.manual_seed(0)
    B, D, K = 3, 2, 8
    logits, actions = torch.randn(B, D, K), torch.randint(0, K - 1, (B, D))
    actions[:, 1] = 0                                        # dim 1 is a flag: bins 0 and K-1 only
    valid = torch.ones(D, K, dtype=torch.bool)
    valid[1, 1:-1] = False
    demo = torch.tensor([True, False, True])
    masked = logits.masked_fill(~valid, float("-inf"))
    nll = -torch.log_softmax(masked, -1).gather(-1, actions[..., None]).squeeze(-1).sum(1)
    torch.testing.assert_close(demo_cross_entropy(logits, actions, demo, valid), (nll[0] + nll[2]) / 2)
    # the sub-optimal sample's logits do not matter; the invalid flag bins do not either
    other = logits.clone()
    other[1] += 10.0
    other[:, 1, 1:-1] = 50.0
    torch.testing.assert_close(demo_cross_entropy(other, actions, demo, valid), (nll[0] + nll[2]) / 2)
    weights = torch.tensor([3.0, 1.0, 1.0])
    torch.testing.assert_close(demo_cross_entropy(logits, actions, demo, valid, weights), (3 * nll[0] + nll[2]) / 4)
    # no demonstration in the batch: zero, but still part of the graph
    leaf = logits.clone().requires_grad_(True)
    none = demo_cross_entropy(leaf, actions, torch.zeros(B, dtype=torch.bool), valid)
    none.backward()
    assert none.item() == 0.0 and torch.all(leaf.grad == 0)
    # its gradient raises the demo bin against the others of the same state
    leaf.grad = None
    demo_cross_entropy(leaf, actions, demo, valid).backward()
    g = leaf.grad[0, 0]
    assert g[actions[0, 0]] < 0 and torch.all(torch.cat([g[:actions[0, 0]], g[actions[0, 0] + 1:]]) > 0)


def test_sample_weights_weigh_the_batch_mean_of_both_losses():
    torch.manual_seed(0)
    logits = torch.randn(2, 12, 256)
    actions = torch.randint(0, 256, (2, 12))
    targets = torch.rand(2, 12)
    for loss_of in (lambda w: imitation_loss(logits, actions, w)[0],
                    lambda w: q_learning_loss(logits, actions, targets, 30.0, weights=w)[0]):
        first, second = loss_of(torch.tensor([1.0, 0.0])), loss_of(torch.tensor([0.0, 1.0]))
        torch.testing.assert_close(loss_of(None), (first + second) / 2)
        torch.testing.assert_close(loss_of(torch.tensor([3.0, 3.0])), loss_of(None))   # scale-free
        torch.testing.assert_close(loss_of(torch.tensor([3.0, 1.0])), (3 * first + second) / 4)
        assert not torch.isclose(first, second)


def test_a_flag_dim_pushes_its_one_other_bin_with_full_weight_and_maxima_skip_invalid_bins():
    B, D, K = 4, 2, 8
    valid = torch.ones(D, K, dtype=torch.bool)
    valid[1, 1:-1] = False                                  # dim 1 is a flag: bins 0 and K-1 only
    actions = torch.zeros(B, D, dtype=torch.long)           # the data says "continue"
    logits = torch.zeros(B, D, K)
    logits[:, 1, K - 1] = 2.0                               # Q(flag set) = sigmoid(2) = 0.88
    q_flag = torch.sigmoid(torch.tensor(2.0))
    _, m_all = q_learning_loss(logits, actions, torch.full((B, D), 0.5), 1.0)
    _, m_valid = q_learning_loss(logits, actions, torch.full((B, D), 0.5), 1.0, valid)
    # dim 0: 7 unseen bins at Q 0.5 either way; dim 1: diluted over 7 bins vs the one alternative
    torch.testing.assert_close(m_all["conservative_loss"], 0.5 * (0.25 + (6 * 0.25 + q_flag ** 2) / 7))
    torch.testing.assert_close(m_valid["conservative_loss"], 0.5 * (0.25 + q_flag ** 2))
    t_logits = torch.full((B, D, K), -5.0)
    t_logits[:, 1, 3] = 5.0                                 # an invalid flag bin with a high Q
    nxt = torch.zeros(B, K)
    y = q_learning_targets(t_logits, nxt, torch.zeros(B), torch.zeros(B), torch.zeros(B), 0.9,
                           valid=valid)
    torch.testing.assert_close(y[:, 0], torch.sigmoid(torch.tensor(-5.0)).expand(B))   # bin 3 is not a choice

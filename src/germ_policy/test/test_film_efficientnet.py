import pytest
import torch

from germ_policy.modules.film_efficientnet import FiLMEfficientNet
from germ_policy.modules.token_learner import TokenLearner


def test_film_is_identity_at_init_and_then_conditions_on_text():
    torch.manual_seed(0)
    enc = FiLMEfficientNet("efficientnet-lite0", (64, 64), text_dim=8, out_dim=16, pretrained=True,
                           frozen_blocks=8, freeze_bn=True).eval()
    frames = torch.randint(0, 256, (2, 48, 48, 3), dtype=torch.uint8)
    a, b = torch.randn(2, 8), torch.randn(2, 8)
    with torch.no_grad():
        torch.testing.assert_close(enc(frames, a), enc(frames, b))   # identity FiLM ignores the text
        torch.nn.init.normal_(enc.films[-1].gamma.weight)
        assert (enc(frames, a) - enc(frames, b)).abs().max() > 1e-3
    assert len(enc.films) == len(enc.net._blocks) - 8


def test_frozen_prefix_gets_no_gradient_trainable_blocks_do():
    enc = FiLMEfficientNet("efficientnet-lite0", (64, 64), text_dim=8, out_dim=16, pretrained=True,
                           frozen_blocks=8, freeze_bn=True).train()
    frames = torch.randint(0, 256, (2, 64, 64, 3), dtype=torch.uint8)
    enc(frames, torch.randn(2, 8)).sum().backward()
    assert enc.net._conv_stem.weight.grad is None
    assert enc.net._blocks[7]._project_conv.weight.grad is None
    assert enc.net._blocks[8]._project_conv.weight.grad.abs().sum() > 0
    assert enc.films[0].beta.weight.grad.abs().sum() > 0
    assert not enc.net._bn0.training and not enc.net._blocks[9]._bn1.training  # BN statistics kept


def test_folded_batchnorm_gives_the_same_features_and_refuses_training():
    torch.manual_seed(0)
    enc = FiLMEfficientNet("efficientnet-lite0", (64, 64), text_dim=8, out_dim=16, pretrained=True,
                           frozen_blocks=8, freeze_bn=True).eval()
    torch.nn.init.normal_(enc.films[-1].gamma.weight)  # FiLM inside the folded blocks is not the identity
    frames = torch.randint(0, 256, (2, 64, 64, 3), dtype=torch.uint8)
    text = torch.randn(2, 8)
    with torch.no_grad():
        want = enc(frames, text)
        enc.fold_batchnorm()
        got = enc(frames, text)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in enc.modules())
    assert want.abs().mean() > 0.1   # pretrained ImageNet features, not a vanishing map
    torch.testing.assert_close(got, want, rtol=1e-4, atol=1e-4)
    enc.fold_batchnorm()             # again: nothing left to fold, nothing changes
    with torch.no_grad():
        torch.testing.assert_close(enc(frames, text), got)
    with pytest.raises(RuntimeError, match="folded"):
        enc.train()


def test_token_learner_makes_num_tokens_per_image():
    tl = TokenLearner(16, num_tokens=8)
    out = tl(torch.randn(3, 16, 4, 5))
    assert out.shape == (3, 8, 16)


def test_token_learner_forgets_places_unless_given_a_position_code():
    """Without the code, moving features to other places leaves the tokens as they were (an
    object on the left looks like one on the right); with a trained code they differ, and a
    fresh code (zero) changes nothing."""
    torch.manual_seed(0)
    fmap = torch.randn(2, 16, 4, 4)
    mirrored = fmap.flip(-1)                             # left <-> right
    plain = TokenLearner(16, num_tokens=8)
    torch.testing.assert_close(plain(mirrored), plain(fmap))
    coded = TokenLearner(16, num_tokens=8, grid=(4, 4))
    coded.load_state_dict(plain.state_dict(), strict=False)
    torch.testing.assert_close(coded(fmap), plain(fmap))  # starts as the layer without it
    with torch.no_grad():
        coded.position.normal_(0, 1 / coded.position_scale)  # a code as large as the features
    assert (coded(mirrored) - coded(fmap)).abs().max() > 0.1
    coded(fmap).sum().backward()
    assert coded.position.grad.abs().sum() > 0
    with pytest.raises(ValueError, match=r"built for a \(4, 4\) feature map"):
        coded(torch.randn(1, 16, 5, 4))


@pytest.mark.parametrize("frozen_blocks", [15, 8])
def test_output_stride_16_doubles_the_map_and_its_odd_places_are_the_stride_32_map(frozen_blocks):
    """The same weights at output stride 16: an 8 x 8 map at 128 px where stride 32 gives 4 x 4,
    whose odd places repeat the stride-32 map exactly (dilated kernels, FiLM included), so a
    fine-tune from a stride-32 checkpoint starts from the features it knew."""
    torch.manual_seed(0)
    kw = dict(text_dim=8, out_dim=16, pretrained=True, frozen_blocks=frozen_blocks, freeze_bn=True)
    coarse = FiLMEfficientNet("efficientnet-lite0", (128, 128), **kw).eval()
    with torch.no_grad():
        for film in coarse.films:
            torch.nn.init.normal_(film.gamma.weight, std=0.1)
    fine = FiLMEfficientNet("efficientnet-lite0", (128, 128), output_stride=16, **kw).eval()
    fine.load_state_dict(coarse.state_dict())
    frames = torch.randint(0, 256, (2, 128, 128, 3), dtype=torch.uint8)
    text = torch.randn(2, 8)
    with torch.no_grad():
        a, b = coarse(frames, text), fine(frames, text)
    assert a.shape[-2:] == (4, 4) and b.shape[-2:] == (8, 8)
    torch.testing.assert_close(b[..., 1::2, 1::2], a, rtol=1e-4, atol=1e-5)
    assert (b[..., 0::2, 0::2] - a).abs().max() > 1e-2   # the places between are new features
    with pytest.raises(ValueError, match="output_stride must be 16 or 32"):
        FiLMEfficientNet("efficientnet-lite0", (64, 64), output_stride=8, **kw)

"""Building blocks: FPN lazy fine features, lifting, ghost point sampling, backbones, text encoders."""

import copy

import torch
from torchvision.ops import FeaturePyramidNetwork

from act3d.model.backbones import EfficientNetLite0
from act3d.model.fpn import CoarseFineFPN
from act3d.model.ghost_points import sample_in_ball, sample_in_box
from act3d.model.lifting import lift_tokens


def test_fpn_matches_torchvision_and_lazy_fine_gather_matches_full_map():
    torch.manual_seed(0)
    channels = (8, 16, 24, 32, 40)
    ours = CoarseFineFPN(channels, 12)
    ref = FeaturePyramidNetwork(list(channels), 12)
    with torch.no_grad():
        for i in range(5):
            ref.inner_blocks[i][0].weight.copy_(ours.inner_blocks[i].weight)
            ref.inner_blocks[i][0].bias.copy_(ours.inner_blocks[i].bias)
        for i, block in ((0, ours.fine_block), (2, ours.coarse_block)):
            ref.layer_blocks[i][0].weight.copy_(block.weight)
            ref.layer_blocks[i][0].bias.copy_(block.bias)
    feats = [torch.randn(2, c, 32 // 2**i, 32 // 2**i) for i, c in enumerate(channels)]
    expected = ref({str(i): f for i, f in enumerate(feats)})
    coarse, fine = ours(feats)
    assert torch.allclose(coarse, expected["2"], atol=1e-5)
    full = fine.full()
    assert torch.allclose(full, expected["0"], atol=1e-5)
    # gather at arbitrary tokens, borders included
    image = torch.tensor([[0, 1, 1, 0]])
    flat = torch.tensor([[0, 31, 32 * 32 - 1, 17 * 32 + 5]])
    got = fine.gather(image, flat)
    want = full.flatten(2)[image[0], :, flat[0]]
    assert torch.allclose(got[0], want, atol=1e-5)
    # and the gradients of the trainable convs agree (the lazy path is what training differentiates)
    weights = torch.randn(got.shape)
    lazy_grads = torch.autograd.grad((got * weights).sum(), list(ours.parameters()), allow_unused=True)
    _, fine = ours(feats)
    full_grads = torch.autograd.grad((fine.full().flatten(2)[image[0], :, flat[0]][None] * weights).sum(),
                                     list(ours.parameters()), allow_unused=True)
    used = 0
    for a, b in zip(lazy_grads, full_grads, strict=True):
        assert (a is None) == (b is None)
        if a is not None:
            assert torch.allclose(a, b, atol=1e-4)
            used += 1
    assert used == 2 * 5 + 2  # every lateral conv (weight, bias) feeds the fine level, and its output conv


def test_token_position_and_colour_are_means_of_valid_pixels_and_empty_tokens_masked():
    xyz = torch.arange(2 * 3 * 4 * 4, dtype=torch.float32).reshape(2, 3, 4, 4)
    valid = torch.ones(2, 4, 4, dtype=torch.bool)
    valid[0, 0, 0] = False  # one invalid pixel in the first 2x2 token
    valid[1, 2:, 2:] = False  # a token with no valid pixel
    pos, ok, _ = lift_tokens(xyz, valid, 2)
    cell = xyz[0, :, 0:2, 0:2].reshape(3, 4)[:, 1:]
    assert torch.allclose(pos[0, :, 0, 0], cell.mean(dim=1))
    assert not ok[1, 1, 1] and ok[1, 0, 0] and ok.sum() == 7
    # colours are pooled over the same valid pixels, in the same pass, without changing positions
    rgb = torch.rand(2, 3, 4, 4)
    pos_c, ok_c, colour = lift_tokens(xyz, valid, 2, rgb)
    assert torch.equal(pos_c, pos) and torch.equal(ok_c, ok) and colour.shape == (2, 3, 2, 2)
    assert torch.allclose(colour[0, :, 0, 0], rgb[0, :, 0:2, 0:2].reshape(3, 4)[:, 1:].mean(dim=1))
    assert torch.all(colour[1, :, 1, 1] == 0)


def test_ghost_points_in_box_and_ball_even_for_far_anchor():
    g = torch.Generator().manual_seed(0)
    lo, hi = torch.tensor([-0.1, 0.0, 0.2]), torch.tensor([0.3, 0.5, 0.4])
    pts = sample_in_box(3, 500, lo, hi, g)
    assert pts.shape == (3, 500, 3) and (pts >= lo).all() and (pts <= hi).all()
    centre = torch.tensor([[100.0, -50.0, 3.0]])  # far outside any workspace: must not hang
    ball = sample_in_ball(centre, 2000, 0.16, g)
    r = (ball - centre[:, None]).norm(dim=-1)
    assert r.max() <= 0.08 + 1e-6
    # uniform in volume: about 1/8 of the points lie within half the radius
    assert abs((r < 0.04).float().mean().item() - 0.125) < 0.03


def test_efficientnet_lite0_loads_packaged_weights_and_is_frozen():
    net = EfficientNetLite0(pretrained=True)
    net.train()
    assert not net.training and all(not p.requires_grad for p in net.parameters())
    maps = net(torch.rand(1, 3, 64, 64))
    assert [m.shape[1] for m in maps] == list(net.channels)
    assert [m.shape[-1] for m in maps] == [32, 16, 8, 4, 2]
    # the packaged (trained) weights differ from a random init
    rand = EfficientNetLite0(pretrained=False)
    assert not torch.allclose(net._conv_stem.weight, rand._conv_stem.weight)


def test_folding_batchnorm_into_convs_keeps_the_outputs():
    net = EfficientNetLite0(pretrained=True)
    folded = copy.deepcopy(net)
    folded.fold_batchnorm()
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in folded.modules())
    x = torch.rand(2, 3, 64, 64)
    for a, b in zip(net(x), folded(x), strict=True):
        assert torch.allclose(a, b, atol=1e-4, rtol=1e-4)

"""The semantic loss of the SLAM loops (semantic_targets, then the per-pixel
semantic_cross_entropy, summed and scaled by cross_entropy_scale) against its definition,
and the CPU's class-major form of decoder and loss against the plain one."""

import math

import pytest
import torch
import torch.nn.functional as F

from gs3lam.rasterizer._native import backends, native
from gs3lam.slam.losses import (
    LEFT_OUT,
    class_major_cross_entropy,
    cross_entropy_scale,
    fused_cross_entropy_fits,
    semantic_cross_entropy,
    semantic_targets,
)
from gs3lam.slam.render import SemanticDecoder


def semantic_loss_sum(logits, labels, mask, ignore, normalize=True):
    """What the tracking and mapping losses add up over their pixels."""
    ce = semantic_cross_entropy(logits, semantic_targets(labels, mask, ignore)).sum()
    return ce * cross_entropy_scale(logits.shape[-1], normalize)


def by_hand(logits, labels, mask, ignore, normalize):
    total = 0.0
    h, w, k = logits.shape
    for i in range(h):
        for j in range(w):
            if mask[i, j] and labels[i, j] != ignore:
                total -= float(F.log_softmax(logits[i, j].double(), -1)[labels[i, j]])
    return total / math.log(k) if normalize else total


@pytest.mark.parametrize("ignore", [None, 0, 255])
@pytest.mark.parametrize("normalize", [True, False])
def test_the_sum_over_kept_pixels(ignore, normalize):
    g = torch.Generator().manual_seed(1)
    logits = torch.randn(5, 6, 4, generator=g, requires_grad=True)
    labels = torch.randint(0, 4, (5, 6), generator=g)
    labels[0, :3] = 255 if ignore == 255 else labels[0, :3]  # out of range, but ignored
    mask = torch.rand(5, 6, generator=g) > 0.3
    got = semantic_loss_sum(logits, labels, mask, ignore, normalize)
    assert got.shape == ()
    want = by_hand(logits.detach(), labels, mask, -1 if ignore is None else ignore, normalize)
    assert float(got.detach()) == pytest.approx(want, rel=1e-5)
    got.backward()
    left_out = ~mask if ignore is None else ~mask | (labels == ignore)
    assert torch.equal(logits.grad[left_out], torch.zeros_like(logits.grad[left_out]))
    assert logits.grad[~left_out].abs().sum() > 0


def test_nothing_kept_costs_zero():
    logits = torch.randn(2, 3, 5)
    labels = torch.zeros(2, 3, dtype=torch.int64)
    assert float(semantic_loss_sum(logits, labels, labels > 0, None)) == 0.0


@pytest.mark.parametrize("shape, classes", [((12, 17), 12), ((1, 1), 2), ((5, 8), 52)])
def test_class_major_logits_give_the_same_loss_and_gradients(shape, classes):
    """The CPU's decoder + cross-entropy (SemanticDecoder.cross_entropy) against the logits
    decoded as [H, W, K] and semantic_cross_entropy, left-out pixels included."""
    gen = torch.Generator().manual_seed(classes)
    features = torch.randn(*shape, 16, generator=gen, dtype=torch.float64)
    decoder = SemanticDecoder(16, classes).double()
    labels = torch.randint(0, classes, shape, generator=gen)
    mask = torch.rand(shape, generator=gen) < 0.7
    targets = semantic_targets(labels, mask, None)
    upstream = torch.rand(shape, generator=gen, dtype=torch.float64)

    def loss_and_grads(ce_of):
        f = features.clone().requires_grad_(True)
        decoder.zero_grad()
        ce = ce_of(f)
        (ce * upstream).sum().backward()
        return ce.detach(), f.grad, decoder.conv.weight.grad.clone(), decoder.conv.bias.grad.clone()

    fast = loss_and_grads(lambda f: decoder.cross_entropy(f, targets))
    plain = loss_and_grads(lambda f: semantic_cross_entropy(decoder(f), targets))
    assert bool((fast[0][~mask] == 0).all()) and bool((fast[0][mask] > 0).all())
    for got, want in zip(fast, plain, strict=True):
        assert torch.allclose(got, want, rtol=1e-10, atol=1e-12)


def test_class_major_logits_refuse_a_label_out_of_range():
    decoder = SemanticDecoder(16, 4)
    targets = torch.tensor([[1, 4]])
    with pytest.raises(RuntimeError):
        class_major_cross_entropy(torch.zeros(1, 2, 16), decoder.conv.weight, decoder.conv.bias,
                                  targets)  # fmt: skip


HAS_CUDA = torch.cuda.is_available() and "cuda" in backends()
needs_cuda = pytest.mark.skipif(not HAS_CUDA, reason="needs an NVIDIA GPU and a CUDA build")


def test_the_fused_loss_is_for_cuda_tensors_of_a_cuda_build():
    decoder = SemanticDecoder(16, 5)
    targets = torch.zeros(3, 4, dtype=torch.int64)
    w, b = decoder.conv.weight, decoder.conv.bias
    assert not fused_cross_entropy_fits(torch.zeros(3, 4, 16), w, b, targets)


@pytest.mark.skipif("cuda" not in backends(), reason="a build without the CUDA backend")
def test_the_fused_loss_takes_the_classes_its_shared_memory_holds():
    supports = native().decoder_ce_supports_cuda
    assert supports(16, 80) and supports(32, 41) and supports(4, 1)
    assert not supports(16, 81) and not supports(32, 42) and not supports(5, 4)


# (520, 520): more blocks than the backward launches, so some stride on; 41 classes fill
# the shared memory at 32 features.
FUSED_CASES = [((37, 53), 16, 36), ((5, 9), 8, 3), ((1, 1), 16, 1), ((64, 64), 4, 80),
               ((520, 520), 16, 36), ((7, 11), 32, 41)]  # fmt: skip


@pytest.mark.cuda
@needs_cuda
@pytest.mark.parametrize("shape, features, classes", FUSED_CASES)
@pytest.mark.parametrize("decoder_grads", [True, False])
def test_the_fused_cuda_loss_is_the_plain_one(shape, features, classes, decoder_grads):
    """csrc/cuda/decoder_ce.cu against the logits decoded as [H, W, K] and
    semantic_cross_entropy (float64 on the CPU), left-out pixels and pixels without an
    upstream gradient (M_obs) included; without the decoder's gradient (tracking) too."""
    gen = torch.Generator().manual_seed(classes)
    feats = torch.randn(*shape, features, generator=gen)
    with torch.random.fork_rng():  # the same decoder whatever ran before
        torch.manual_seed(classes)
        decoder = SemanticDecoder(features, classes)
    labels = torch.randint(0, classes, shape, generator=gen)
    targets = semantic_targets(labels, torch.rand(shape, generator=gen) < 0.7, None)
    targets[: shape[0] // 2, : shape[1] // 3] = LEFT_OUT  # whole warps without a loss
    upstream = torch.rand(shape, generator=gen) * (torch.rand(shape, generator=gen) < 0.8)

    def loss_and_grads(device, dtype, ce_of):
        dec = SemanticDecoder(features, classes).to(device, dtype)
        dec.load_state_dict(decoder.state_dict())
        dec.requires_grad_(decoder_grads)
        f = feats.to(device, dtype).requires_grad_(True)
        ce = ce_of(dec, f, targets.to(device))
        (ce * upstream.to(device, dtype)).sum().backward()
        grads = [f.grad] + ([dec.conv.weight.grad, dec.conv.bias.grad] if decoder_grads else [])
        return [t.detach().double().cpu() for t in (ce, *grads)]

    w, b = decoder.conv.weight.cuda(), decoder.conv.bias.cuda()
    assert fused_cross_entropy_fits(feats.cuda(), w, b, targets.cuda())
    fused = loss_and_grads("cuda", torch.float32, lambda d, f, t: d.cross_entropy(f, t))
    plain = loss_and_grads("cpu", torch.float64,
                           lambda d, f, t: semantic_cross_entropy(d(f), t))  # fmt: skip
    assert bool((fused[0][targets == LEFT_OUT] == 0).all())
    for got, want in zip(fused[:2], plain[:2], strict=True):  # the loss, the features' gradient
        assert torch.allclose(got, want, rtol=1e-4, atol=1e-5), float((got - want).abs().max())
    # The decoder's gradients sum a term per pixel in float32, so an entry whose terms cancel
    # out is only as exact as their magnitudes: about 5e-8 of sum |term| in a plain blocked
    # float32 sum of the (520, 520) case, where a relative tolerance fails for some decoders.
    magnitudes = decoder_term_magnitudes(feats, decoder, targets, upstream) if decoder_grads else []
    for got, want, magnitude in zip(fused[2:], plain[2:], magnitudes, strict=True):
        excess = (got - want).abs() - (1e-4 * want.abs() + 1e-6 * magnitude + 1e-6)
        assert float(excess.max()) <= 0, float((got - want).abs().max())


def decoder_term_magnitudes(feats, decoder, targets, upstream):
    """sum over pixels of |term| for each entry of the decoder's weight and bias gradients
    (float64): |dL/dlogits| times |features|, and |dL/dlogits|."""
    f = feats.double()
    logits = F.linear(f, decoder.conv.weight.double(), decoder.conv.bias.double())
    logits = logits.detach().requires_grad_(True)
    (semantic_cross_entropy(logits, targets) * upstream.double()).sum().backward()
    g = logits.grad.abs().reshape(-1, logits.shape[-1])
    return g.T @ f.abs().reshape(g.shape[0], -1), g.sum(0)


@pytest.mark.cuda
@needs_cuda
def test_a_cuda_decoder_the_fused_loss_cannot_take_goes_to_the_plain_one():
    targets = torch.zeros(3, 4, dtype=torch.int64, device="cuda")
    for features, classes in ((5, 4), (16, 1000)):  # no kernel; no room in shared memory
        decoder = SemanticDecoder(features, classes).cuda()
        feats = torch.randn(3, 4, features, device="cuda")
        assert not fused_cross_entropy_fits(feats, decoder.conv.weight, decoder.conv.bias,
                                            targets)  # fmt: skip
        want = semantic_cross_entropy(decoder(feats), targets)
        assert torch.equal(decoder.cross_entropy(feats, targets), want)
    decoder = SemanticDecoder(16, 4).cuda()
    unaligned = torch.randn(3 * 4 * 16 + 1, device="cuda")[1:].view(3, 4, 16)
    assert not fused_cross_entropy_fits(unaligned, decoder.conv.weight, decoder.conv.bias,
                                        targets)  # fmt: skip


@pytest.mark.cuda
@needs_cuda
def test_a_fused_target_out_of_range_is_nan_where_its_gradient_flows():
    decoder = SemanticDecoder(16, 4).cuda()
    feats = torch.randn(1, 3, 16, device="cuda", requires_grad=True)
    targets = torch.tensor([[1, 4, 7]], device="cuda")
    ce = decoder.cross_entropy(feats, targets)
    assert torch.isfinite(ce[0, 0]) and torch.isnan(ce[0, 1:]).all()
    ce[0, :2].sum().backward()  # NaN, but no gradient reaches the third pixel
    assert torch.isfinite(feats.grad[0, 0]).all() and torch.isnan(feats.grad[0, 1]).all()
    assert bool((feats.grad[0, 2] == 0).all())

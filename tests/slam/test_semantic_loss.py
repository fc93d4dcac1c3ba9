"""The semantic loss of the SLAM loops (semantic_targets, then the per-pixel
semantic_cross_entropy, summed and scaled by cross_entropy_scale) against its definition,
and the CPU's class-major form of decoder and loss against the plain one."""

import math

import pytest
import torch
import torch.nn.functional as F

from gs3lam.slam.losses import (
    class_major_cross_entropy,
    cross_entropy_scale,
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

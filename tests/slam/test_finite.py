"""finite_flag and the device-side skip of a non-finite optimiser step."""

import pytest
import torch

from gs3lam.slam.finite import all_finite, finite_flag, fused_step_if_finite

NAN, INF = float("nan"), float("inf")


@pytest.mark.parametrize("bad", [NAN, INF, -INF])
def test_finite_flag_sees_one_bad_entry_anywhere(bad):
    tensors = [torch.ones(()), torch.zeros(7, 3), torch.full((1000,), 1e30)]
    assert bool(finite_flag(tensors))
    for i in range(len(tensors)):
        broken = [x.clone() for x in tensors]
        broken[i].view(-1)[-1] = bad
        assert not bool(finite_flag(broken)), i
        assert not all_finite(broken)


def test_finite_flag_of_nothing_is_true_and_empty_tensors_pass():
    assert bool(finite_flag([]))
    assert bool(finite_flag([torch.empty(0), torch.ones(2)]))


def adam_pair():
    """Two fused Adams on the same start: one to fault, one as the reference."""
    made = []
    for _ in range(2):
        a = torch.nn.Parameter(torch.tensor([1.0, -2.0, 3.0]))
        b = torch.nn.Parameter(torch.tensor([[0.5, 0.25]]))
        opt = torch.optim.Adam([{"params": [a], "lr": 0.1}, {"params": [b], "lr": 0.01}],
                               fused=True)  # fmt: skip
        made.append((opt, a, b))
    return made


def set_grads(a, b, ga, gb):
    a.grad, b.grad = torch.tensor(ga), torch.tensor(gb)


def test_a_step_with_a_non_finite_gradient_or_loss_changes_nothing():
    (opt, a, b), (ref, ra, rb) = adam_pair()
    for loss, ga in ((1.0, [1.0, NAN, 0.0]), (INF, [1.0, 1.0, 1.0]), (2.0, [0.5, -1.0, 2.0])):
        set_grads(a, b, ga, [[1.0, -1.0]])
        bad = fused_step_if_finite(opt, torch.tensor(loss))
        assert bool(bad) == (not (torch.isfinite(torch.tensor(ga)).all() and loss < INF))
    # The two bad steps were not taken at all: one good step, as in a plain Adam.
    set_grads(ra, rb, [0.5, -1.0, 2.0], [[1.0, -1.0]])
    ref.step()
    assert torch.equal(a, ra) and torch.equal(b, rb)
    for p, rp in ((a, ra), (b, rb)):
        for key in ("exp_avg", "exp_avg_sq", "step"):
            assert torch.equal(opt.state[p][key], ref.state[rp][key]), key


def test_fused_step_if_finite_refuses_an_unfused_adam():
    p = torch.nn.Parameter(torch.ones(2))
    with pytest.raises(ValueError, match="fused=True"):
        fused_step_if_finite(torch.optim.Adam([p]), torch.tensor(0.0))

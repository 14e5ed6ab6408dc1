import pytest
import torch

from vlash.core import flow


def test_interpolation_endpoints_and_target():
    a, eps = torch.randn(3, 4, 2), torch.randn(3, 4, 2)
    assert torch.allclose(flow.interpolate(a, eps, torch.zeros(3)), eps)
    assert torch.allclose(flow.interpolate(a, eps, torch.ones(3)), a)
    t = torch.tensor([0.25, 0.5, 0.75])
    x = flow.interpolate(a, eps, t)
    # moving along the target velocity for the remaining time lands on the data
    assert torch.allclose(x + (1 - t)[:, None, None] * flow.velocity_target(a, eps), a, atol=1e-6)


def test_sample_time_range_and_bias():
    g = torch.Generator().manual_seed(0)
    t = flow.sample_time((20000,), generator=g)
    assert t.min() >= 0 and t.max() <= 1 - 1e-3 + 1e-6
    # Beta(1.5, 1) on the noise level: E[s] = 0.6, so E[t] ~ 0.4
    assert abs(t.mean().item() - 0.4) < 0.01
    u = flow.sample_time((20000,), alpha=1.0, generator=g)
    assert abs(u.mean().item() - 0.5) < 0.01
    with pytest.raises(ValueError):
        flow.sample_time((2,), alpha=2.0, beta=2.0)


def test_flow_loss_masks_padding_and_invalid_branches():
    a = torch.zeros(2, 3, 4, 1)
    eps = torch.zeros_like(a)
    v = torch.zeros_like(a)
    v[0, 0] = 1.0  # branch (0,0): error 1 everywhere
    v[0, 1, 2:] = 10.0  # padded steps of branch (0,1) must not count
    pad = torch.zeros(2, 3, 4, dtype=torch.bool)
    pad[0, 1, 2:] = True
    pad[1, 2] = True  # fully padded branch -> invalid
    valid = torch.ones(2, 3, dtype=torch.bool)
    valid[1, 0] = False
    out = flow.flow_loss(v, a, eps, action_is_pad=pad, branch_valid=valid)
    assert out.per_branch[0, 0].item() == pytest.approx(1.0)
    assert out.per_branch[0, 1].item() == 0.0
    assert out.valid.tolist() == [[True, True, True], [False, True, False]]
    assert out.loss.item() == pytest.approx(1.0 / 4)


def test_packed_loss_equals_mean_of_single_offset_losses():
    torch.manual_seed(0)
    v, a, eps = (torch.randn(5, 4, 8, 3) for _ in range(3))
    packed = flow.flow_loss(v, a, eps).loss
    singles = torch.stack([flow.flow_loss(v[:, i], a[:, i], eps[:, i]).loss for i in range(4)])
    torch.testing.assert_close(packed, singles.mean())


def test_dim_mask_excludes_padded_dims():
    a, eps = torch.zeros(1, 2, 3), torch.zeros(1, 2, 3)
    v = torch.tensor([[[1.0, 1.0, 100.0], [1.0, 1.0, 100.0]]])
    out = flow.flow_loss(v, a, eps, dim_mask=torch.tensor([True, True, False]))
    assert out.loss.item() == pytest.approx(1.0)


def test_euler_with_exact_velocity_recovers_data():
    a, eps = torch.randn(2, 5, 3), torch.randn(2, 5, 3)
    # the ideal velocity field for a single data point is constant a - eps
    x = flow.euler_sample(lambda x, t: a - eps, eps, num_steps=7)
    torch.testing.assert_close(x, a)
    # and the time passed to the model is per sample and starts at 0
    seen = []
    flow.euler_sample(lambda x, t: (seen.append(t.clone()), torch.zeros_like(x))[1], eps, 4)
    assert [s.tolist() for s in seen] == [[0.0, 0.0], [0.25, 0.25], [0.5, 0.5], [0.75, 0.75]]


def _reference_euler(velocity_fn, noise, num_steps):
    """The Euler loop as written before the flow core was shared (the formula, inline)."""
    x, dt = noise, 1.0 / num_steps
    for i in range(num_steps):
        x = x + dt * velocity_fn(x, torch.full(noise.shape[:-2], i * dt, dtype=noise.dtype))
    return x


def test_flow_matching_loss_equals_the_hand_computation():
    g = torch.Generator().manual_seed(0)
    actions = torch.randn(3, 2, 4, 2, generator=g)
    w = torch.randn(2, 2, generator=g)
    pad = torch.zeros(3, 2, 4, dtype=torch.bool)
    pad[0, 1, 2:] = True
    valid = torch.tensor([[True, True], [True, False], [True, True]])
    dims = torch.tensor([True, False])

    def velocity(x, t):
        return torch.tanh(x @ w) * (1 + t[..., None, None])

    out = flow.flow_matching_loss(
        velocity,
        actions,
        generator=torch.Generator().manual_seed(7),
        action_is_pad=pad,
        branch_valid=valid,
        dim_mask=dims,
    )
    # by hand: noise first, then time (pi0's Beta(1.5, 1) noise level), from one generator
    g = torch.Generator().manual_seed(7)
    eps = torch.randn(actions.shape, generator=g)
    t = 1.0 - (torch.rand(3, 2, generator=g) ** (1 / 1.5) * (1 - 1e-3) + 1e-3)
    tt = t[..., None, None]
    x_t = (1 - tt) * eps + tt * actions
    err = (velocity(x_t, t) - (actions - eps)) ** 2
    m = (~pad)[..., None].float() * dims.float()
    per_branch = (err * m).sum((-1, -2)) / m.sum((-1, -2))
    assert torch.equal(out.per_branch, per_branch)
    assert out.valid.tolist() == valid.tolist()
    torch.testing.assert_close(out.loss, per_branch[valid].mean())
    # given noise and time are used as they are, and draw nothing
    g = torch.Generator().manual_seed(1)
    again = flow.flow_matching_loss(velocity, actions, noise=eps, time=t, generator=g)
    assert torch.equal(again.loss, flow.flow_loss(velocity(x_t, t), actions, eps).loss)
    assert torch.equal(g.get_state(), torch.Generator().manual_seed(1).get_state())


def test_euler_sample_is_bit_identical_to_the_reference_loop():
    g = torch.Generator().manual_seed(3)
    w = torch.randn(3, 3, generator=g)
    noise = torch.randn(4, 6, 3, generator=g)

    def velocity(x, t):
        return torch.sin(x @ w) + t[:, None, None] * x

    for steps in (1, 5, 10):
        assert torch.equal(
            flow.euler_sample(velocity, noise, steps), _reference_euler(velocity, noise, steps)
        )
    with pytest.raises(ValueError):
        flow.euler_sample(velocity, noise, 0)


def test_time_embedding_is_pi0s_sinusoid():
    t = torch.tensor([[0.0, 0.5], [0.25, 1.0]])
    e = flow.time_embedding(t, 8)
    period = 4e-3 * (4.0 / 4e-3) ** torch.linspace(0, 1, 4)
    ang = t[..., None] * (2 * torch.pi / period)
    assert e.shape == (2, 2, 8)
    torch.testing.assert_close(e, torch.cat([ang.sin(), ang.cos()], -1))

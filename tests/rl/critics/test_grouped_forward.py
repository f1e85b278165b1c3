"""The scoring paths that compute a state's share of the first layer once per state equal the
plain forward on the concatenated inputs."""

from __future__ import annotations

import pytest
import torch

from rl.critics.networks import EnsembleMLP
from rl.critics.plan_vae import PlanVAE


@pytest.mark.parametrize("b,n", [(1, 1), (1, 16), (3, 5)])
def test_ensemble_forward_grouped_matches_forward(b: int, n: int) -> None:
    torch.manual_seed(0)
    net = EnsembleMLP(5, 12 + 40, [32, 24], 3)
    shared, rows = torch.randn(b, 12), torch.randn(b, n, 40)
    x = torch.cat([shared.unsqueeze(1).expand(b, n, 12), rows], -1).reshape(b * n, 52)
    with torch.no_grad():
        ref = net(x)
        ours = net.forward_grouped(shared, rows)
    assert ours.shape == (5, b * n, 3)
    torch.testing.assert_close(ours, ref, atol=1e-5, rtol=1e-5)
    # autograd works too, and gives the plain path's gradients
    net.zero_grad()
    net.forward_grouped(shared, rows).square().sum().backward()
    grads = [p.grad.clone() for p in net.parameters()]
    net.zero_grad()
    net(x).square().sum().backward()
    for g, p in zip(grads, net.parameters()):
        torch.testing.assert_close(g, p.grad, atol=1e-4, rtol=1e-4)
    with pytest.raises(ValueError, match="forward_grouped"):
        net.forward_grouped(shared, rows[..., :-1])


@pytest.mark.parametrize("b,n", [(1, 16), (3, 5)])
def test_plan_vae_grouped_encode_matches_encode_mean(b: int, n: int) -> None:
    torch.manual_seed(1)
    vae = PlanVAE(10, 24, 6, [32, 32])
    obs, chunk = torch.randn(b, 10), torch.randn(b, n, 24)
    with torch.no_grad():
        ref = vae.encode_mean(obs.unsqueeze(1).expand(b, n, 10).reshape(b * n, 10), chunk.reshape(b * n, 24))
        ours = vae.encode_mean_grouped(obs, chunk)
        torch.testing.assert_close(ours, ref.view(b, n, 6), atol=1e-5, rtol=1e-5)
        vae.posterior[-1].bias.add_(0.5)  # the cached weights follow in-place updates
        ref = vae.encode_mean(obs.unsqueeze(1).expand(b, n, 10).reshape(b * n, 10), chunk.reshape(b * n, 24))
        torch.testing.assert_close(vae.encode_mean_grouped(obs, chunk), ref.view(b, n, 6), atol=1e-5, rtol=1e-5)
    vae.load_state_dict(PlanVAE(10, 24, 6, [32, 32]).state_dict())  # and load_state_dict
    with torch.no_grad():
        ref = vae.encode_mean(obs.unsqueeze(1).expand(b, n, 10).reshape(b * n, 10), chunk.reshape(b * n, 24))
        torch.testing.assert_close(vae.encode_mean_grouped(obs, chunk), ref.view(b, n, 6), atol=1e-5, rtol=1e-5)
    with pytest.raises(RuntimeError, match="no_grad"):
        vae.encode_mean_grouped(obs, chunk)

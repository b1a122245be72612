"""Reward value model: returns-to-go targets, shapes, and learning a known value."""

import numpy as np
import pytest
import torch

from exicl_algos.exicl.diffusion import GaussianDiffusion, TemporalUnet
from exicl_algos.exicl.value_model import ValueModel, discounted_returns_to_go, value_loss, window_returns


def test_returns_to_go_reach_the_end_of_the_episode():
    g = discounted_returns_to_go(np.array([0.0, 0.0, 1.0]), gamma=0.5)
    np.testing.assert_allclose(g, [0.25, 0.5, 1.0])
    starts = np.array([[0, 0], [0, 2], [1, 0]])
    np.testing.assert_allclose(window_returns([np.array([0.0, 0.0, 1.0]), np.array([2.0])], starts, 0.5), [0.25, 1.0, 2.0])


def test_shapes_and_bad_input():
    model = ValueModel(6, 16, width=8, multipliers=(1, 2))
    assert model(torch.randn(3, 16, 6), torch.tensor([0, 3, 9])).shape == (3,)
    with pytest.raises(ValueError, match="expected"):
        model(torch.randn(3, 8, 6), torch.zeros(3, dtype=torch.long))
    with pytest.raises(ValueError, match="multiple"):
        ValueModel(6, 10, multipliers=(1, 2, 4))


def test_learns_a_value_that_depends_on_the_window():
    torch.manual_seed(0)
    H, D = 8, 2
    windows = torch.randn(512, H, D)
    targets = windows[:, :, 0].mean(dim=1) * 3.0  # value = 3 * mean of the first channel
    diffusion = GaussianDiffusion(TemporalUnet(D, H, width=8, multipliers=(1, 2)), H, D, 1, n_steps=10)
    model = ValueModel(D, H, width=8, multipliers=(1, 2))
    optimizer = torch.optim.Adam(model.parameters(), lr=2e-3)
    losses = []
    for _ in range(200):
        idx = torch.randint(0, 512, (32,))
        loss = value_loss(model, diffusion.q_sample, 1, windows[idx], targets[idx])  # step 0 only: near clean
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    assert np.mean(losses[-20:]) < 0.3 * np.mean(losses[:20])

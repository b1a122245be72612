"""ExICL's one-exp Mish is torch's Mish: same values and gradients, also at the extremes."""

import pytest
import torch

from exicl_algos.exicl.activations import Mish, mish


@pytest.mark.parametrize("dtype, tolerance", [(torch.float64, 1e-12), (torch.float32, 2e-6)])
def test_values_and_gradients_match_torch_mish(dtype, tolerance):
    x = torch.cat([torch.linspace(-40, 40, 4001, dtype=dtype), torch.tensor([0.0, -1e-8, 1e-8, 19.99, 20.01], dtype=dtype)])
    ours = x.clone().requires_grad_(True)
    reference = x.clone().requires_grad_(True)
    mish(ours).sum().backward()
    torch.nn.functional.mish(reference).sum().backward()
    assert torch.allclose(mish(x), torch.nn.functional.mish(x), atol=tolerance * 40, rtol=tolerance)
    assert torch.allclose(ours.grad, reference.grad, atol=tolerance * 40, rtol=tolerance)
    assert torch.isfinite(ours.grad).all()


def test_gradcheck_and_module_form():
    x = torch.randn(3, 5, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(mish, (x,))
    assert torch.equal(Mish()(x), mish(x))
    assert list(Mish().parameters()) == []  # checkpoints written with torch.nn.Mish load unchanged

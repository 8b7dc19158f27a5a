"""A network's untrained twin, for the validate stage's "does the agent read its inputs"
check: the same architecture with every layer re-initialised as PyTorch initialises it."""

from __future__ import annotations

from typing import Any


def reinitialised(net: Any, seed: int) -> Any:
    """A deep copy of torch module ``net`` with every layer's ``reset_parameters`` run under
    torch seed ``seed``, in evaluation mode; the global torch RNG is left as it was."""
    import copy

    import torch

    net = copy.deepcopy(net)
    saved = torch.random.get_rng_state()
    torch.manual_seed(seed)
    for module in net.modules():
        if hasattr(module, "reset_parameters"):
            module.reset_parameters()
    torch.random.set_rng_state(saved)
    net.eval()
    return net

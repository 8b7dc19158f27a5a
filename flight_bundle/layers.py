"""Dense layers as a bundle stores them: their activations and the shape check that they chain.

Shared by the MLP policies (:mod:`flight_bundle.inference`) and the recurrent policy's head
(:mod:`flight_bundle.lstm`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from schemas.bundle import LayerMeta
from schemas.errors import BundleError

ACTIVATIONS = {
    "tanh": np.tanh,
    "relu": lambda x: np.maximum(x, 0.0),
    "identity": lambda x: x,
}


def check_dense_chain(layers: Sequence[LayerMeta], width: int,
                      shapes: Mapping[str, tuple[int, ...]], chain: str) -> tuple[set[str], int]:
    """Check that ``layers`` chain from ``width`` inputs, on the array shapes alone.

    Args:
        chain: What a break means, for the message (``"the arrays do not chain from ..."``).

    Returns:
        The arrays' keys and the last layer's output width.

    Raises:
        BundleError: an array is missing or of a shape that does not chain, named.
    """
    used: set[str] = set()
    for i, layer in enumerate(layers):
        for key, what in ((layer.weight, "weight"), (layer.bias, "bias")):
            if key not in shapes:
                raise BundleError(f"policy.npz: layers[{i}].{what}: no array {key!r}; has "
                                  f"{sorted(shapes)[:16]}")
        W, b = tuple(shapes[layer.weight]), tuple(shapes[layer.bias])
        if len(W) != 2 or b != (W[0],) or W[1] != width:
            raise BundleError(
                f"policy.npz: layers[{i}]: expected weight {layer.weight!r} (out, {width}) and "
                f"bias {layer.bias!r} (out,), got {W} and {b}; {chain}"
            )
        used |= {layer.weight, layer.bias}
        width = W[0]
    return used, width

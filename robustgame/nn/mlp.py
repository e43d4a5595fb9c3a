"""A plain multilayer perceptron on flat features (the paper's forecaster and adversary)."""

from __future__ import annotations

from torch import Tensor, nn

__all__ = ["MLP"]


class MLP(nn.Module):
    """``num_layers`` fully connected layers with ReLU between them: ``[N, in] -> [N, out]``.

    With the defaults (``num_layers=2``) this is the paper's network: Linear → ReLU → Linear.

    Args:
        in_features, out_features: sizes of the input and output vectors.
        hidden_size: width of every hidden layer.
        num_layers: number of linear layers (≥ 1; 1 is a linear map).
        zero_last: initialise the last layer's weight and bias to zero, so the network
            outputs exactly zero at initialisation (used by the adversaries).
    """

    def __init__(
        self, in_features: int, out_features: int, hidden_size: int = 64, num_layers: int = 2, zero_last: bool = False
    ) -> None:
        super().__init__()
        _check_positive(in_features=in_features, out_features=out_features, hidden_size=hidden_size,
                        num_layers=num_layers)
        sizes = [in_features] + [hidden_size] * (num_layers - 1) + [out_features]
        layers: list[nn.Module] = []
        for i in range(num_layers):
            layers.append(nn.Linear(sizes[i], sizes[i + 1]))
            if i < num_layers - 1:
                layers.append(nn.ReLU())
        self.layers = nn.Sequential(*layers)
        if zero_last:
            nn.init.zeros_(self.layers[-1].weight)
            nn.init.zeros_(self.layers[-1].bias)

    def forward(self, x: Tensor) -> Tensor:
        """``x [N, in_features] -> [N, out_features]``."""
        return self.layers(x)


def _check_positive(**sizes: int) -> None:
    for name, value in sizes.items():
        if not isinstance(value, int) or isinstance(value, bool) or value < 1:
            raise ValueError(f"{name} must be a positive integer, got {value!r}")

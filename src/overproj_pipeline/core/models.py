"""OverProjNet: a small fully connected network mapping a 2D box (4 numbers) to a ground-projection pixel (2)."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

#: Hidden-layer widths of the paper's architectures ("linear" is the 4 -> 2 perceptron).
ARCHITECTURES: dict[str, tuple[int, ...]] = {
    "linear": (),
    "XS": (16,),
    "S": (16, 16),
    "M": (16, 64, 16),
    "L": (16, 64, 128, 64, 16),
    "XL": (16, 64, 256, 1024, 256, 64, 16),
}


class OverProjNet(nn.Module):
    """MLP: [Linear (-> BatchNorm1d) -> ReLU] per hidden width, optional Dropout, then a Linear output.

    With ``batch_norm`` every hidden Linear has no bias (BatchNorm's shift replaces it). Dropout, when
    ``dropout > 0``, sits after the last hidden ReLU only. Weights keep PyTorch's default initialisation.
    """

    def __init__(
        self,
        hidden: Sequence[int],
        batch_norm: bool = False,
        dropout: float = 0.0,
        n_in: int = 4,
        n_out: int = 2,
    ) -> None:
        super().__init__()
        if not 0.0 <= dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {dropout}")
        if dropout > 0 and not hidden:
            raise ValueError("dropout needs at least one hidden layer")
        self.hidden = tuple(int(h) for h in hidden)
        self.batch_norm = bool(batch_norm)
        self.dropout = float(dropout)
        self.n_in, self.n_out = int(n_in), int(n_out)

        layers: list[nn.Module] = []
        width = self.n_in
        for h in self.hidden:
            layers.append(nn.Linear(width, h, bias=not self.batch_norm))
            if self.batch_norm:
                layers.append(nn.BatchNorm1d(h, momentum=0.1))
            layers.append(nn.ReLU())
            width = h
        if self.dropout > 0:
            layers.append(nn.Dropout(self.dropout))
        layers.append(nn.Linear(width, self.n_out))
        self.net = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


def build_model(arch: str, batch_norm: bool = False, dropout: float = 0.0) -> OverProjNet:
    """Build a named architecture from :data:`ARCHITECTURES`."""
    if arch not in ARCHITECTURES:
        raise ValueError(f"unknown architecture {arch!r}; valid: {', '.join(ARCHITECTURES)}")
    return OverProjNet(ARCHITECTURES[arch], batch_norm=batch_norm, dropout=dropout)

"""MLPs, and a vectorised ensemble of K MLPs evaluated as one batched matmul per layer.

An ensemble member ``k`` is the MLP ``f_k(x) = W^L_k relu(... relu(x W^1_k + b^1_k) ...) + b^L_k``.
All K members share their input, so the first layer stacks the K weight matrices side by side,
``W^1 = [W^1_1 | ... | W^1_K]  [in, K * h]``, and computes every member's first hidden layer with a
single ``x @ W^1``; the later layers hold ``[K, h_in, h_out]`` weights and run as one ``baddbmm``.
No Python loop over members, at training or at inference.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn


def _uniform_init_(t: torch.Tensor, fan_in: int) -> None:
    """``U(-1/sqrt(fan_in), 1/sqrt(fan_in))``, PyTorch's default for ``nn.Linear``, per member."""
    bound = 1.0 / math.sqrt(fan_in)
    nn.init.uniform_(t, -bound, bound)


class SharedInputEnsembleLinear(nn.Module):
    """First ensemble layer: ``[N, in] -> [K, N, out]``, one matmul for all K members."""

    def __init__(self, k: int, in_features: int, out_features: int) -> None:
        super().__init__()
        self.k, self.in_features, self.out_features = k, in_features, out_features
        self.weight = nn.Parameter(torch.empty(in_features, k, out_features))  # member dim 1
        self.bias = nn.Parameter(torch.empty(k, 1, out_features))
        _uniform_init_(self.weight, in_features)
        _uniform_init_(self.bias, in_features)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        n = x.shape[0]
        h = (x @ self.weight.view(self.in_features, self.k * self.out_features)).view(n, self.k, self.out_features)
        return h.transpose(0, 1) + self.bias

    def extra_repr(self) -> str:
        return f"k={self.k}, in_features={self.in_features}, out_features={self.out_features}"


class EnsembleLinear(nn.Module):
    """Later ensemble layer: ``[K, N, in] -> [K, N, out]``, ``y_k = x_k W_k + b_k`` as one ``baddbmm``."""

    def __init__(self, k: int, in_features: int, out_features: int) -> None:
        super().__init__()
        self.k, self.in_features, self.out_features = k, in_features, out_features
        self.weight = nn.Parameter(torch.empty(k, in_features, out_features))  # member dim 0
        self.bias = nn.Parameter(torch.empty(k, 1, out_features))
        _uniform_init_(self.weight, in_features)
        _uniform_init_(self.bias, in_features)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.baddbmm(self.bias, x, self.weight)

    def extra_repr(self) -> str:
        return f"k={self.k}, in_features={self.in_features}, out_features={self.out_features}"


def grouped_first_layer(shared_term: torch.Tensor, rows: torch.Tensor, w_rows: torch.Tensor) -> torch.Tensor:
    """``rows W_R + shared_term`` for ``n`` rows per group: ``shared_term [B, H]`` (the group's
    share of a first layer, bias included), ``rows [B, n, R]``, ``w_rows [R, H]`` -> ``[B * n, H]``.

    For ``B = 1`` the shared term is the ``addmm`` bias itself; otherwise it is broadcast over
    each group's ``n`` rows in place.
    """
    b, n, r = rows.shape
    flat = rows.reshape(b * n, r)
    if b == 1:
        return torch.addmm(shared_term, flat, w_rows)
    return (flat @ w_rows).view(b, n, -1).add_(shared_term.unsqueeze(1)).view(b * n, -1)


class EnsembleMLP(nn.Module):
    """K independent ReLU MLPs on a shared input: ``[N, in] -> [K, N, out]``.

    Members differ only by their initialisation (and, when trained with bootstrap weights, by
    the rows they weight), so their spread measures disagreement away from the data.
    """

    def __init__(self, k: int, in_features: int, hidden_sizes: Sequence[int], out_features: int) -> None:
        super().__init__()
        if k < 1:
            raise ValueError(f"ensemble size must be >= 1, got {k}")
        if not hidden_sizes:
            raise ValueError("EnsembleMLP needs at least one hidden layer")
        self.k = k
        sizes = [int(h) for h in hidden_sizes]
        layers: list[nn.Module] = [SharedInputEnsembleLinear(k, in_features, sizes[0]), nn.ReLU()]
        for h_in, h_out in zip(sizes[:-1], sizes[1:]):
            layers += [EnsembleLinear(k, h_in, h_out), nn.ReLU()]
        layers.append(EnsembleLinear(k, sizes[-1], out_features))
        self.layers = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.dim() != 2:
            raise ValueError(f"EnsembleMLP expects a shared input [N, in], got shape {list(x.shape)}")
        return self.layers(x)

    def forward_grouped(self, shared: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
        """``forward`` of ``n`` rows per group that start with the same ``shared`` features.

        ``shared [B, S]`` and ``rows [B, n, R]`` stand for the inputs
        ``x[b * n + i] = [shared[b], rows[b, i]]`` (``S + R = in``); returns ``[K, B * n, out]``,
        what ``forward(x)`` returns up to float rounding. The first layer splits as
        ``x W^1 + b^1 = rows W^1_R + (shared W^1_S + b^1)``, so the shared term is computed once
        per group instead of once per row, and the ReLUs run in place (for sampling-time
        scoring; autograd works too).
        """
        first, *rest = self.layers._modules.values()  # (slicing a Sequential builds a new one)
        assert isinstance(first, SharedInputEnsembleLinear)
        b, n, r = rows.shape
        s = shared.shape[-1]
        if shared.dim() != 2 or shared.shape[0] != b or s + r != first.in_features:
            raise ValueError(
                f"forward_grouped needs shared [B, S] and rows [B, n, R] with S + R = {first.in_features}, got "
                f"{list(shared.shape)} and {list(rows.shape)}"
            )
        k, h = first.k, first.out_features
        w = first.weight.view(first.in_features, k * h)
        shared_term = torch.addmm(first.bias.view(1, k * h), shared, w[:s])  # [B, K*h]
        x = grouped_first_layer(shared_term, rows, w[s:])
        x = x.view(b * n, k, h).transpose(0, 1)  # [K, B*n, h]
        for layer in rest:
            if isinstance(layer, nn.ReLU):
                x = x.relu_()
            else:
                x = layer(x)
        return x

    @torch.no_grad()
    def broadcast_member(self, index: int) -> None:
        """Overwrite every member with member ``index``: afterwards all members agree exactly."""
        if not 0 <= index < self.k:
            raise ValueError(f"member index must be in [0, {self.k}), got {index}")
        for layer in self.layers:
            if isinstance(layer, SharedInputEnsembleLinear):
                layer.weight.copy_(layer.weight[:, index : index + 1].clone().expand_as(layer.weight))
                layer.bias.copy_(layer.bias[index : index + 1].clone().expand_as(layer.bias))
            elif isinstance(layer, EnsembleLinear):
                layer.weight.copy_(layer.weight[index : index + 1].clone().expand_as(layer.weight))
                layer.bias.copy_(layer.bias[index : index + 1].clone().expand_as(layer.bias))


def mlp(in_features: int, hidden_sizes: Sequence[int], out_features: int) -> nn.Sequential:
    """Plain ReLU MLP ``in -> hidden... -> out``."""
    layers: list[nn.Module] = []
    last = in_features
    for h in hidden_sizes:
        layers += [nn.Linear(last, int(h)), nn.ReLU()]
        last = int(h)
    layers.append(nn.Linear(last, out_features))
    return nn.Sequential(*layers)

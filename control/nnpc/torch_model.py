"""The network in torch, for training and for the paper's exact sliding-window prediction."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import nn

from control.nnpc.model import DOFS, NNPCWeights, Standardisation


class TwistLSTM(nn.Module):
    """FC + ReLU -> 3 x LSTM(100) -> FC, residual: ``x_{t+1} = x_t + f(x_<=t)`` (standardised)."""

    def __init__(self, hidden: int = 100, layers: int = 3) -> None:
        super().__init__()
        self.inp = nn.Linear(DOFS, hidden)
        self.lstm = nn.LSTM(hidden, hidden, layers, batch_first=True)
        self.out = nn.Linear(hidden, DOFS)

    def forward(self, x: torch.Tensor, state: Any = None) -> tuple[torch.Tensor, Any]:
        y, state = self.lstm(torch.relu(self.inp(x)), state)
        return x + self.out(y), state


def rollout(model: TwistLSTM, context: torch.Tensor, horizon: int, *, detach: bool = True) -> torch.Tensor:
    """Iterated prediction carrying the LSTM state: ``horizon`` steps after ``context`` (B, T, 6)."""
    pred, state = model(context)
    step = pred[:, -1:]
    outs = [step]
    for _ in range(horizon - 1):
        inp = step.detach() if detach else step
        step, state = model(inp, state)
        outs.append(step)
    return torch.cat(outs, dim=1)


@torch.no_grad()
def sliding_window_rollout(model: TwistLSTM, window: torch.Tensor, horizon: int) -> torch.Tensor:
    """The paper's exact scheme: each step re-runs the whole window, then slides it by one."""
    win = window.clone()
    outs = []
    for _ in range(horizon):
        pred, _ = model(win)
        step = pred[:, -1:]
        outs.append(step)
        win = torch.cat([win[:, 1:], step], dim=1)
    return torch.cat(outs, dim=1)


def to_weights(model: TwistLSTM, std: Standardisation, header: dict[str, Any]) -> NNPCWeights:
    lstm = model.lstm
    layers = lstm.num_layers

    def arr(t: torch.Tensor) -> np.ndarray:
        return t.detach().cpu().numpy().astype(np.float32)

    return NNPCWeights(
        w_in=arr(model.inp.weight),
        b_in=arr(model.inp.bias),
        w_ih=[arr(getattr(lstm, f"weight_ih_l{i}")) for i in range(layers)],
        w_hh=[arr(getattr(lstm, f"weight_hh_l{i}")) for i in range(layers)],
        b=[arr(getattr(lstm, f"bias_ih_l{i}") + getattr(lstm, f"bias_hh_l{i}")) for i in range(layers)],
        w_out=arr(model.out.weight),
        b_out=arr(model.out.bias),
        standardisation=std,
        header=header,
    )


def from_weights(weights: NNPCWeights) -> TwistLSTM:
    model = TwistLSTM(weights.hidden, weights.layers)
    with torch.no_grad():
        model.inp.weight.copy_(torch.from_numpy(weights.w_in))
        model.inp.bias.copy_(torch.from_numpy(weights.b_in))
        model.out.weight.copy_(torch.from_numpy(weights.w_out))
        model.out.bias.copy_(torch.from_numpy(weights.b_out))
        for i in range(weights.layers):
            getattr(model.lstm, f"weight_ih_l{i}").copy_(torch.from_numpy(weights.w_ih[i]))
            getattr(model.lstm, f"weight_hh_l{i}").copy_(torch.from_numpy(weights.w_hh[i]))
            getattr(model.lstm, f"bias_ih_l{i}").copy_(torch.from_numpy(weights.b[i]))
            getattr(model.lstm, f"bias_hh_l{i}").zero_()
    return model

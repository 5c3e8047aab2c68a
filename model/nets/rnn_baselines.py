"""The paper's recurrent competitors (its Tables 1 and 2), trained and evaluated like the MHU (torch).

Each takes normalised observed poses (N, T', D) and returns `steps` predicted poses (N, steps, D), the
interface of model/nets/mhu.py's MotionPredictor, so the trainer, export and evaluation are shared:

    ResGRU   Martinez et al. 2017: a single GRU layer (hidden_dim units) reads the observed frames; the
             decoder starts from the last observed pose and predicts pose + W h (the residual), feeding each
             prediction back in (their "sampling-based" decoding).
    ERD      Fragkiadaki et al. 2015: a fully connected encoder (500, 500 units), two LSTM layers
             (hidden_dim), a fully connected decoder (500, 100) and a linear output.
    LSTM3LR  Fragkiadaki et al. 2015: three LSTM layers (hidden_dim) and a linear output.

Choice: ERD and LSTM-3LR read the observed frames, then run on their own output for the predicted frames,
as they are evaluated; the originals trained with teacher forcing and input noise, whereas here every model
is trained by the same loss over its own predicted frames (model/nets/expmap.py's training_loss), so the comparison
is of the architectures under one training set-up. Hidden layers use ReLU between the fully connected layers.
"""

import torch
from torch import nn


class ResGRU(nn.Module):
    def __init__(self, pose_dim, hidden_dim=1024):
        super().__init__()
        self.cell = nn.GRUCell(pose_dim, hidden_dim)
        self.out = nn.Linear(hidden_dim, pose_dim)

    def forward(self, history, steps):
        h = None
        for t in range(history.shape[1] - 1):  # the encoder: all but the last observed frame
            h = self.cell(history[:, t], h)
        pose, predictions = history[:, -1], []
        for _ in range(steps):
            h = self.cell(pose, h)
            pose = pose + self.out(h)  # the residual connection
            predictions.append(pose)
        return torch.stack(predictions, dim=1)


class _StackedLSTM(nn.Module):
    """Encoder -> LSTM layers -> decoder, stepped one frame at a time over observed, then own, frames."""

    def __init__(self, encoder, layers, hidden_dim, decoder):
        super().__init__()
        self.encoder, self.decoder = encoder, decoder
        self.cells = nn.ModuleList(nn.LSTMCell(i, hidden_dim) for i in layers)

    def step(self, x, states):
        x = self.encoder(x)
        new = []
        for cell, state in zip(self.cells, states):
            h, c = cell(x, state)
            new.append((h, c))
            x = h
        return self.decoder(x), new

    def forward(self, history, steps):
        states = [None] * len(self.cells)
        for t in range(history.shape[1]):
            output, states = self.step(history[:, t], states)
        predictions = [output]
        for _ in range(steps - 1):
            output, states = self.step(output, states)
            predictions.append(output)
        return torch.stack(predictions, dim=1)


class ERD(_StackedLSTM):
    def __init__(self, pose_dim, hidden_dim=1000):
        encoder = nn.Sequential(nn.Linear(pose_dim, 500), nn.ReLU(), nn.Linear(500, 500))
        decoder = nn.Sequential(nn.Linear(hidden_dim, 500), nn.ReLU(), nn.Linear(500, 100), nn.ReLU(),
                                nn.Linear(100, pose_dim))
        super().__init__(encoder, [500, hidden_dim], hidden_dim, decoder)


class LSTM3LR(_StackedLSTM):
    def __init__(self, pose_dim, hidden_dim=1000):
        super().__init__(nn.Identity(), [pose_dim, hidden_dim, hidden_dim], hidden_dim,
                         nn.Linear(hidden_dim, pose_dim))


BASELINES = {"res_gru": ResGRU, "erd": ERD, "lstm3lr": LSTM3LR}

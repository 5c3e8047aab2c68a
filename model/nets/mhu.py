"""The MHU motion predictor of Tang, Ma, Liu and Zheng, IJCAI 2018 (paper: ../shared/paper/mhu-ijcai2018.txt), torch.

One module per equation, read top to bottom:
    SkeletonEmbedding  Sec. 3.2   h_e1 = W_e1 x + b_e1, h_e2 = ReLU(h_e1), e = W_e2 [h_e1; h_e2] + b_e2
    MotionContext      eq. 3-5    beta = W_b tanh(U_bv v + U_be e + b_b), alpha = softmax(beta), h_mc = sum alpha e
    EncoderContext     (variants) the conventional encoder-decoder context: last hidden state of a GRU
    MHU                eq. 6-8    v = W_v relu(U_vh h_mc + b_v) + U_vx x + b_vh, z = sigmoid(W_z relu(U_zx x + b_z) + b_zx),
                                  x_next = (1 - z) * v + z * x
    LabelContext       Sec. 4.3   h = ReLU(W [h_mc; E label] + b): the context conditioned on an activity label
    gram_loss          eq. 9-10   1/T sum_t || G(x^_t, x^_{t-1}) - G(x_t, x_{t-1}) ||^2 / (2D)^2,  G(a, b) = [a; b][a; b]^T
    MHUPredictor       Fig. 2     embed the observed frames once, then decode one frame per step
    MotionPredictor               the exp-map skeleton x (the positions one is model/nets/positions.py's)

Choices the paper leaves open (each decided here, with the reason):
- Poses live in the normalised space throughout: x_t in eq. 6-8 and the attention query are normalised
  poses, so the highway update (eq. 8) mixes quantities of one scale.
- The attention query v^{t-1} of eq. 3 is the last pose the decoder produced (the last observed pose for
  the first step), not the MHU's candidate v: it is what the paper's Fig. 2 feeds back, and it exists for
  the first step.
- MHU-MSE and MHU-Gram are "the encoder-decoder framework with MHU": their context is a GRU's last
  hidden state over the embeddings, fixed for all decoding steps (EncoderContext), the context the paper
  argues against.
- Loss scale: both losses are means, the MSE over elements and the gram loss over the (2D)^2 Gram
  entries (eq. 9 sums them), averaged over the T frame pairs and the batch. Summed losses, with the paper's
  learning rate, momentum and clipping, took steps large enough to leave the zero-velocity start for worse
  and, for the gram loss (fourth order in the pose), to diverge; means kept training stable (short runs in
  docs/history.md). The first pair is (first predicted frame, last observed frame), so all T predicted
  frames enter. ||aa^T - bb^T||_F^2 = (a.a)^2 - 2 (a.b)^2 + (b.b)^2 avoids building the matrices.
- Initialisation: U_vx starts as the identity (b_vh = 0) and the gate bias b_zx at GATE_BIAS = 2 (z = 0.88),
  so an untrained MHU mostly carries the pose over (eq. 8) and v is the pose plus a context term: training
  starts near the zero-velocity baseline instead of from a random pose, as highway networks bias their
  gates for the same reason (the short runs that chose this are in docs/history.md).
"""

import torch
from torch import nn


class SkeletonEmbedding(nn.Module):
    """Sec. 3.2: e = W_e2 [h_e1; ReLU(h_e1)] + b_e2 with h_e1 = W_e1 x + b_e1."""

    def __init__(self, pose_dim, embed_dim):
        super().__init__()
        self.first = nn.Linear(pose_dim, embed_dim)  # W_e1, b_e1
        self.second = nn.Linear(2 * embed_dim, embed_dim)  # W_e2, b_e2

    def forward(self, poses):
        h1 = self.first(poses)
        return self.second(torch.cat([h1, torch.relu(h1)], dim=-1))


class MotionContext(nn.Module):
    """Eq. 3-5: temporal attention over all observed embeddings, queried by the last predicted pose."""

    def __init__(self, pose_dim, embed_dim, attention_dim):
        super().__init__()
        self.query = nn.Linear(pose_dim, attention_dim, bias=False)  # U_bv
        self.key = nn.Linear(embed_dim, attention_dim)  # U_be, b_b
        self.score = nn.Linear(attention_dim, 1, bias=False)  # W_b

    def prepare(self, embeddings):
        """The query-independent part of eq. 3, computed once per observed window."""
        return self.key(embeddings)

    def forward(self, pose, embeddings, keys, frames=None):
        """`frames` (N, T) bool, if given: the observed frames attention may look at (a missed frame is not)."""
        alpha = self.weights(self.query(pose), keys, frames)
        return torch.einsum("nt,nte->ne", alpha, embeddings), alpha  # eq. 5

    def features(self, query, keys):
        """tanh(U_bv v + U_be e + b_b) of eq. 3, (N, T, attention_dim), from the projected query U_bv v (N,
        attention_dim) and the prepared keys."""
        return torch.tanh(query.unsqueeze(1) + keys)

    def weights(self, query, keys, frames=None):
        """Eq. 3-4: alpha (N, T) from the projected query and the prepared keys."""
        beta = self.score(self.features(query, keys)).squeeze(-1)  # eq. 3
        if frames is not None:
            beta = torch.where(frames, beta, -1e4)
        return torch.softmax(beta, dim=1)  # eq. 4


class EncoderContext(nn.Module):
    """The MHU-MSE / MHU-Gram context: a GRU encoder's last hidden state, the same at every step."""

    def __init__(self, embed_dim):
        super().__init__()
        self.gru = nn.GRU(embed_dim, embed_dim, batch_first=True)

    def prepare(self, embeddings):
        return self.gru(embeddings)[1][0]

    def forward(self, pose, embeddings, last_hidden, frames=None):
        return last_hidden, None


class LabelContext(nn.Module):
    """Sec. 4.3 (motion transfer): h = ReLU(W [h_mc; E label] + b), the context the MHU decodes from.

    `label` is a one-hot (N, num_labels) of the activity to produce; ReLU as the paper's other
    non-linear layers (eq. 6-7), since the section does not name one.
    """

    def __init__(self, num_labels, context_dim):
        super().__init__()
        self.embed = nn.Linear(num_labels, context_dim, bias=False)  # E: one embedding per activity
        self.fuse = nn.Linear(2 * context_dim, context_dim)  # W, b

    def forward(self, context, label):
        return torch.relu(self.fuse(torch.cat([context, self.embed(label)], dim=-1)))


GATE_BIAS = 2.0
FEATURES = ("pose", "pose_velocity")
VELOCITY_SCALE = 10.0  # per-frame changes of normalised poses are ~0.01-0.1: brought near the poses' scale


class MHU(nn.Module):
    """Eq. 6-8: the modified highway unit.

    The highway (eq. 8) carries the first `state_dim` entries of the input x (all of them by default,
    the exp-map model); the positions model feeds x = [velocity; pose] and carries the velocity.
    """

    def __init__(self, pose_dim, context_dim, hidden_dim, state_dim=None):
        super().__init__()
        self.state_dim = state_dim or pose_dim
        self.context_in = nn.Linear(context_dim, hidden_dim)  # U_vh, b_v
        self.context_out = nn.Linear(hidden_dim, self.state_dim, bias=False)  # W_v
        self.pose_skip = nn.Linear(pose_dim, self.state_dim)  # U_vx, b_vh
        self.gate_in = nn.Linear(pose_dim, hidden_dim)  # U_zx, b_z
        self.gate_out = nn.Linear(hidden_dim, self.state_dim)  # W_z, b_zx
        nn.init.eye_(self.pose_skip.weight)  # v starts as the carried state plus the context term
        nn.init.zeros_(self.pose_skip.bias)
        nn.init.constant_(self.gate_out.bias, GATE_BIAS)

    def forward(self, pose, context):
        return self.update(pose, self.context_in(context))

    def update(self, pose, context_in):
        """Eq. 6-8 given U_vh h_mc + b_v (model/training/lean.py computes that without forming h_mc)."""
        return self.highway(self.pose_skip(pose), self.gate_in(pose), pose[..., :self.state_dim], context_in)

    def highway(self, skip, gate_in, carried, context_in):
        """Eq. 6-8 from the input's projections U_vx x + b_vh and U_zx x + b_z, its carried part and U_vh h_mc + b_v
        (model/training/lean.py projects the input its own way)."""
        v = self.context_out(torch.relu(context_in)) + skip  # eq. 6
        z = torch.sigmoid(self.gate_out(torch.relu(gate_in)))  # eq. 7
        return (1 - z) * v + z * carried, z  # eq. 8


def gram_loss(predicted, target, last_observed, last_true=None):
    """Eq. 9-10 over consecutive frames, (N, T, D) each: the mean over Gram entries, pairs and batch.

    The first pair of each sequence starts from the last observed frame; `last_true`, if given, is the
    true one for the target (a model that estimates the present starts from its estimate)."""
    pred = torch.cat([last_observed.unsqueeze(1), predicted], dim=1)
    true = torch.cat([(last_observed if last_true is None else last_true).unsqueeze(1), target], dim=1)
    a = torch.cat([pred[:, 1:], pred[:, :-1]], dim=-1)  # [x^_t; x^_{t-1}]
    b = torch.cat([true[:, 1:], true[:, :-1]], dim=-1)
    aa, bb, ab = (a * a).sum(-1), (b * b).sum(-1), (a * b).sum(-1)
    return ((aa ** 2 - 2 * ab ** 2 + bb ** 2) / a.shape[-1] ** 2).mean()


def mse_loss(predicted, target):
    """Mean squared error over every element."""
    return torch.mean((predicted - target) ** 2)


class MHUPredictor(nn.Module):
    """Fig. 2: embed the observed frames once, then decode one frame per step with context + MHU.

    The loop is the paper's for every representation; a representation (a subclass) says how its frames
    become the skeleton x of eq. 3-7 and what the MHU's carried state (eq. 8) means:
        observe(history, mask)   the x of the observed frames that have one, (N, T, x_dim)
        next_frame(state, pose)  (next pose, its x) from the MHU's output and the pose before it
    and may say which observed frames attention looks at and where decoding starts:
        frames(mask)             (N, T) bool of the frames with an x that were seen (default: all)
        start(history, observed, context_of)  (starting pose, its x) (default: the last observed frame)
    `mask` (N, T', joints) bool, the joints that were seen, is None for a representation that has none.
    """

    def __init__(self, x_dim, state_dim, embed_dim, hidden_dim, attention_dim, context="attention", num_labels=0):
        super().__init__()
        self.embedding = SkeletonEmbedding(x_dim, embed_dim)
        if context == "attention":
            self.context = MotionContext(x_dim, embed_dim, attention_dim)
        elif context == "encoder":
            self.context = EncoderContext(embed_dim)
        else:
            raise ValueError(f"context must be 'attention' or 'encoder', got {context!r}")
        self.mhu = MHU(x_dim, embed_dim, hidden_dim, state_dim=state_dim)
        self.num_labels = num_labels
        self.label_context = LabelContext(num_labels, embed_dim) if num_labels else None

    def forward(self, history, steps, label=None):
        """(N, T', D) observed poses -> (N, steps, D) predicted poses, both in the representation's space.

        A label-conditioned model (num_labels > 0) also takes `label`, a one-hot (N, num_labels).
        """
        return self.decode(history, steps, label)[1]

    def frames(self, mask):
        return None

    def start(self, history, observed, context_of):
        return history[:, -1], observed[:, -1]

    def decode(self, history, steps, label=None, mask=None):
        """(starting pose (N, D), predicted poses (N, steps, D)): `forward` with where decoding started."""
        if self.num_labels and (label is None or label.shape != (history.shape[0], self.num_labels)):
            got = None if label is None else tuple(label.shape)
            raise ValueError(f"this model needs an activity label of shape ({history.shape[0]}, "
                             f"{self.num_labels}), got {got}")
        observed = self.observe(history, mask)
        embeddings = self.embedding(observed)
        prepared = self.context.prepare(embeddings)
        frames = self.frames(mask)

        def context_of(x):
            context, _ = self.context(x, embeddings, prepared, frames)
            return context if self.label_context is None else self.label_context(context, label)

        start, x = self.start(history, observed, context_of)
        pose, predictions = start, []
        for _ in range(steps):
            state, _ = self.mhu(x, context_of(x))
            pose, x = self.next_frame(state, pose)
            predictions.append(pose)
        return start, torch.stack(predictions, dim=1)


class MotionPredictor(MHUPredictor):
    """The paper's model on normalised exp-map poses; the highway carries the pose.

    features="pose" feeds the normalised pose as the skeleton x, as the paper; "pose_velocity" feeds
    [pose; VELOCITY_SCALE * (pose - previous pose)], the highway still carrying the pose: the attention
    of eq. 3-5 sums embeddings without their order, so from poses alone the decoder cannot tell which way
    the body is moving (docs/history.md measures both).
    """

    def __init__(self, pose_dim, embed_dim=1024, hidden_dim=1024, attention_dim=1024, context="attention",
                 features="pose", num_labels=0):
        if features not in FEATURES:
            raise ValueError(f"features must be one of {FEATURES}, got {features!r}")
        x_dim = 2 * pose_dim if features == "pose_velocity" else pose_dim
        super().__init__(x_dim, pose_dim, embed_dim, hidden_dim, attention_dim, context, num_labels)
        self.with_velocity = features == "pose_velocity"

    def skeleton(self, pose, previous):
        """The x of eq. 3-7 for a normalised pose and the one before it."""
        return torch.cat([pose, VELOCITY_SCALE * (pose - previous)], dim=-1) if self.with_velocity else pose

    def observe(self, history, mask=None):
        return self.skeleton(history[:, 1:], history[:, :-1]) if self.with_velocity else history

    def next_frame(self, state, pose):
        return state, self.skeleton(state, pose)

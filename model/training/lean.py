"""The node's lean graph: a trained positions model's forecast with the linear maps around the embedding folded.

Why not a per-frame encoder cached in the track buffer: the positions model sees every window in the
canonical frame of its newest frame (model/nets/positions.py `window_frame`: origin the last pelvis, heading the
last hips), so when a frame arrives the skeleton x of all 29 older frames changes, and with it every
embedding. Only the first embedding layer is linear in the world positions and could be cached per frame
(a sixth of the work); everything after its ReLU depends on the whole window.

What does not depend on the window is the algebra. With h1_t = W_e1 x_t + b_e1 and r_t = ReLU(h1_t), the
embedding is e_t = W_e2a h1_t + W_e2b r_t + b_e2 (Sec. 3.2, W_e2 = [W_e2a W_e2b]), and it is only ever used
linearly: as the attention keys U_be e_t + b_b (eq. 3) and, summed over frames, as the context
h_mc = sum_t alpha_t e_t (eq. 5) that the MHU reads through U_vh h_mc + b_v (eq. 6). Since the alphas sum to 1,

    keys_t            = (U_be W_e2a W_e1) x_t + (U_be W_e2b) r_t + U_be (W_e2a b_e1 + b_e2) + b_b
    U_vh h_mc + b_v   = (U_vh W_e2a W_e1) x^ + (U_vh W_e2b) r^ + U_vh (W_e2a b_e1 + b_e2) + b_v,
                        x^ = sum_t alpha_t x_t, r^ = sum_t alpha_t r_t

so the embeddings are never formed: per window the keys cost one (x_dim + E) x A product per frame instead of
(x_dim x E) + (2E x E) + (E x A), and each decoding step sums x and r under alpha instead of e. The products
are folded in float64 once, when the lean model is built. tests/model/training/test_lean.py checks it against the model it
was made from.

A predicted pose's x, the standardised [velocity; pose] with seen flags of 1, is read only by linear layers
(the query U_bv of eq. 3, U_vx and U_zx of eq. 6-7), so those three are one product on [velocity; pose] in
metres, the standardisation in its weights and the flags in its bias (`_fold_step_input`); the highway
carries the MHU's state itself, which is that velocity standardised.

Narrowing (`FoldedPredictor.narrow`, `skelcast lean --attention-width A --context-width H`) is the one
approximation here: a trained model uses few of its attention dimensions and MHU context units, so the
others are cut. An attention dimension j enters the score as w_j tanh(.)_j (eq. 3), and the softmax (eq. 4)
ignores what is the same for every frame, so it counts as |w_j| times the spread of tanh(.)_j over the frames
of a window; an MHU context unit i enters v (eq. 6) as W_v[:, i] ReLU(.)_i, so it counts as ||W_v[:, i]|| times
the root mean square of ReLU(.)_i. Both are measured on the windows given, and the largest are kept.
"""

import copy

import torch
from torch import nn

from skelcast.model.nets.mhu import MotionContext
from skelcast.model.nets.mocap_or_camera import MocapOrCameraModel
from skelcast.model.nets.positions import PositionsPredictor, WorldPositionsModel
from skelcast.model.runtime.contract import POSITIONS_HORIZON


def _linear(weight, bias=None):
    layer = nn.Linear(weight.shape[1], weight.shape[0], bias=bias is not None)
    with torch.no_grad():
        layer.weight.copy_(weight)
        if bias is not None:
            layer.bias.copy_(bias)
    return layer


class FoldedPredictor(nn.Module):
    """A trained attention-context MHUPredictor's `decode`, with the embedding folded into keys and context."""

    def __init__(self, predictor):
        super().__init__()
        if (not isinstance(predictor, PositionsPredictor) or not isinstance(predictor.context, MotionContext)
                or predictor.label_context is not None):
            raise ValueError("only an attention-context positions model without labels folds (the node's models)")
        embed, context, mhu = predictor.embedding, predictor.context, predictor.mhu
        e = embed.first.out_features
        with torch.no_grad():
            w1, b1 = embed.first.weight.double(), embed.first.bias.double()
            w2a, w2b = embed.second.weight.double()[:, :e], embed.second.weight.double()[:, e:]
            e_of_x, e_bias = w2a @ w1, w2a @ b1 + embed.second.bias.double()  # e_t = e_of_x x_t + w2b r_t + e_bias
            for name, layer in (("key", context.key), ("context_in", mhu.context_in)):
                w, b = layer.weight.double(), layer.bias.double()
                setattr(self, f"{name}_of_x", _linear((w @ e_of_x).float(), (w @ e_bias + b).float()))
                setattr(self, f"{name}_of_r", _linear((w @ w2b).float()))
        self.predictor = copy.deepcopy(predictor)  # without the layers folded away, so its weights are what runs
        self.predictor.embedding.second = self.predictor.context.key = self.predictor.mhu.context_in = None
        self.masked, self.denoiser = self.predictor.masked, self.predictor.denoiser
        self.trace = None  # while `narrow` measures: the attention features and context units of each step
        self._fold_step_input()

    def _fold_step_input(self):
        """`step_in`: the three layers that read a predicted pose's x (the attention query U_bv, the MHU's U_vx and
        U_zx) as one, reading [velocity; pose] in metres: x's standardisation is folded into its weights, and its
        seen flags, 1 for a predicted pose, into its bias. One product instead of three, and no per-step
        standardising or flags."""
        p = self.predictor
        layers = (p.context.query, p.mhu.pose_skip, p.mhu.gate_in)
        with torch.no_grad():
            weight = torch.cat([layer.weight.double() for layer in layers])
            bias = torch.cat([torch.zeros(layer.out_features, dtype=torch.float64) if layer.bias is None
                              else layer.bias.double() for layer in layers])
            std, mean = p.feature_std.double(), p.feature_mean.double()
            of_metres = weight[:, :len(std)] / std
            bias = bias + weight[:, len(std):].sum(dim=1) - of_metres @ mean
            self.step_in = _linear(of_metres.float(), bias.float())
        self.step_widths = [layer.out_features for layer in layers]

    @property
    def widths(self):
        """(attention dimensions, MHU context units) the forecast uses."""
        return self.key_of_r.out_features, self.context_in_of_r.out_features

    def narrow(self, run, attention_width, context_width):
        """Keep the `attention_width` attention dimensions and `context_width` MHU context units that count most
        (the module docstring says how) in the forecasts of `run()`, a call of the model on typical windows."""
        for name, width, now in zip(("attention_width", "context_width"), (attention_width, context_width),
                                    self.widths):
            if not 1 <= width <= now:
                raise ValueError(f"{name} must be 1 to {now}, the model's, got {width}")
        self.trace = {"attention": [], "context": []}
        with torch.no_grad():
            run()
        trace, self.trace = self.trace, None
        p = self.predictor
        features = torch.cat(trace["attention"])
        spread = (features - features.mean(1, keepdim=True)).pow(2).mean((0, 1)).sqrt()
        attention = _largest(p.context.score.weight[0].abs() * spread, attention_width)
        context = _largest(torch.cat(trace["context"]).pow(2).mean(0).sqrt() * p.mhu.context_out.weight.norm(dim=0),
                           context_width)
        with torch.no_grad():
            p.context.query = _linear(p.context.query.weight[attention])
            p.context.score = _linear(p.context.score.weight[:, attention])
            self.key_of_x = _linear(self.key_of_x.weight[attention], self.key_of_x.bias[attention])
            self.key_of_r = _linear(self.key_of_r.weight[attention])
            self.context_in_of_x = _linear(self.context_in_of_x.weight[context], self.context_in_of_x.bias[context])
            self.context_in_of_r = _linear(self.context_in_of_r.weight[context])
            p.mhu.context_out = _linear(p.mhu.context_out.weight[:, context])
        self._fold_step_input()

    def decode(self, history, steps, label=None, mask=None):
        """As MHUPredictor.decode: (starting pose (N, D), predicted poses (N, steps, D))."""
        p = self.predictor
        observed = p.observe(history, mask)
        rectified = torch.relu(p.embedding.first(observed))  # r_t
        keys = self.key_of_x(observed) + self.key_of_r(rectified)
        frames = p.frames(mask)
        start, x = p.start(history, observed, None)
        carried = x[..., :start.shape[-1]]  # the highway's state: the standardised velocity
        pose, velocity, predictions = start, None, []
        for step in range(steps):
            if step:  # a predicted pose
                query, skip, gate_in = self.step_in(torch.cat([velocity, pose], dim=-1)).split(self.step_widths, -1)
            else:  # the starting pose's x as it is (its seen flags may not all be 1)
                query, skip, gate_in = p.context.query(x), p.mhu.pose_skip(x), p.mhu.gate_in(x)
            alpha = p.context.weights(query, keys, frames).unsqueeze(1)  # (N, 1, T)
            context_in = (self.context_in_of_x((alpha @ observed).squeeze(1))
                          + self.context_in_of_r((alpha @ rectified).squeeze(1)))
            if self.trace is not None:
                self.trace["attention"].append(p.context.features(query, keys))
                self.trace["context"].append(torch.relu(context_in))
            carried, _ = p.mhu.highway(skip, gate_in, carried, context_in)
            pose, velocity = p.advance(carried, pose)
            predictions.append(pose)
        return start, torch.stack(predictions, dim=1)


def _largest(importance, count):
    """The indices of the `count` largest entries, in their original order."""
    return torch.argsort(importance, descending=True)[:count].sort().values


def lean(model, widths=None, windows=None):
    """The lean twin of a positions model (WorldPositionsModel or MocapOrCameraModel), in eval mode.

    With `widths` (attention dimensions, MHU context units), narrowed to them on `windows` (N, 30, 17, 3, NaN
    where unseen): a combined model's mocap part on those seen whole, its camera part on all of them."""
    if isinstance(model, MocapOrCameraModel):
        whole = None if windows is None else windows[~torch.isnan(windows).flatten(1).any(1)]
        return MocapOrCameraModel(lean(model.mocap, widths, whole), lean(model.camera, widths, windows)).eval()
    twin = WorldPositionsModel(FoldedPredictor(model.predictor)).eval()
    if widths:
        twin.predictor.narrow(lambda: twin(windows, POSITIONS_HORIZON), *widths)
    return twin

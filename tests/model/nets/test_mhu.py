"""The MHU model (model/nets/mhu.py): each equation on small hand-checkable inputs."""

import pytest
import torch

from skelcast.model.nets.mhu import (
    MHU,
    EncoderContext,
    MotionContext,
    MotionPredictor,
    SkeletonEmbedding,
    gram_loss,
    mse_loss,
)

torch.manual_seed(0)


def test_skeleton_embedding_is_the_papers_formula():
    emb = SkeletonEmbedding(pose_dim=4, embed_dim=3)
    x = torch.randn(5, 4)
    h1 = x @ emb.first.weight.T + emb.first.bias
    expected = torch.cat([h1, h1.clamp(min=0)], dim=-1) @ emb.second.weight.T + emb.second.bias
    torch.testing.assert_close(emb(x), expected)


def test_attention_weights_sum_to_one_and_pick_the_matching_frame():
    attention = MotionContext(pose_dim=2, embed_dim=3, attention_dim=4)
    embeddings = torch.randn(6, 30, 3)
    context, alpha = attention(torch.randn(6, 2), embeddings, attention.prepare(embeddings))
    assert alpha.shape == (6, 30) and (alpha >= 0).all()
    torch.testing.assert_close(alpha.sum(dim=1), torch.ones(6))
    torch.testing.assert_close(context, torch.einsum("nt,nte->ne", alpha, embeddings))
    # A score that is large for one frame puts (almost) all the weight there: context = that embedding.
    with torch.no_grad():
        attention.query.weight.zero_()
        attention.key.weight.copy_(torch.eye(4, 3))
        attention.key.bias.zero_()
        attention.score.weight.copy_(torch.tensor([[50.0, 0.0, 0.0, 0.0]]))
    embeddings = torch.zeros(1, 30, 3)
    embeddings[0, 17] = torch.tensor([1.0, 2.0, 3.0])
    context, alpha = attention(torch.zeros(1, 2), embeddings, attention.prepare(embeddings))
    assert alpha[0].argmax() == 17 and alpha[0, 17] > 0.99
    torch.testing.assert_close(context[0], embeddings[0, 17], atol=0.05, rtol=0)


def test_encoder_context_is_the_same_at_every_step():
    encoder = EncoderContext(embed_dim=5)
    embeddings = torch.randn(2, 30, 5)
    last = encoder.prepare(embeddings)
    torch.testing.assert_close(last, encoder.gru(embeddings)[0][:, -1])
    torch.testing.assert_close(encoder(torch.randn(2, 3), embeddings, last)[0], last)


def test_mhu_gate_in_unit_interval_and_highway_update():
    mhu = MHU(pose_dim=4, context_dim=3, hidden_dim=8)
    x, h = torch.randn(7, 4) * 10, torch.randn(7, 3)
    out, z = mhu(x, h)
    assert ((z >= 0) & (z <= 1)).all()
    v = mhu.context_out(torch.relu(mhu.context_in(h))) + mhu.pose_skip(x)
    torch.testing.assert_close(out, (1 - z) * v + z * x)
    with torch.no_grad():
        mhu.gate_out.bias.fill_(40.0)  # gate closed: the pose is carried over unchanged
    torch.testing.assert_close(mhu(x, h)[0], x)


def test_gram_loss_zero_for_identical_and_matches_direct_computation():
    pred, target, last = torch.randn(3, 5, 4), torch.randn(3, 5, 4), torch.randn(3, 4)
    assert gram_loss(target, target, last).item() == 0.0
    full_pred = torch.cat([last[:, None], pred], dim=1)
    full_true = torch.cat([last[:, None], target], dim=1)
    total = 0.0
    for n in range(3):
        for t in range(1, 6):
            a = torch.cat([full_pred[n, t], full_pred[n, t - 1]])
            b = torch.cat([full_true[n, t], full_true[n, t - 1]])
            total += ((torch.outer(a, a) - torch.outer(b, b)) ** 2).sum()
    torch.testing.assert_close(gram_loss(pred, target, last), total / 15 / 8 ** 2)  # 15 pairs, (2D)^2 entries


def test_gram_loss_ignores_a_global_sign_flip_only():
    target, last = torch.randn(2, 4, 3, generator=torch.Generator().manual_seed(0)), torch.zeros(2, 3)
    # With the last observed frame at 0 the Gram matrices cannot tell x from -x...
    assert gram_loss(-target, target, last).item() < 1e-9
    # ...but a change of one frame's magnitude is seen.
    assert gram_loss(target * torch.tensor([1.0, 1.5, 1.0, 1.0])[None, :, None], target, last).item() > 0.1


def test_mse_loss_is_the_mean_over_elements():
    target = torch.zeros(2, 3, 4)
    predicted = target.clone()
    predicted[0, 0, 0] = 2.0
    torch.testing.assert_close(mse_loss(predicted, target), torch.tensor(4.0 / 24))


def test_predictor_shapes_and_first_step_uses_the_last_observed_pose():
    for context in ("attention", "encoder"):
        model = MotionPredictor(pose_dim=6, embed_dim=8, hidden_dim=8, attention_dim=8, context=context)
        history = torch.randn(3, 30, 6)
        out = model(history, steps=25)
        assert out.shape == (3, 25, 6)
        embeddings = model.embedding(history)
        context_vector, _ = model.context(history[:, -1], embeddings, model.context.prepare(embeddings))
        torch.testing.assert_close(out[:, 0], model.mhu(history[:, -1], context_vector)[0])


def test_pose_attention_is_blind_to_frame_order_and_velocity_features_are_not():
    torch.manual_seed(0)
    history = torch.linspace(0, 1, 30).reshape(1, 30, 1).expand(1, 30, 6) * torch.arange(1.0, 7.0)
    shuffled = torch.cat([history[:, :29].flip(1), history[:, 29:]], dim=1)  # same frames, same last one
    blind = MotionPredictor(6, 16, 16, 16, features="pose")
    torch.testing.assert_close(blind(history, 3), blind(shuffled, 3))  # eq. 3-5 sum without order
    seeing = MotionPredictor(6, 16, 16, 16, features="pose_velocity")
    assert (seeing(history, 3) - seeing(shuffled, 3)).abs().max() > 1e-3
    with pytest.raises(ValueError, match="features must be one of"):
        MotionPredictor(6, 16, 16, 16, features="acceleration")


def test_the_label_changes_the_forecast_and_a_missing_or_wrong_label_is_named():
    torch.manual_seed(0)
    model = MotionPredictor(6, 16, 16, 16, features="pose_velocity", num_labels=15)
    history = torch.randn(2, 30, 6)
    walking, sitting = torch.eye(15)[[0, 0]], torch.eye(15)[[9, 9]]
    assert not torch.allclose(model(history, 5, walking), model(history, 5, sitting))
    torch.testing.assert_close(model(history, 5, walking), model(history, 5, walking.clone()))
    with pytest.raises(ValueError, match=r"needs an activity label of shape \(2, 15\), got None"):
        model(history, 5)
    with pytest.raises(ValueError, match=r"got \(2, 14\)"):
        model(history, 5, torch.zeros(2, 14))


def perturbed(model):
    """A model moved away from its near-identity start, so every term of eq. 3-8 shows in its output."""
    for p in model.parameters():
        p.data.add_(0.1 * torch.randn_like(p))
    return model.eval()


# Last predicted frames of fixed-seed models pin the decoding loop the exp-map and positions predictors share:
# a change to any step of Fig. 2's loop, to a skeleton x or to the order parameters are initialised in moves
# them.
@pytest.mark.parametrize("context,features,labels,expected", [
    ("attention", "pose_velocity", 3, [[-1.906180739402771, -1.2692118883132935, -0.17921718955039978,
                                        5.06862735748291],
                                       [-1.1669355630874634, -0.4926081895828247, -0.7644945383071899,
                                        0.24735474586486816]]),
    ("encoder", "pose", 0, [[-0.20265986025333405, 1.0018912553787231, -0.44027745723724365, 0.10464315861463547],
                            [-0.3793911635875702, -1.0713204145431519, 0.24647074937820435, -1.6469638347625732]]),
])
def test_a_fixed_seed_forecast_is_the_recorded_one(context, features, labels, expected):
    torch.manual_seed(0)
    model = perturbed(MotionPredictor(4, 8, 8, 8, context=context, features=features, num_labels=labels))
    history = torch.randn(2, 30, 4)
    with torch.no_grad():
        out = model(history, 3, torch.eye(3)[[0, 2]]) if labels else model(history, 3)
    torch.testing.assert_close(out[:, -1], torch.tensor(expected), rtol=1e-5, atol=1e-6)

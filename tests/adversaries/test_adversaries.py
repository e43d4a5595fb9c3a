"""The built-in adversaries compute what they document."""

from __future__ import annotations

import torch

from robustgame import make


def test_mlp_adversary_is_two_layers_on_the_flat_normalised_history() -> None:
    mean, std = torch.tensor([1.0, 2.0, -3.0]), torch.tensor([2.0, 0.5, 4.0])
    a = make("adversary", "mlp", history_len=5, in_channels=3, channel_mask=[2, 0], hidden_size=9,
             history_mean=mean, history_std=std)
    layers = list(a.net.layers)
    assert [type(m).__name__ for m in layers] == ["Linear", "ReLU", "Linear"]
    assert (layers[0].in_features, layers[2].out_features) == (15, 10)
    assert (layers[2].weight == 0).all() and (layers[2].bias == 0).all()
    torch.manual_seed(3)
    with torch.no_grad():
        for p in a.parameters():
            p.normal_()
    h = mean + std * torch.randn(4, 5, 3)
    z = (torch.relu(((h - mean) / std).reshape(4, 15) @ layers[0].weight.T + layers[0].bias)
         @ layers[2].weight.T + layers[2].bias).reshape(4, 5, 2)
    expected = h.clone()
    expected[..., 0] += z[..., 0] * std[0]  # channel_mask is kept sorted: column 0 -> channel 0
    expected[..., 2] += z[..., 1] * std[2]
    torch.testing.assert_close(a.attack(h), expected)


def test_bound_is_a_scaled_tanh_with_unit_slope() -> None:
    a = make("adversary", "mlp", history_len=3, in_channels=1, bound=0.5)
    free = make("adversary", "mlp", history_len=3, in_channels=1)
    free.load_state_dict({k: v for k, v in a.state_dict().items() if k != "bound"})
    with torch.no_grad():
        for p_a, p_f in zip(a.parameters(), free.parameters()):
            p_a.normal_()
            p_f.copy_(p_a)
    h = torch.randn(8, 3, 1)
    z = free.attack(h) - h
    torch.testing.assert_close(a.attack(h) - h, 0.5 * torch.tanh(z / 0.5))


def test_recurrent_adversary_sees_the_whole_window() -> None:
    """Bidirectional by default: changing the last step changes the perturbation at the first."""
    a = make("adversary", "recurrent", history_len=6, in_channels=2)
    with torch.no_grad():
        a.head.weight.normal_()
    h = torch.randn(1, 6, 2)
    h2 = h.clone()
    h2[0, -1] += 1.0
    d1, d2 = a.perturbation(h), a.perturbation(h2)
    assert not torch.allclose(d1[0, 0], d2[0, 0])
    one_way = make("adversary", "recurrent", history_len=6, in_channels=2, bidirectional=False, cell="lstm")
    with torch.no_grad():
        one_way.head.weight.normal_()
    torch.testing.assert_close(one_way.perturbation(h)[0, :5], one_way.perturbation(h2)[0, :5])  # causal


def test_a_contiguous_mask_places_delta_like_index_copy_bit_for_bit() -> None:
    """Channels 1, 2 of 4 (one slice) and 2, 0 (index_copy): both give history + δ on the
    attacked channels, the others an exact copy (a signed zero survives), with the same gradients."""
    for mask in ([1, 2], [2, 0], [0, 1, 2, 3]):
        a = make("adversary", "mlp", history_len=5, in_channels=4, channel_mask=mask, hidden_size=4)
        h = torch.randn(3, 5, 4, dtype=torch.float64, requires_grad=True)
        with torch.no_grad():
            h[0, 0] = -0.0
        d = torch.randn(3, 5, len(mask), dtype=torch.float64, requires_grad=True)
        got = a.place(h, d)
        idx = torch.tensor(sorted(mask))
        want = h.index_copy(-1, idx, h.index_select(-1, idx) + d)
        assert torch.equal(got.view(torch.int64), want.view(torch.int64))
        w = torch.randn_like(got)
        g_got = torch.autograd.grad((got * w).sum(), [h, d])
        g_want = torch.autograd.grad((want * w).sum(), [h, d])
        assert all(torch.equal(x, y) for x, y in zip(g_got, g_want))
        assert (a._span is not None) == (sorted(mask) == list(range(min(mask), min(mask) + len(mask))))

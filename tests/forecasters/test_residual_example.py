"""examples/07_residual_prior.py at the tiny size, and the code of docs/howto/residual.rst.

The example's numbers are recomputed independently: the prior by a hand-rolled
constant-velocity rollout, the residual forecast as prior + σ_F · inner network, and every
printed regret by a NumPy rollout of J^C.
"""

from __future__ import annotations

import runpy
from pathlib import Path

import numpy as np
import torch

from robustgame import keys

REPO = Path(__file__).resolve().parents[2]


def _rollout_cost(A, B, u, x0, future) -> np.ndarray:
    """J^C with Q = I, R = I per row: x_{t+1} = A x_t + B u_t, Σ |x_{t+1} − s_t|² + |u_t|²."""
    A, B = np.asarray(A, dtype=float), np.asarray(B, dtype=float)
    u, x0, future = (t.detach().double().numpy() for t in (u, x0, future))
    out = np.zeros(len(u))
    for i in range(len(u)):
        x = x0[i]
        for t in range(u.shape[1]):
            x = A @ x + B @ u[i, t]
            out[i] += np.sum((x - future[i, t]) ** 2) + np.sum(u[i, t] ** 2)
    return out


def test_example_07_starts_as_the_prior_and_its_numbers_check(monkeypatch, tmp_path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    monkeypatch.setenv("ROBUSTGAME_EXAMPLE_SIZE", "tiny")
    monkeypatch.setenv("ROBUSTGAME_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(plt, "show", lambda *a, **k: None)
    try:
        g = runpy.run_path(str(REPO / "examples" / "07_residual_prior.py"), run_name="__main__")
    finally:
        plt.close("all")
    info, ood = g["info"], g["ood"]
    assert g["starts_as_prior"]
    # the prior, rolled out by hand: p_k = p_last + k·dt·v_last, velocities hold
    names, last = info.channel_names, ood[keys.HISTORY][:, -1].double().numpy()
    k = np.arange(1, info.horizon + 1)[None, :]
    expected = np.stack([last[:, [names.index("ego_px")]] + k * info.dt * last[:, [names.index("ego_vx")]],
                         last[:, [names.index("ego_py")]] + k * info.dt * last[:, [names.index("ego_vy")]],
                         np.repeat(last[:, [names.index("ego_vx")]], info.horizon, 1),
                         np.repeat(last[:, [names.index("ego_vy")]], info.horizon, 1)], -1)
    np.testing.assert_allclose(g["forecasts"]["prior"]["ood"].double().numpy(), expected, rtol=1e-5, atol=1e-3)
    # the residual forecaster's forecast is the prior plus σ_F times its inner network's output
    model, std = g["models"]["prior + residual"], g["future_std"]
    with torch.no_grad():
        inner = model.inner.net(model.inner.history_norm.normalize(ood[keys.HISTORY]).flatten(1))
    torch.testing.assert_close(g["forecasts"]["prior + residual"]["ood"],
                               g["forecasts"]["prior"]["ood"] + inner.reshape(-1, info.horizon, 4) * std)
    # the relative one feeds its network the history in the ego's moving frame, built here by hand
    rel = g["models"]["relative residual"]
    h = ood[keys.HISTORY].double()
    last, back = h[:, -1], info.dt * torch.arange(-(info.history_len - 1), 1, dtype=torch.float64)
    frame = torch.empty_like(h)
    for c, name in enumerate(names):
        axis = name[-1]
        ego_p, ego_v = last[:, names.index(f"ego_p{axis}")], last[:, names.index(f"ego_v{axis}")]
        frame[..., c] = (ego_p[:, None] + back * ego_v[:, None]) if name[-2] == "p" else ego_v[:, None]
    with torch.no_grad():
        seen = ((h - frame) / rel.inner.history_norm.std.double()).float()
        inner = rel.inner.net(seen.flatten(1)).reshape(-1, info.horizon, 4)
    torch.testing.assert_close(g["forecasts"]["relative residual"]["ood"],
                               g["forecasts"]["prior"]["ood"] + inner * std, rtol=1e-4, atol=1e-3)
    assert torch.allclose(g["shift"][..., 2], torch.tensor(5.0), atol=1e-3)  # every car 5 m/s faster
    # training lowered every loss, and the printed regrets are J^C differences (NumPy rollout)
    for name, losses in g["losses"].items():
        assert np.mean(losses[-5:]) < np.mean(losses[:5]), name
    A, B = g["A"], g["B"]
    for name, by_split in g["regret"].items():
        for split, d in g["splits"].items():
            _, u_hat = g["controller"].solve(d[keys.X0], g["forecasts"][name][split])
            _, u_true = g["controller"].solve(d[keys.X0], d[keys.FUTURE])
            ref = _rollout_cost(A, B, u_hat, d[keys.X0], d[keys.FUTURE]) - \
                _rollout_cost(A, B, u_true, d[keys.X0], d[keys.FUTURE])
            np.testing.assert_allclose(by_split[split].double().numpy(), ref, rtol=1e-4, atol=1e-3)
            assert (ref > -1e-3).all(), (name, split)  # planning on the truth is never worse

"""Contract checks of the components that read a history: forecasters, adversaries, priors."""

from __future__ import annotations

from typing import Any, Callable

import torch
from tensordict import TensorDict

from robustgame import keys
from robustgame.errors import InvalidInputError, ShapeError
from robustgame.registry import spec
from robustgame.testing._common import Check, generator, guarded, randomise, same_init

__all__ = ["check_forecaster", "check_adversary", "check_prior"]


def _randn(*shape: int, seed: int = 0, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    return torch.randn(*shape, generator=generator(seed), dtype=torch.float64).to(dtype)


@guarded
def check_forecaster(forecaster: str | Callable[..., Any], *, history_len: int = 7, in_channels: int = 3,
                     horizon: int = 4, out_channels: int = 2, device: str | torch.device = "cpu",
                     **kwargs: Any) -> None:
    """Check a forecaster against the contract every forecaster keeps.

    Default keys ``history -> forecast`` and renamed keys; ``[N, H, p] -> [N, F, q]`` finite;
    the keyword call equals :meth:`predict`; deterministic; rows independent; float64 and
    ``device``; a wrong shape is a ``ShapeError``, NaN or a dtype mismatch an
    ``InvalidInputError``, a missing key a ``KeyError``; the gradient reaches the history and
    every parameter; normalisation statistics travel with ``state_dict``.

    Args:
        forecaster: a registered name or a class taking the forecaster arguments.
        history_len, in_channels, horizon, out_channels: the sizes to check at (p ≠ q by default,
            so that mixed-up sizes show).
        device: where to run the device check.
        **kwargs: further construction arguments (e.g. ``hidden_size=8``).

    Raises:
        AssertionError: naming the forecaster and what failed.
    """
    H, P, F, Q = history_len, in_channels, horizon, out_channels
    c = Check("forecaster", forecaster, dict(history_len=H, in_channels=P, horizon=F, out_channels=Q, **kwargs))
    h = _randn(5, H, P)

    f = c.section("keys and shapes").build()
    c.require(list(f.in_keys) == [keys.HISTORY] and list(f.out_keys) == [keys.FORECAST],
              f"default keys must be in_keys=['history'], out_keys=['forecast'], got {f.in_keys}, {f.out_keys}")
    out = f(TensorDict({keys.HISTORY: h.clone()}, batch_size=[5])).get(keys.FORECAST)
    c.require(tuple(out.shape) == (5, F, Q), f"forecast must be [N, F, q] = [5, {F}, {Q}], got {list(out.shape)}")
    c.require(torch.isfinite(out).all(), "forecast has NaN or inf on a finite history")
    c.close(f(history=h), f.predict(h), "the keyword call f(history=h) must return f.predict(h)")
    renamed = c.build(in_keys=[keys.HISTORY_ADV], out_keys=[("pred", "x")])
    td = renamed(TensorDict({keys.HISTORY_ADV: h[:2]}, batch_size=[2]))
    c.require(("pred", "x") in td.keys(include_nested=True) and td.get(("pred", "x")).shape == (2, F, Q),
              "in_keys/out_keys must rename what is read and written")

    c.section("determinism and rows")
    c.require(torch.equal(f.predict(h), f.predict(h)), "two calls on the same history differ")
    c.require(same_init(c), "two builds after the same torch.manual_seed differ (a resumed run must rebuild the "
              "same module before loading its parameters)")
    td = TensorDict({keys.HISTORY: h.clone()}, batch_size=[5])
    f(td)
    c.require(torch.equal(td.get(keys.HISTORY), h), "the forward pass changed the history in place")
    f64 = c.build().double()
    h64 = h.double()
    full = f64.predict(h64)
    c.require(full.dtype == torch.float64, f"a float64 forecaster must return float64, got {full.dtype}")
    c.close(f64.predict(h64[2:3]), full[2:3], "a row's forecast must not depend on the other rows")

    c.section("bad input")
    with c.raises(ShapeError, "a history with the wrong H", match=rf"\[N, {H}, {P}\]"):
        f.predict(_randn(2, H + 1, P))
    with c.raises(ShapeError, "a 2-D history [H, p]"):
        f.predict(_randn(H, P))
    bad = h[:2].clone()
    bad[1, 2, 0] = float("nan")
    with c.raises(InvalidInputError, "a history with NaN", match="NaN"):
        f.predict(bad)
    with c.raises(InvalidInputError, "a float32 history into a float64 forecaster", match="float32"):
        f64.predict(h)
    with c.raises(KeyError, "a TensorDict without the history key", match="history"):
        f(TensorDict(other=h[:2], batch_size=[2]))

    c.section("gradients")
    g = c.build()
    hg = h[:4].clone().requires_grad_(True)
    g.predict(hg).pow(2).sum().backward()
    c.require(hg.grad is not None and hg.grad.abs().sum() > 0,
              "the forecast must depend differentiably on the history (the adversary needs d forecast / d history)")
    params = list(g.named_parameters())
    missing = [n for n, p in params if p.grad is None or not torch.isfinite(p.grad).all()]
    c.require(not missing, f"parameters without a finite gradient: {missing}")
    c.require(not params or sum(float(p.grad.abs().sum()) for _, p in params) > 0, "every parameter's gradient is 0")

    c.section("state_dict")
    hm, hs = torch.linspace(-1.0, 2.0, P), torch.linspace(0.5, 3.0, P)
    fm, fs = torch.linspace(5.0, -5.0, Q), torch.linspace(0.2, 4.0, Q)
    normed = c.build(history_mean=hm, history_std=hs, future_mean=fm, future_std=fs)
    randomise(normed, scale=0.3)
    hn = hm + hs * h
    fresh = c.build()
    try:
        fresh.load_state_dict(normed.state_dict())
    except Exception as exc:
        c.fail(f"a state_dict does not load into a fresh forecaster of the same arguments: {exc}")
    c.close(fresh.predict(hn), normed.predict(hn), "a fresh forecaster loaded with the state_dict must forecast "
            "the same (the normalisation statistics must be buffers)")

    if torch.device(device).type != "cpu":
        c.section(f"device {device}")
        d = c.build().to(device)
        out = d.predict(h.to(device))
        c.require(out.device.type == torch.device(device).type, f"forecast on {out.device}, expected {device}")


@guarded
def check_adversary(adversary: str | Callable[..., Any], *, history_len: int = 6, in_channels: int = 4,
                    device: str | torch.device = "cpu", **kwargs: Any) -> None:
    """Check an adversary against the contract every adversary keeps.

    Default keys ``history -> history_adv``; same shape; a near-zero perturbation at
    initialisation; channels outside ``channel_mask`` unchanged bit for bit, with no gradient
    from them; ``bound`` holds in normalised units; bad masks and bounds are an
    ``InvalidInputError``, a wrong shape a ``ShapeError``; the gradient reaches the parameters;
    deterministic; float64. A per-sample adversary (``per_sample = True``, solved inside the
    game cost) gets the construction and mask checks only.

    Raises:
        AssertionError: naming the adversary and what failed.
    """
    H, P = history_len, in_channels
    factory = spec("adversary", adversary).factory if isinstance(adversary, str) else adversary
    if getattr(factory, "per_sample", False) and "bound" not in kwargs:
        kwargs["bound"] = 0.3  # a per-sample adversary searches a box, so it needs one
    c = Check("adversary", adversary, dict(history_len=H, in_channels=P, **kwargs))

    c.section("bad construction")
    with c.raises(InvalidInputError, f"channel_mask with a channel outside [0, {P})", match="outside"):
        c.build_raw(channel_mask=[0, P])
    with c.raises(InvalidInputError, "channel_mask with a repeated channel", match="repeated"):
        c.build_raw(channel_mask=[0, 0])
    with c.raises(InvalidInputError, "a negative bound"):
        c.build_raw(bound=-1.0)

    a = c.section("keys and shapes").build()
    c.require(list(a.in_keys) == [keys.HISTORY] and list(a.out_keys) == [keys.HISTORY_ADV],
              f"default keys must be in_keys=['history'], out_keys=['history_adv'], got {a.in_keys}, {a.out_keys}")
    h = _randn(5, H, P)
    if P > 2:  # channel 1 is left out of the masks below
        h[0, 0, 1] = -0.0  # a signed zero: a masked channel must keep its sign bit too
        h[1, min(2, H - 1), 1] = 1e-30
    if getattr(a, "per_sample", False):
        _check_per_sample(c, h)
        return
    out = a(TensorDict({keys.HISTORY: h.clone()}, batch_size=[5])).get(keys.HISTORY_ADV)
    c.require(out.shape == h.shape, f"history_adv must have the history's shape {list(h.shape)}, got "
              f"{list(out.shape)}")
    c.require((out - h).abs().max() <= 1e-3 * h.abs().max(),
              "at initialisation the perturbation must be near zero (the game starts from the clean forecaster)")

    c.section("channel mask")
    mask = sorted({0, P - 1})
    m = c.build(channel_mask=mask)
    randomise(m)
    out = m.attack(h)
    for ch in range(1, P - 1):
        c.require(torch.equal(out[..., ch].view(torch.int32), h[..., ch].view(torch.int32)),
                  f"channel {ch} is outside channel_mask={mask} but changed")
    c.require(not torch.equal(out[..., mask], h[..., mask]), "with large weights the attacked channels must move")
    trainable = [p for p in m.parameters() if p.requires_grad]
    if P > 2 and trainable:
        grads = torch.autograd.grad(out[..., 1:P - 1].sum(), trainable, allow_unused=True, materialize_grads=True)
        c.require(all((g == 0).all() for g in grads), "a gradient flows from unattacked channels to the parameters")
    c.close(m(history=h), m.attack(h), "the keyword call a(history=h) must return a.attack(h)")
    c.require(torch.equal(m.attack(h), m.attack(h)), "two calls on the same history differ")
    hc = h.clone()
    m.attack(hc)
    c.require(torch.equal(hc, h), "attack changed the history in place")
    c.require(same_init(c), "two builds after the same torch.manual_seed differ (a resumed run must rebuild the "
              "same module before loading its parameters)")

    c.section("bound")
    std = torch.linspace(0.1, 10.0, P)
    mean = torch.linspace(-1.0, 5.0, P)
    b = c.build(bound=0.25, history_mean=mean, history_std=std)
    randomise(b, scale=10.0)
    hb = mean + std * _randn(64, H, P, seed=1)
    per_channel = (b.attack(hb) - hb).abs().amax(dim=(0, 1))
    c.require((per_channel <= 0.25 * std * (1 + 1e-5)).all(),
              f"|δ| must stay within bound·history_std = {(0.25 * std).tolist()}, got {per_channel.tolist()}")

    c.section("bad input and gradients")
    with c.raises(ShapeError, "a history with the wrong p", match=rf"\[N, {H}, {P}\]"):
        a.attack(_randn(2, H, P + 1))
    target = _randn(3, H, P, seed=2)
    params = list(a.parameters())
    loss = (a.attack(h[:3]) - target).pow(2).sum()
    if params:
        grads = torch.autograd.grad(loss, params, allow_unused=True, materialize_grads=True)
        c.require(sum(float(g.abs().sum()) for g in grads) > 0,
                  "the gradient must reach the parameters at initialisation, or the adversary cannot learn")
    a64 = c.build().double()
    c.require(a64.attack(h.double()).dtype == torch.float64, "a float64 adversary must return float64")

    if torch.device(device).type != "cpu":
        c.section(f"device {device}")
        d = c.build().to(device)
        c.require(d.attack(h.to(device)).device.type == torch.device(device).type, f"output not on {device}")


def _check_per_sample(c: Check, h: torch.Tensor) -> None:
    """A per-sample adversary: ``maximize(cost_fn, td)`` stays in the box and the mask, spares the
    rows ``adv_mask`` leaves out, and does not lower a cost it can raise."""
    P = h.shape[-1]
    c.section("per-sample maximisation")
    std = torch.linspace(0.5, 2.0, P)
    a = c.build(channel_mask=sorted({0, P - 1}), bound=0.25, history_std=std)
    target = _randn(*h.shape, seed=3)

    def cost_fn(history_adv: torch.Tensor) -> torch.Tensor:  # convex: the maximum is on the box's boundary
        return (history_adv - target).pow(2).sum((1, 2))

    rows = torch.tensor([True, True, False, True, True])
    adv = a.maximize(cost_fn, TensorDict({keys.HISTORY: h, keys.ADV_MASK: rows}, batch_size=[5]))
    c.require(adv.shape == h.shape, f"maximize must return [N, H, p] = {list(h.shape)}, got {list(adv.shape)}")
    for ch in range(1, P - 1):
        c.require(torch.equal(adv[..., ch].view(torch.int32), h[..., ch].view(torch.int32)),
                  f"channel {ch} is outside channel_mask but changed")
    c.require(torch.equal(adv[2], h[2]), "a row with adv_mask False must be left exactly as it is")
    delta = (adv - h).abs().amax(dim=(0, 1))
    c.require((delta <= 0.25 * std * (1 + 1e-5)).all(), f"|δ| must stay within bound·history_std, got {delta}")
    gain = cost_fn(adv) - cost_fn(h)
    c.require((gain[rows] > 0).all(), f"maximize must raise a convex cost on every attacked row, got {gain}")


@guarded
def check_prior(prior: str | Callable[..., Any], *, history_len: int = 7, in_channels: int = 3, horizon: int = 4,
                out_channels: int = 3, dataset_info: Any = None, **kwargs: Any) -> None:
    """Check a prior: ``[N, H, p] -> [N, F, q]`` finite, deterministic, rows independent, float64,
    differentiable in the history, no trainable parameters, and a ``ShapeError`` on a wrong shape.
    A prior that defines a frame (``_frame``, for relative inputs) has it checked too:
    ``[N, H, p]``, finite, rows independent, differentiable.

    Raises:
        AssertionError: naming the prior and what failed.
    """
    H, P, F, Q = history_len, in_channels, horizon, out_channels
    c = Check("prior", prior, dict(history_len=H, in_channels=P, horizon=F, out_channels=Q,
                                   dataset_info=dataset_info, **kwargs))
    pr = c.section("shapes").build()
    c.require(isinstance(pr, torch.nn.Module), f"a prior must be a torch.nn.Module, got {type(pr).__name__}")
    c.require(not [n for n, p in pr.named_parameters() if p.requires_grad],
              "a prior must have no trainable parameters (the forecaster's residual is what learns)")
    h = _randn(5, H, P)
    out = pr(h)
    c.require(tuple(out.shape) == (5, F, Q), f"prior must be [N, F, q] = [5, {F}, {Q}], got {list(out.shape)}")
    c.require(torch.isfinite(out).all(), "prior has NaN or inf on a finite history")
    c.require(torch.equal(pr(h), out), "two calls on the same history differ")

    c.section("float64 and rows")
    p64 = c.build().double()
    full = p64(h.double())
    c.require(full.dtype == torch.float64, f"a float64 history must give a float64 prior, got {full.dtype}")
    c.close(p64(h.double()[2:3]), full[2:3], "a row's prior must not depend on the other rows")
    c.close(full.float(), out, "the float32 and float64 priors must agree", rtol=1e-4, atol=1e-4)

    c.section("gradient and bad input")
    hg = h.clone().requires_grad_(True)
    out = pr(hg)
    c.require(out.requires_grad, "the prior must be differentiable in the history (its output has no grad_fn)")
    out.sum().backward()
    c.require(hg.grad is not None and torch.isfinite(hg.grad).all() and hg.grad.abs().sum() > 0,
              "the prior must be differentiable in the history (gradients flow through it)")
    with c.raises(ShapeError, "a history with the wrong H"):
        pr(_randn(2, H + 1, P))
    with c.raises(ShapeError, "a 2-D history"):
        pr(_randn(H, P))

    from robustgame.priors.base import PriorBase

    if type(pr)._frame is not PriorBase._frame:  # it defines a frame: the residual's relative inputs
        c.section("frame")
        hg = h.clone().requires_grad_(True)
        fr = pr.frame(hg)
        c.require(tuple(fr.shape) == (5, H, P), f"frame must be [N, H, p] = [5, {H}, {P}], got {list(fr.shape)}")
        c.require(torch.isfinite(fr).all(), "frame has NaN or inf on a finite history")
        c.close(pr.frame(h[2:3]), fr[2:3].detach(), "a row's frame must not depend on the other rows")
        fr.sum().backward()
        c.require(hg.grad is not None and torch.isfinite(hg.grad).all(),
                  "the frame must be differentiable in the history (the adversary's gradient flows through it)")

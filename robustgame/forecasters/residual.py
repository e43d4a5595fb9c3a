"""A forecaster that predicts the residual on a physical prior: ``forecast = prior(h) + σ_F · net(h)``."""

from __future__ import annotations

import inspect
from typing import Any, Mapping

import torch
from torch import Tensor, nn

from robustgame.errors import ConfigError
from robustgame.forecasters.base import ForecasterBase, Stats
from robustgame.registry import make, register, spec

__all__ = ["ResidualForecaster", "INPUTS"]

#: What the inner forecaster of a ``residual`` forecaster may see (its ``inputs`` argument).
INPUTS: tuple[str, ...] = ("absolute", "relative")


def _declares(kind: str, name: str, arg: str) -> bool:
    """Whether the factory of ``(kind, name)`` names ``arg`` in its signature (``**kwargs`` does not count)."""
    try:
        return arg in inspect.signature(spec(kind, name).factory).parameters
    except (TypeError, ValueError):
        return False


@register("forecaster", "residual")
class ResidualForecaster(ForecasterBase):
    """``forecast = prior(history) + future_std · inner(history)`` ``[N, F, q]``.

    The inner forecaster (any registered one) is built with the history statistics and no
    future statistics, so its output is the residual in units of the future's std; its last
    linear layer starts at zero, so at initialisation the forecaster *is* the prior. The
    prior is a registered ``"prior"`` (see :mod:`robustgame.priors`).

    Args:
        inner: name of the inner forecaster (default ``"mlp"``).
        prior: name of the prior (default ``"persistence"``).
        prior_args: extra keyword arguments of the prior (e.g. ``{"window": 5}``).
        dataset_info: the dataset's ``DatasetInfo`` (or a mapping of ``dt``, ``channel_names``,
            ``future_channel_names``, ``ego_channels``); the prior reads it. The runner passes it.
        inputs: what the inner forecaster sees: ``"absolute"`` (default), the history itself, or
            ``"relative"``, the history in the prior's frame, ``history − prior.frame(history)``
            (for ``constant_velocity``, the frame moving with the ego: a speed every car shares
            does not reach the network, so a faster road is not an extrapolation for it). The
            inner forecaster then normalises by the history's std alone (no mean: the frame
            removed the level).
        **inner_args: the inner forecaster's own arguments (``hidden_size``, ...).
        (others: see :class:`ForecasterBase`)

    Raises:
        PriorMismatchError: the prior does not fit the data (e.g. no velocity channels).
        ConfigError: the inner forecaster's last linear layer is not its output (it cannot be
            started at zero), or an argument of the inner forecaster is unknown.
    """

    def __init__(
        self, history_len: int, in_channels: int, horizon: int, out_channels: int, inner: str = "mlp",
        prior: str = "persistence", prior_args: Mapping[str, Any] | None = None, dataset_info: Any = None,
        inputs: str = "absolute", *,
        history_mean: Stats = None, history_std: Stats = None, future_mean: Stats = None,
        future_std: Stats = None, in_keys=None, out_keys=None, **inner_args: Any,
    ) -> None:
        super().__init__(history_len, in_channels, horizon, out_channels, history_mean=history_mean,
                         history_std=history_std, future_mean=future_mean, future_std=future_std,
                         in_keys=in_keys, out_keys=out_keys)
        if prior_args is not None and not isinstance(prior_args, Mapping):
            raise ConfigError(f"prior_args must be a mapping of the prior's arguments, got {prior_args!r}")
        if inputs not in INPUTS:
            raise ConfigError(f"residual forecaster: inputs must be one of {list(INPUTS)}, got {inputs!r}")
        sizes = dict(history_len=history_len, in_channels=in_channels, horizon=horizon, out_channels=out_channels)
        self.prior_name, self.inner_name, self.inputs = prior, inner, inputs
        self.prior = make("prior", prior, **sizes, dataset_info=dataset_info, **dict(prior_args or {}))
        if inputs == "relative":  # fail at construction, not at the first forecast
            self.prior.frame(torch.zeros(1, history_len, in_channels))
        extra = {"dataset_info": dataset_info} if _declares("forecaster", inner, "dataset_info") else {}
        inner_mean = history_mean if inputs == "absolute" else None
        try:
            self.inner = make("forecaster", inner, **sizes, history_mean=inner_mean, history_std=history_std,
                              **extra, **inner_args)
        except ConfigError as exc:
            raise ConfigError(f"residual forecaster, inner forecaster {inner!r}: {exc}") from exc
        self._zero_output()

    def _zero_output(self) -> None:
        """Zero the inner forecaster's last ``nn.Linear`` and check that its output is then zero."""
        linears = [m for m in self.inner.modules() if isinstance(m, nn.Linear)]
        if linears:
            with torch.no_grad():
                nn.init.zeros_(linears[-1].weight)
                if linears[-1].bias is not None:
                    nn.init.zeros_(linears[-1].bias)
        # a local generator: the probe must not move the global seed the runner set for initialisation
        probe = torch.randn(2, self.history_len, self.in_channels, generator=torch.Generator().manual_seed(0))
        with torch.no_grad():
            out = self.inner.predict(self.history_norm.denormalize(probe))
        if not linears or out.abs().max() != 0:
            raise ConfigError(f"residual forecaster: inner forecaster {self.inner_name!r} does not output zero "
                              f"after its last nn.Linear is zeroed, so it cannot start as the prior; make its "
                              f"output layer the last nn.Linear it registers")

    def predict(self, history: Tensor) -> Tensor:
        """``history [N, H, p]`` -> ``prior + future_std · residual`` ``[N, F, q]`` (physical units)."""
        self._check_history(history)
        seen = history if self.inputs == "absolute" else history - self.prior.frame(history)
        return self.prior(history) + self.future_norm.scale(self.inner.predict(seen))

    def _forecast(self, history: Tensor) -> Tensor:  # pragma: no cover - predict is overridden
        raise NotImplementedError("ResidualForecaster overrides predict")

    def extra_repr(self) -> str:
        return f"{super().extra_repr()}, inner={self.inner_name!r}, prior={self.prior_name!r}, inputs={self.inputs!r}"

"""Key-free tensor networks (plain ``nn.Module``s) that the registered components wrap."""

from robustgame.nn.mlp import MLP
from robustgame.nn.recurrent import RecurrentEncoder
from robustgame.nn.transformer import SinusoidalPositions, TransformerEncoderNet

__all__ = ["MLP", "RecurrentEncoder", "SinusoidalPositions", "TransformerEncoderNet"]
from robustgame.nn.normalize import ChannelNormalizer  # noqa: E402

__all__ += ["ChannelNormalizer"]

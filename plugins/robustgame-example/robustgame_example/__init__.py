"""robustgame-example: a plugin that adds a forecaster, a robust training scheme and an
evaluation condition to robustgame, each in one file, without a line of robustgame changed.

Installed, it is found through the entry point in its ``pyproject.toml``; importing this
package registers:

* ``gru`` (forecaster, :mod:`.gru`): a GRU over the history;
* ``trades`` (scheme, :mod:`.trades`): a TRADES-style objective, the clean cost plus β times the
  gap between the attacked and the clean cost, with its own options (the ``trades`` section),
  diagnostics and resume;
* ``sensor_dropout`` (condition, :mod:`.dropout`): the test histories with a random share of
  steps lost and the last value held, as a sensor that drops frames does; its severity is the
  ``sensor_dropout.rate`` option.

``configs/trades_dropout.yaml`` runs both through ``robustgame run`` and ``robustgame sweep``.
"""

from robustgame_example.dropout import SensorDropout, hold_last
from robustgame_example.gru import GRUForecaster
from robustgame_example.trades import Trades, TradesConfig

__all__ = ["GRUForecaster", "Trades", "TradesConfig", "SensorDropout", "hold_last"]

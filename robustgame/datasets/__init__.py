"""Datasets: registered generators and loaders that return TensorDicts with ``batch_size=[N]``.

Every public module here is imported when the registry is first queried, so a new file with
an ``@register("dataset", ...)`` class is all it takes to add one (see
:class:`~robustgame.datasets.base.ForecastDataset` for the subclassing hooks).

=================  ==============================================  =============================
name               what                                            splits
=================  ==============================================  =============================
``arima``          ARMA(1,1)+constant series, design §4 (H=F=25)     train test ood extra real
``lane_change``    two-car lane swaps from highway-env (H=F=20)    train test ood extra
``highd``          lane-change pairs from highD-format CSV files   train test ood extra
=================  ==============================================  =============================

``make("dataset", NAME, seed=0, dtype="float32", cache_dir=None, ...)`` returns an object with
``split(name)`` (a TensorDict ``history [N,H,p]``, ``future [N,F,q]``, ``x0 [N,n]``),
``split_names``, ``info`` (:class:`DatasetInfo`) and ``normalizer`` (:class:`Normalizer`, fit
on ``"train"``). :func:`data_added` and :func:`random_noise` build the Data Added and Random
training sets. Real univariate series from the statsmodels wheel are in
:mod:`robustgame.datasets.statsmodels_series` (and ARIMA's ``"real"`` split).
"""

from robustgame.datasets.base import DatasetInfo, ForecastDataset, Normalizer
from robustgame.datasets.augment import data_added, random_noise

__all__ = ["DatasetInfo", "ForecastDataset", "Normalizer", "data_added", "random_noise"]

"""Measuring forecasts: the pinned protocols of the literature and the reports on them.

The protocols (``protocols``: window draws, metrics, citations) and scoring a predictor
over them (``scoring``) import only ``forecaster.data``; the commands on top
(``evaluate``, ``control_eval``, ``ablation``) and control metrics may also import
``forecaster.model`` and ``forecaster.control``.
"""

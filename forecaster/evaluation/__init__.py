"""Measuring forecasts: the pinned protocols of the literature and the reports on them.

The protocols (``protocols``: window draws, metrics, citations), scoring a predictor
over them (``scoring``) and the seeded input perturbation (``perturbation``) import only
``forecaster.data``; the commands on top (``evaluate``, ``control_eval``, ``ablation``)
and control metrics may also import ``forecaster.model`` and ``forecaster.control``, and
``evaluate`` the service's stream buffer (``forecaster.serving.stream_buffer``), to fill
dropped frames and filter input as the service does.
"""

"""Benchmarks: model-only latency, end-to-end latency, the transport floor, the soak.

``forecaster bench`` (``command``), ``forecaster soak`` (``soak``) and the pose
estimator's measurements (``estimator``, ``docs/estimator.md``). May import
anything below it; nothing imports it.
"""

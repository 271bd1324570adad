"""Benchmarks: model-only latency, end-to-end latency, the transport floor, the soak.

``forecaster bench`` (``command``) and ``forecaster soak`` (``soak``). May import
anything below it; nothing imports it.
"""

"""Controlling forecasts: the paper's action transfer and fine-grained chain control.

Forecasting a window under a control (``forecast``), a stream's control state
(``stream_controls``) and parsing control requests from the wire (``requests``).

May import: ``forecaster.data``, ``forecaster.model`` and ``forecaster.net.wire`` (the
message format that requests arrive in).
"""

"""The streaming service: frames in, rolling forecasts out, control applied per stream.

The service (``service``), the per-stream resampling ring buffer (``stream_buffer``) and
its 1€ input filter (``input_filter``), the adapter from a model runtime to a stream
predictor (``stream_predictor``), the service's settings (``settings``) and stream
sharding across processes (``sharding``).

May import: data, model, control and net. Sockets and the poll loop live in
``pipelines.serve``; the server-side socket roles in ``forecaster.net.server_sockets``.
"""

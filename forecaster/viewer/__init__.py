"""The live viewer behind ``forecaster view``: a local web page showing the service's streams.

``state`` keeps the latest frame and prediction of each stream with its rate and latency
statistics (latest only: memory is bounded whatever the rates); ``feed`` fills it from a
``PredictionSubscriber`` in a thread of its own; ``server`` is the aiohttp web server that
serves the page from ``static/`` (no CDN, no build step) and pushes each browser tab the
latest state over a WebSocket, at most at display rate; ``command`` is ``main(argv)``.

May import: net (client, wire, endpoints, security), data (skeleton layouts, chains and
actions), control.requests (the validation ``forecaster control`` requests get),
serving.settings (the service's defaults: horizon, default transition) and aiohttp.
Nothing else in the project imports this package.
"""

"""Messages and sockets: the wire format, client and server socket roles, security.

The wire format (``wire``, documented in docs/protocol.md), the client library
(``client``), the service's bound sockets (``server_sockets``), endpoint flags shared by
every process (``endpoints``), CurveZMQ keys and policy (``keys``, ``security``),
predictive busy-polling for receivers (``spin``) and child processes (``processes``).

May import: ``forecaster.errors`` and ``forecaster.resources`` only, so both the service
and any client build on it without pulling in a model.
"""

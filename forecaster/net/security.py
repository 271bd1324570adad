"""Who may reach the service: the loopback-by-default bind policy and CurveZMQ.

The service binds loopback addresses (``tcp://127.0.0.1``, ``tcp://[::1]``,
``tcp://localhost``) and local transports (``ipc://``, ``inproc://``) freely. Binding
anything else (another interface, ``*``, ``0.0.0.0``) needs either CurveZMQ
(``serve --curve-dir DIR``: encrypted, and only clients whose public key is in the
authorized folder get through) or ``--insecure``, which binds in plaintext with a warning.

With CurveZMQ every service socket is a CURVE server and a ZAP handler
(:class:`Authenticator`, a ``zmq.auth.thread.ThreadAuthenticator``) on the same context
checks each connecting client's key against the authorized folder. A client without an
allowed key never completes the handshake: it receives nothing and nothing it sends is
read. Keys are made by ``forecaster keys`` (``forecaster/net/keys.py``).
"""

from __future__ import annotations

import ipaddress
import logging
from collections.abc import Sequence

import zmq
import zmq.auth
from zmq.auth.thread import ThreadAuthenticator

from forecaster.errors import ForecasterError
from forecaster.net.endpoints import check_endpoint
from forecaster.net.keys import ClientKeys, ServerKeys

LOCAL_TRANSPORTS = ("ipc://", "inproc://")
NETWORK_TRANSPORTS = ("tcp://", "ws://", "wss://")
ZAP_DOMAIN = "*"  # the authorized keys apply to every ZAP domain


def is_loopback(endpoint: str) -> bool:
    """Whether a bind endpoint is reachable from this host only.

    ``ipc://`` and ``inproc://`` are; ``tcp://`` (and ``ws://``) are when the host is
    ``localhost`` or a loopback IP address. Interface names and wildcards are not.
    """
    if endpoint.startswith(LOCAL_TRANSPORTS):
        return True
    transport = next((t for t in NETWORK_TRANSPORTS if endpoint.startswith(t)), None)
    if transport is None:
        return False  # pgm, udp, vmci, ...: never assumed local
    address = endpoint[len(transport) :].split("/", 1)[0]
    host = address.rpartition(":")[0] if ":" in address else address
    host = host.strip("[]")
    if host.lower() == "localhost":
        return True
    try:
        ip = ipaddress.ip_address(host)
    except ValueError:
        return False
    mapped = getattr(ip, "ipv4_mapped", None)
    return bool(ip.is_loopback or (mapped is not None and mapped.is_loopback))


def check_bind(endpoints: Sequence[str], curve: bool, insecure: bool) -> str | None:
    """Apply the bind policy before anything is bound.

    Args:
        endpoints: the endpoints the service will bind.
        curve: whether CurveZMQ is on.
        insecure: whether ``--insecure`` was given.

    Returns:
        A warning to print (plaintext on a non-loopback address), or None.

    Raises:
        ForecasterError: an endpoint that is not ``tcp://HOST:PORT``, ``ipc://PATH`` or
            ``inproc://NAME`` (checked first: a malformed endpoint is not a policy
            question), or a non-loopback one with neither CurveZMQ nor ``--insecure``.
    """
    for endpoint in endpoints:
        check_endpoint(endpoint)
    exposed = [end for end in endpoints if not is_loopback(end)]
    if not exposed or curve:
        return None
    if not insecure:
        raise ForecasterError(
            f"refusing to bind {', '.join(exposed)}: not a loopback address. Use CurveZMQ "
            "(--curve-dir DIR, keys from 'forecaster keys --out DIR') or, on a trusted "
            "network only, --insecure"
        )
    return (
        f"WARNING: --insecure: {', '.join(exposed)} is reachable from other hosts without "
        "authentication or encryption; anyone who can connect can send frames and commands"
    )


def secure_server(socket: zmq.Socket, keys: ServerKeys) -> None:
    """Make ``socket`` a CURVE server; call before it binds."""
    socket.setsockopt(zmq.CURVE_SECRETKEY, keys.secret)
    socket.setsockopt(zmq.CURVE_PUBLICKEY, keys.public)
    socket.setsockopt(zmq.CURVE_SERVER, 1)


def secure_client(socket: zmq.Socket, keys: ClientKeys) -> None:
    """Make ``socket`` a CURVE client of the service; call before it connects."""
    socket.setsockopt(zmq.CURVE_SECRETKEY, keys.secret)
    socket.setsockopt(zmq.CURVE_PUBLICKEY, keys.public)
    socket.setsockopt(zmq.CURVE_SERVERKEY, keys.server_public)


class Authenticator:
    """The ZAP handler that admits only authorized client keys.

    It must run on the same context as the CURVE server sockets and start before they
    bind (ZeroMQ asks the handler at each handshake); stop it after closing them.
    The authorized folder is read once, at start. Not thread-safe: the thread that owns
    the context starts and closes it (the handler itself runs in a thread of its own).

    Args:
        context: the service's context.
        keys: the service's keys and authorized folder.
    """

    def __init__(self, context: zmq.Context, keys: ServerKeys) -> None:
        self._auth = ThreadAuthenticator(context, log=logging.getLogger("forecaster.auth"))
        self._auth.start()
        self._auth.configure_curve(domain=ZAP_DOMAIN, location=str(keys.authorized))
        self.allowed = len(self._auth.certs.get(ZAP_DOMAIN, {}))
        if not self.allowed:
            self.close()
            raise ForecasterError(f"no readable client keys in {keys.authorized}")

    def close(self) -> None:
        """Stop the handler thread."""
        self._auth.stop()

"""The Meshcat server bound to 127.0.0.1 only: ``python -m lpac_physics.viz.meshcat_server``.

meshcat's own ``ZMQWebSocketBridge`` binds its ZeroMQ socket to the host it is given but calls
tornado's ``Application.listen(port)`` without an address, which listens on every interface.
Here the HTTP/WebSocket application always listens on 127.0.0.1, so the viewer is reachable
from this machine only (forward the port, e.g. ``ssh -L 7000:127.0.0.1:7000``, to view it from
another). It prints ``zmq_url=...`` and ``web_url=...`` lines, like meshcat's server, and serves
until it is terminated.
"""

from __future__ import annotations

import sys
from typing import Any

LOOPBACK = "127.0.0.1"


def make_bridge() -> Any:
    """A meshcat bridge whose ZeroMQ and HTTP sockets are both bound to 127.0.0.1."""
    import tornado.web
    from meshcat.servers import zmqserver

    class LoopbackApplication(tornado.web.Application):
        def listen(self, port: int, address: str | None = None, **kwargs: Any) -> Any:
            return super().listen(port, address=LOOPBACK, **kwargs)

    class LoopbackBridge(zmqserver.ZMQWebSocketBridge):
        def make_app(self) -> tornado.web.Application:
            return LoopbackApplication([
                (r"/static/(.*)", zmqserver.StaticFileHandlerNoCache,
                 {"path": zmqserver.VIEWER_ROOT, "default_filename": zmqserver.VIEWER_HTML}),
                (r"/", zmqserver.WebSocketHandler, {"bridge": self}),
            ])  # fmt: skip

    return LoopbackBridge(host=LOOPBACK)


def main() -> int:
    bridge = make_bridge()
    print(f"zmq_url={bridge.zmq_url}", flush=True)
    print(f"web_url={bridge.web_url}", flush=True)
    try:
        bridge.run()
    except KeyboardInterrupt:
        pass
    return 0


if __name__ == "__main__":
    sys.exit(main())

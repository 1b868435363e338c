"""The loopback CAN hub: ``python -m hil.hub --port PORT``.

python-can-remote's server over a python-can ``virtual`` bus, bound to
127.0.0.1 only and with its per-frame logging off.  Every client that
connects with ``interface='remote', channel='ws://127.0.0.1:PORT/'`` sees the
frames of every other client, like nodes on one CAN bus.
"""
from __future__ import annotations

import argparse
import logging
import signal
import sys

from .bus import HUB_DEFAULT_PORT, HUB_HOST


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m hil.hub", description=__doc__.split("\n\n")[0])
    parser.add_argument("--port", type=int, default=HUB_DEFAULT_PORT,
                        help=f"TCP port on {HUB_HOST} (default {HUB_DEFAULT_PORT})")
    parser.add_argument("--rt-priority", type=int, metavar="N",
                        help="run at SCHED_FIFO priority N (root or CAP_SYS_NICE)")
    args = parser.parse_args(argv)
    if args.rt_priority:
        from ppaftc_discrete.errors import ParameterError
        from .nodes import set_realtime_priority
        try:
            set_realtime_priority(args.rt_priority)
        except ParameterError as exc:
            parser.exit(2, f"{parser.prog}: error: {exc}\n")
    from can_remote import RemoteServer
    logging.basicConfig(level=logging.WARNING)
    logging.getLogger("can_remote").setLevel(logging.WARNING)
    server = RemoteServer(HUB_HOST, args.port, channel="hub", bustype="virtual")
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    try:
        server.serve_forever()
    except (KeyboardInterrupt, SystemExit):
        pass
    finally:
        server.server_close()
    return 0


if __name__ == "__main__":
    sys.exit(main())

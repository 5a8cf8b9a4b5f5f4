"""``rfqd-rt router``: zenoh's own router, for a deployment beyond one robot on one computer.

Daemons, learners, monitors, bridges and replays connect to it as zenoh clients
(``bus.mode = "client"``, ``bus.connect = [<router>]``, ``bus.listen = []``); nothing here
routes anything itself: the session is zenoh's router mode (:func:`scheduler.runtime.bus.
router_zenoh_config`), with zenoh's TLS transport and access control when configured.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import signal
from typing import TextIO

import zenoh

from rfqd_rt.config import BusConfig, RouterConfig
from scheduler.runtime.bus import BusError, router_zenoh_config

__all__ = ["open_router", "run_router"]


def open_router(bus: BusConfig, router: RouterConfig) -> zenoh.Session:
    """The router's zenoh session (close it to stop routing).

    Raises:
        BusError: an endpoint cannot be bound, a TLS or access-control file is unusable.
    """
    config = router_zenoh_config(bus, router)
    try:
        return zenoh.open(config)
    except zenoh.ZError as err:
        first = str(err).split(" at /", 1)[0]
        raise BusError(
            f"router: cannot listen on {list(router.listen)}: {first} (another router or "
            "daemon there? set router.listen or --listen)"
        ) from None


async def run_router(bus: BusConfig, router: RouterConfig, *, out: TextIO) -> int:
    """Route until SIGINT or SIGTERM."""
    loop = asyncio.get_running_loop()
    done = asyncio.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(signum, done.set)
    session = open_router(bus, router)
    try:
        secured = []
        if bus.tls_root_ca_certificate:
            secured.append("mutual TLS" if bus.tls_mutual else "TLS")
        if router.access_control:
            secured.append(f"access control from {router.access_control}")
        print(
            f"router: zenoh router {session.zid()} listening on {', '.join(router.listen)}"
            f"{' (' + ', '.join(secured) + ')' if secured else ''}; clients: "
            f"--set bus.mode=client --set 'bus.listen=[]' --set "
            f"'bus.connect={json.dumps(list(router.listen))}'",
            file=out, flush=True,
        )  # fmt: skip
        await done.wait()
    finally:
        session.close()
        for signum in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(ValueError):
                loop.remove_signal_handler(signum)
    print("router: stopped", file=out, flush=True)
    return 0

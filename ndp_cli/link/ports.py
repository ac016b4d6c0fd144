"""Free UDP port bases, so that SITLs and clients (tests, parallel runs) do not collide."""

from __future__ import annotations

import random
import socket


def _free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def free_port_bases(n: int, low: int = 20000, high: int = 60000) -> tuple[int, int]:
    """Two UDP port bases (vehicle side, client side) with ``n`` free consecutive ports each."""
    rng = random.Random()
    for _ in range(500):
        v = rng.randrange(low, high, 32)
        c = v + 16
        if all(_free(v + i) and _free(c + i) for i in range(n)):
            return v, c
    raise OSError(f"no {n} free consecutive UDP ports between {low} and {high}")

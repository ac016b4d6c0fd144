import random
import socket

import pytest


def _free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def free_port_bases(n: int) -> tuple[int, int]:
    """Two UDP port bases with ``n`` free ports each (vehicle side, client side)."""
    for _ in range(200):
        v = random.randrange(20000, 60000, 16)
        c = v + 8
        if all(_free(v + i) and _free(c + i) for i in range(n)):
            return v, c
    raise RuntimeError("no free UDP ports")


@pytest.fixture
def sitl():
    """Factory: ``sitl(scenario, lockstep=True)`` -> (server, [clients]); everything closed afterwards."""
    from ndp_cli.link.client import Px4Client
    from ndp_cli.sim.server import Ports, SitlServer
    from ndp_cli.sim.world import World

    made = []

    def make(scenario, lockstep=True, connect=True):
        v, c = free_port_bases(scenario.vehicles)
        server = SitlServer(World(scenario), lockstep=lockstep, ports=Ports(vehicle_port_base=v, client_port_base=c))
        server.start()
        clients = [Px4Client(f"udpin:127.0.0.1:{c + i}", target_system=i + 1, command_timeout_s=1.0)
                   for i in range(scenario.vehicles)]
        made.append((server, clients))
        if connect:
            for cl in clients:
                cl.connect(10.0)
        return server, clients

    yield make
    for server, clients in made:
        for cl in clients:
            cl.close()
        server.stop()
        assert server.error is None

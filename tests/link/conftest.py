import pytest

from ndp_cli.link.ports import free_port_bases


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

import socket
import threading

import pytest

from ndp_cli.link.client import LinkError, Px4Client
from ndp_cli.link.dialect import mavlink
from ndp_cli.link.ports import free_port_bases


class FakeVehicle(threading.Thread):
    """Answers the n-th COMMAND_LONG only (n = answer_on), like a lossy link."""

    def __init__(self, port: int, client_port: int, answer_on: int):
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.05)
        self.client = ("127.0.0.1", client_port)
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.parser = mavlink.MAVLink(None)
        self.answer_on = answer_on
        self.confirmations = []
        self.stop = threading.Event()

    def run(self):
        while not self.stop.is_set():
            hb = self.mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 1, 0, 3)
            self.sock.sendto(hb.pack(self.mav), self.client)
            try:
                data = self.sock.recv(2048)
            except TimeoutError:
                continue
            for m in self.parser.parse_buffer(data) or []:
                if m.get_type() == "COMMAND_LONG":
                    self.confirmations.append(m.confirmation)
                    if len(self.confirmations) == self.answer_on:
                        ack = self.mav.command_ack_encode(m.command, mavlink.MAV_RESULT_ACCEPTED, 0, 0, 0, 0)
                        self.sock.sendto(ack.pack(self.mav), self.client)


@pytest.mark.parametrize("answer_on", [3, 99])
def test_unanswered_commands_are_retried(answer_on):
    v, c = free_port_bases(1)
    fake = FakeVehicle(v, c, answer_on)
    fake.start()
    client = Px4Client(f"udpin:127.0.0.1:{c}", command_timeout_s=0.15, command_retries=3)
    try:
        client.poll(0.5)  # learn the vehicle's address from its heartbeat
        if answer_on == 3:
            assert client.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1.0]) == mavlink.MAV_RESULT_ACCEPTED
            assert fake.confirmations == [0, 1, 2]
        else:
            with pytest.raises(LinkError, match="not acknowledged after 4 tries"):
                client.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1.0])
            assert fake.confirmations == [0, 1, 2, 3]
    finally:
        fake.stop.set()
        fake.join(1.0)
        client.close()
        fake.sock.close()

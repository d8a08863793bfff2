"""Free loopback ports: :mod:`tests.support.ports`."""

from tests.support.ports import free_udp_ports

__all__ = ["free_udp_ports"]

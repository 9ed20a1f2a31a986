"""A second listener on a UDP port already in use is refused, not allowed to take the stream over."""

import socket

import pytest

from mavhealth.errors import InputError
from mavhealth.ingest.link import open_link


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_second_udpin_on_a_taken_port_is_refused():
    port = _free_port()
    first = open_link(f"udpin:127.0.0.1:{port}")
    try:
        with pytest.raises(InputError, match=f"UDP port {port} is already in use"):
            open_link(f"udpin:127.0.0.1:{port}")
        with pytest.raises(InputError, match="already in use"):
            open_link(f"udpin:0.0.0.0:{port}")  # every address of the port
    finally:
        first.close()
    again = open_link(f"udpin:127.0.0.1:{port}")  # free again once the first has gone
    again.close()


def test_a_port_held_by_another_program_is_refused_too():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as other:
        other.bind(("127.0.0.1", 0))
        port = other.getsockname()[1]
        with pytest.raises(InputError, match="already in use"):
            open_link(f"udpin:127.0.0.1:{port}")

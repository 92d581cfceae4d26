import pytest

from agent.vehicle.errors import LinkUrlError
from agent.vehicle.urls import LinkUrl, parse_url


@pytest.mark.parametrize(
    "url, expected",
    [
        ("udpout://127.0.0.1:14560", LinkUrl("udpout", "127.0.0.1", 14560)),
        ("udpin://0.0.0.0:14540", LinkUrl("udpin", "0.0.0.0", 14540)),
        ("tcp://localhost:5760", LinkUrl("tcp", "localhost", 5760)),
        ("UDPOUT://[::1]:14550", LinkUrl("udpout", "::1", 14550)),
        ("serial:///dev/ttyACM0:57600", LinkUrl("serial", device="/dev/ttyACM0", baud=57600)),
        ("serial:///dev/serial/by-id/usb-CubePilot:921600",
         LinkUrl("serial", device="/dev/serial/by-id/usb-CubePilot", baud=921600)),
        ("serial:///dev/ttyUSB0", LinkUrl("serial", device="/dev/ttyUSB0", baud=57600)),
    ],
)
def test_valid_urls_parse(url, expected):
    assert parse_url(url) == expected


@pytest.mark.parametrize("url", ["udpout://127.0.0.1:14560", "tcp://[::1]:5760", "serial:///dev/ttyS0:115200"])
def test_str_round_trips(url):
    assert parse_url(str(parse_url(url))) == parse_url(url)


@pytest.mark.parametrize(
    "url, reason",
    [
        ("127.0.0.1:14560", "scheme"),
        ("udp://127.0.0.1:14560", "unknown scheme"),
        ("udpout://127.0.0.1", "port"),
        ("udpout://127.0.0.1:0", "port"),
        ("udpout://127.0.0.1:70000", "port"),
        ("udpout://127.0.0.1:abc", "port"),
        ("udpout://:14560", "host"),
        ("udpout://0.0.0.0:14560", "wildcard"),
        ("tcp://127.0.0.1:5760/extra", "nothing after"),
        ("serial://ttyACM0:57600", "serial:///dev"),
        ("serial:///dev/ttyACM0:fast", "not a number"),
        ("serial:///dev/ttyACM0:-9600", "positive"),
    ],
)
def test_bad_urls_say_why(url, reason):
    with pytest.raises(LinkUrlError, match=reason):
        parse_url(url)


def test_url_errors_are_value_errors():
    with pytest.raises(ValueError):
        parse_url("nope")

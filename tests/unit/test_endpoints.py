"""A locator a service is to listen on or connect to is one line when it is wrong: malformed ones before
anything opens, ones zenoh refuses (an address in use, one this host lacks) with zenoh's reason, never a
traceback with Rust source paths (real Zenoh)."""

from __future__ import annotations

import socket
from collections.abc import Iterator
from pathlib import Path

import pytest

from uavmec.cli import main


@pytest.fixture
def port_in_use() -> Iterator[int]:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        yield s.getsockname()[1]


@pytest.mark.parametrize(("argv", "line"), [
    (["router", "--listen", "tcp/127.0.0.1:99999"],
     "--listen tcp/127.0.0.1:99999: expected tcp/HOST:PORT with a port in 0..65535"),
    (["router", "--listen", "localhost"],
     "--listen localhost: not a Zenoh locator (expected PROTO/HOST:PORT, e.g. tcp/127.0.0.1:7447)"),
    (["record", "--out", "OUT", "--listen", "foo"],
     "--listen foo: not a Zenoh locator (expected PROTO/HOST:PORT, e.g. tcp/127.0.0.1:7447)"),
    (["twin", "--uavs", "2", "--slots", "5", "--connect", "tcp/127.0.0.1:0"],
     "--connect tcp/127.0.0.1:0: expected tcp/HOST:PORT with a port in 1..65535"),
    (["cloud"], "no --connect or --listen locator: give --connect tcp/HOST:PORT of a router (`uavmec router` "
                "listens on tcp/0.0.0.0:7447) or --listen tcp/HOST:PORT for others to join"),
])
def test_a_malformed_locator_is_one_line_before_anything_opens(argv: list[str], line: str, tmp_path: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "r.mcap"
    assert main([str(out) if a == "OUT" else a for a in argv]) == 2
    captured = capsys.readouterr()
    assert captured.err.strip() == f"uavmec: error: {line}", captured.err
    assert "recording" not in captured.out and not out.exists()


@pytest.mark.parametrize(("command", "what"), [("router", "the router"), ("record", "a session")])
def test_a_port_in_use_is_zenohs_reason_in_one_line(command: str, what: str, port_in_use: int, tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    locator = f"tcp/127.0.0.1:{port_in_use}"
    extra = ["--out", str(tmp_path / "r.mcap"), "--quiet"] if command == "record" else []
    assert main([command, "--listen", locator, *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"uavmec: error: Zenoh could not open {what} (listen {locator}): "), err
    assert "Address already in use" in err and ".rs:" not in err and "\n" not in err, err


@pytest.mark.parametrize(("text", "said"), [
    ('{"mode": "peer",}', "not JSON (Expecting property name enclosed in double quotes: line 1 column 17 (char 16))"),
    ("[1, 2]", "holds a JSON list, not an object of Zenoh settings"),
    (None, "no such file"),
])
@pytest.mark.parametrize("argv", [["router", "--config-json"], ["record", "--out", "OUT", "--zenoh-config"]])
def test_extra_zenoh_settings_that_are_not_a_json_object_are_one_line(argv: list[str], text: str | None, said: str,
                                                                     tmp_path: Path,
                                                                     capsys: pytest.CaptureFixture[str]) -> None:
    extra = tmp_path / "zenoh.json"
    if text is not None:
        extra.write_text(text)
    out = tmp_path / "r.mcap"
    assert main([*(str(out) if a == "OUT" else a for a in argv), str(extra)]) == 2
    assert capsys.readouterr().err.strip() == f"uavmec: error: {argv[-1]} {extra}: {said}"
    assert not out.exists()


@pytest.mark.parametrize("argv", [
    # each fails (nothing answers on port 9) after it has set its handlers: the service's, the recorder's
    ["twin", "--uavs", "2", "--slots", "5", "--connect", "tcp/127.0.0.1:9", "--connect-timeout", "0.5"],
    ["record", "--out", "OUT", "--connect", "tcp/127.0.0.1:9", "--connect-timeout", "0.5", "--quiet"],
])
def test_a_command_run_in_process_leaves_the_signal_handlers_as_they_were(argv: list[str], tmp_path: Path) -> None:
    """A handler left behind is inherited by every child forked later (the engine's allocation process
    then ignored SIGTERM and outlived its close)."""
    import signal

    before = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    assert main([str(tmp_path / "r.mcap") if a == "OUT" else a for a in argv]) == 2
    assert {sig: signal.getsignal(sig) for sig in before} == before


@pytest.mark.parametrize(("url", "problems"), [
    ("udpout:127.0.0.1:14550", []),
    ("udpin:0.0.0.0:14550", []),
    ("udpout:localhost:14550", []),
    ("udpout:999.1.1.1:14550", ["--gcs udpout:999.1.1.1:14550: 999.1.1.1 is not an IPv4 address"]),
    ("udpout:nosuchhost.invalid:14550",  # RFC 2606: .invalid never resolves
     ["--gcs udpout:nosuchhost.invalid:14550: no address is known for the host nosuchhost.invalid (a typo?)"]),
])
def test_a_ground_station_url_names_a_host_that_exists(url: str, problems: list[str]) -> None:
    """`up --gcs udpout:999.1.1.1:14550` flew a whole run sending its MAVLink nowhere, without a word."""
    from uavmec.preflight import check_udp_url

    assert check_udp_url("--gcs", url) == problems


def test_a_truncated_dqn_checkpoint_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """torch's own error for it is a page of advice about weights_only."""
    bad = tmp_path / "dqn.pt"
    bad.write_bytes(b"PK\x03\x04" + b"\0" * 200)  # a zip's first bytes, cut off
    out = tmp_path / "run"
    assert main(["sim", "--uavs", "2", "--slots", "5", "--policy", "dqn", "--load-model", str(bad),
                 "--out", str(out)]) == 2
    assert capsys.readouterr().err.strip() == (f"uavmec: error: --load-model {bad}: not a DQN checkpoint (the zip "
                                               f"file `--save-model` writes): truncated or another kind of file")
    assert not out.exists()


@pytest.mark.parametrize(("argv", "line"), [
    (["twin", "--uavs", "2", "--slots", "5", "--gcs", "udpout:999.1.1.1:14550"],
     "--gcs udpout:999.1.1.1:14550: 999.1.1.1 is not an IPv4 address"),
    (["agent", "--id", "0", "--fc", "udpout:twin.invalid:14541"],
     "--fc udpout:twin.invalid:14541: no address is known for the host twin.invalid (a typo?)"),
])
def test_a_service_checks_its_mavlink_url_before_it_joins(argv: list[str], line: str,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    # nothing listens on port 9: a service that tried to join first would wait out its connect timeout
    assert main([*argv, "--connect", "tcp/127.0.0.1:9", "--connect-timeout", "30"]) == 2
    assert capsys.readouterr().err.strip() == f"uavmec: error: {line}"


@pytest.mark.parametrize(("url", "problems"), [
    ("tcp:127.0.0.1:5760", []),  # an ArduPilot SITL's SERIAL0
    ("udpin:0.0.0.0:14541", []),
    ("127.0.0.1:14541", []),
    ("tcp:999.0.0.1:5760", ["--fc tcp:999.0.0.1:5760: 999.0.0.1 is not an IPv4 address"]),
    ("tcp:sitl.invalid:5760", ["--fc tcp:sitl.invalid:5760: no address is known for the host sitl.invalid (a typo?)"]),
])
def test_an_agents_flight_controller_may_be_a_tcp_sitl(url: str, problems: list[str]) -> None:
    from uavmec.preflight import check_fc_url

    assert check_fc_url(url) == problems

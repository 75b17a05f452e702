"""``doorkit serve`` (issue 25): every port that can be reached from elsewhere needs the token — HTTP,
the viser 3D view and the Foxglove server, which stay on loopback whatever ``--host`` says unless given
an address of their own — and a token a client puts in a URL never reaches the log."""

from __future__ import annotations

import ipaddress
import json
import logging
import os
import signal
import subprocess
import sys
import time

import httpx
import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from api_helpers import REPO
from app.core.redact import RedactTokens
from pg_cluster import free_port
from pipeline.cli import main


@pytest.mark.parametrize("argv, port", [
    (["--host", "0.0.0.0"], "HTTP"),
    (["--host", "::"], "HTTP"),
    (["--viser-host", "0.0.0.0"], "viser"),
    (["--viser-host", "192.0.2.7"], "viser"),
    (["--foxglove-port", "0", "--foxglove-host", "0.0.0.0"], "Foxglove"),
])
def test_serve_refuses_a_public_address_without_a_token(argv, port, tmp_path, monkeypatch, capsys):
    monkeypatch.delenv("DOORKIT_API_TOKEN", raising=False)
    assert main(["serve", "--data-dir", str(tmp_path), *argv]) == 2
    err = capsys.readouterr().err
    assert port in err and "set DOORKIT_API_TOKEN" in err


def test_serve_refuses_a_public_viser_address_from_the_environment(tmp_path, monkeypatch, capsys):
    monkeypatch.delenv("DOORKIT_API_TOKEN", raising=False)
    monkeypatch.setenv("DOORKIT_VISER_HOST", "0.0.0.0")
    assert main(["serve", "--data-dir", str(tmp_path)]) == 2
    assert "viser" in capsys.readouterr().err


def _listening(port: int) -> set[str]:
    """The IPv4 addresses a socket listens on at ``port`` (from /proc/net/tcp: the kernel's own view)."""
    found = set()
    for line in open("/proc/net/tcp").read().splitlines()[1:]:
        local, state = line.split()[1], line.split()[3]
        address, hex_port = local.split(":")
        if state == "0A" and int(hex_port, 16) == port:  # 0A: LISTEN
            found.add(str(ipaddress.IPv4Address(bytes.fromhex(address)[::-1])))
    return found


def test_public_http_keeps_viser_on_loopback_and_tokens_out_of_the_log(tmp_path):
    port, viser_port, token = free_port(), free_port(), "s3cret-for-no-log-25"
    auth = {"Authorization": f"Bearer {token}"}
    env = {k: v for k, v in os.environ.items() if k not in ("DOORKIT_VISER_HOST", "DOORKIT_FOXGLOVE_HOST")}
    env["DOORKIT_API_TOKEN"] = token
    log = tmp_path / "server.log"
    with open(log, "wb") as out:
        proc = subprocess.Popen([sys.executable, "-m", "pipeline.cli", "serve", "--host", "0.0.0.0", "--port",
                                 str(port), "--viser-port", str(viser_port), "--data-dir", str(tmp_path / "data"),
                                 "--log-level", "info"], cwd=REPO, env=env, stdout=out, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"
    try:
        deadline, health = time.monotonic() + 60, None
        while time.monotonic() < deadline and proc.poll() is None:
            try:
                health = httpx.get(f"{url}/api/health", timeout=1).json()
                if health["viser"]["enabled"]:
                    break
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        assert health is not None and health["viser"]["enabled"], log.read_text()[-2000:]
        assert health["viser"]["url"] == f"http://127.0.0.1:{viser_port}"
        assert _listening(port) == {"0.0.0.0"} and _listening(viser_port) == {"127.0.0.1"}

        robot = httpx.post(f"{url}/api/robots", json={"name": "r"}, headers=auth).json()
        stream = f"ws://127.0.0.1:{port}/api/robots/{robot['id']}/stream"
        with connect(f"{stream}?token={token}", open_timeout=20) as ws:
            with pytest.raises(ConnectionClosed) as closed:
                ws.recv(timeout=20)
        assert closed.value.rcvd.code == 1008 and "Authorization: Bearer" in closed.value.rcvd.reason
        with connect(stream, additional_headers=auth, open_timeout=20) as ws:
            ws.send(json.dumps({"type": "hello", "door_id": None}))
            assert json.loads(ws.recv(timeout=20))["type"] == "hello"
        assert httpx.get(f"{url}/api/doors?limit=5&token={token}").status_code == 200
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
    text = log.read_text()
    assert f"/api/robots/{robot['id']}/stream?token=[redacted]" in text  # the line is there, the token not
    assert "/api/doors?limit=5&token=[redacted]" in text
    assert token not in text


def test_redaction_blanks_token_parameters_only():
    record = logging.LogRecord("uvicorn.access", logging.INFO, __file__, 1, '%s - "%s %s HTTP/%s" %d',
                               ("1.2.3.4:5", "GET", "/api/x?door_id=3&access_token=abc&API_TOKEN=d%20e&n=1", "1.1",
                                200), None)
    assert RedactTokens().filter(record)
    assert record.getMessage() == ('1.2.3.4:5 - "GET /api/x?door_id=3&access_token=[redacted]&API_TOKEN=[redacted]'
                                   '&n=1 HTTP/1.1" 200')

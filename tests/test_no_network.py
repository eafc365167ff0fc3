"""No network at run time (issue 11 item 5): a tiny ``logger=wandb`` training, network blocked.

``WANDB_MODE`` is unset (conftest sets it to ``offline`` for every other test) and the
``no_network`` fixture makes every socket connection and name lookup that leaves this machine
raise. Loopback and Unix sockets stay open: wandb's client talks to its own ``wandb-core``
service process through them. That child process is outside Python's reach, so the fixture also
points ``HTTP(S)_PROXY`` at a closed local port: an HTTP request from it would fail too. The run
must finish with the offline wandb run on disk and no outside connection attempted.
"""

from __future__ import annotations

import ipaddress
import socket
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from tiny import TINY_AGENT

from deepsea_rl.training import train

pytest.importorskip("wandb")

CONF = Path(__file__).resolve().parent.parent / "conf"
TINY = [
    *TINY_AGENT,
    "algo.warmup_frames=64",
    "train.frames=128",
    "train.log_every_frames=64",
    "train.progress=false",
    "train.export=false",
    "++train.validate_every_frames=null",
]


def _is_local(address) -> bool:
    """A Unix socket path, or a loopback host (``localhost``, 127.0.0.0/8, ::1)."""
    if isinstance(address, (str, bytes)):  # AF_UNIX path
        return True
    host = address[0]
    if isinstance(host, bytes):
        host = host.decode()
    if host in ("localhost", "", None):
        return True
    try:
        return ipaddress.ip_address(host.split("%")[0]).is_loopback
    except ValueError:
        return False


@pytest.fixture
def no_network(monkeypatch):
    """Block every non-loopback connection and lookup; returns the list of blocked attempts."""
    blocked: list = []
    real_connect, real_connect_ex = socket.socket.connect, socket.socket.connect_ex
    real_create, real_getaddrinfo = socket.create_connection, socket.getaddrinfo

    def refuse(what, address):
        blocked.append((what, address))
        raise OSError(f"network disabled by the test: {what} {address!r}")

    def connect(self, address):
        if self.family == getattr(socket, "AF_UNIX", None) or _is_local(address):
            return real_connect(self, address)
        refuse("connect", address)

    def connect_ex(self, address):
        if self.family == getattr(socket, "AF_UNIX", None) or _is_local(address):
            return real_connect_ex(self, address)
        refuse("connect_ex", address)

    def create_connection(address, *args, **kwargs):
        if _is_local(address):
            return real_create(address, *args, **kwargs)
        refuse("create_connection", address)

    def getaddrinfo(host, *args, **kwargs):
        if _is_local((host,)):
            return real_getaddrinfo(host, *args, **kwargs)
        refuse("getaddrinfo", host)

    monkeypatch.setattr(socket.socket, "connect", connect)
    monkeypatch.setattr(socket.socket, "connect_ex", connect_ex)
    monkeypatch.setattr(socket, "create_connection", create_connection)
    monkeypatch.setattr(socket, "getaddrinfo", getaddrinfo)
    monkeypatch.delenv("WANDB_MODE", raising=False)
    for var in ("HTTP_PROXY", "HTTPS_PROXY", "http_proxy", "https_proxy"):
        monkeypatch.setenv(var, "http://127.0.0.1:9")  # discard port: nothing listens
    for var in ("NO_PROXY", "no_proxy"):
        monkeypatch.setenv(var, "localhost,127.0.0.1,::1")
    with pytest.raises(OSError, match="network disabled"):  # the fixture does block
        socket.create_connection(("api.wandb.ai", 443), timeout=1)
    blocked.clear()
    return blocked


def test_wandb_logger_runs_offline_without_network(no_network, tmp_path, monkeypatch):
    """``logger=wandb`` with WANDB_MODE unset and no network: finishes, offline run on disk."""
    monkeypatch.setenv("WANDB_DIR", str(tmp_path))  # nothing outside the run dir
    monkeypatch.setenv("WANDB_CONFIG_DIR", str(tmp_path / "wandb_config"))
    monkeypatch.setenv("WANDB_CACHE_DIR", str(tmp_path / "wandb_cache"))
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose("config", overrides=[*TINY, "logger=wandb"])
    assert cfg.logger.mode == "offline"  # conf/logger/wandb.yaml: offline unless asked
    summary = train(cfg, run_dir=tmp_path / "run")
    assert summary["frames"] == 128 and summary["stop_reason"] == "frames"
    runs = sorted((tmp_path / "run" / "wandb").glob("offline-run-*"))
    assert len(runs) == 1, sorted(p.name for p in (tmp_path / "run").rglob("*"))[:50]
    assert list(runs[0].glob("run-*.wandb")), sorted(p.name for p in runs[0].iterdir())
    assert not no_network, f"outside connections attempted: {no_network}"

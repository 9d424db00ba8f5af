"""Ray start-up: private by default, explicit addresses probed with a timeout."""

from __future__ import annotations

import socket
import subprocess

import pytest
from omegaconf import OmegaConf

from gtr.errors import GtrError
from workflows import runtime

CONFIG = OmegaConf.create({"address": None, "num_cpus": 1, "include_dashboard": False, "connect_timeout_s": 2.0})


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]   # nothing listens once it is closed


def test_without_an_address_ray_is_a_private_local_instance(monkeypatch):
    calls = []
    monkeypatch.setattr(runtime.ray, "is_initialized", lambda: False)
    monkeypatch.setattr(runtime.ray, "init", lambda **kw: calls.append(kw))
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    runtime.ensure_ray(CONFIG)
    assert calls[0]["address"] == "local" and calls[0]["num_cpus"] == 1


def test_an_address_that_does_not_answer_is_one_error_line(monkeypatch):
    monkeypatch.setattr(runtime.ray, "is_initialized", lambda: False)
    monkeypatch.setattr(runtime.ray, "init", lambda **kw: pytest.fail("ray.init must not be reached"))
    port = _closed_port()
    with pytest.raises(GtrError, match=f"127.0.0.1:{port} does not answer within 2 s"):
        runtime.ensure_ray(OmegaConf.merge(CONFIG, {"address": f"127.0.0.1:{port}"}))
    monkeypatch.setenv("RAY_ADDRESS", f"ray://127.0.0.1:{port}")   # the environment counts as explicit
    with pytest.raises(GtrError, match="does not answer"):
        runtime.ensure_ray(CONFIG)


def test_auto_without_a_started_cluster_says_so(monkeypatch, tmp_path):
    monkeypatch.setattr(runtime.tempfile, "gettempdir", lambda: str(tmp_path))
    with pytest.raises(GtrError, match="no Ray cluster was started on this machine"):
        runtime.check_reachable("auto", 1.0)
    (tmp_path / "ray").mkdir()
    (tmp_path / "ray" / "ray_current_cluster").write_text(f"127.0.0.1:{_closed_port()}\n")  # a dead cluster's record
    with pytest.raises(GtrError, match=r"auto \(127.0.0.1:\d+\) does not answer"):
        runtime.check_reachable("auto", 1.0)


def test_the_cli_exits_2_with_one_line_when_the_cluster_is_gone(tmp_path):
    from test_app import GTR

    port = _closed_port()
    result = subprocess.run([GTR, "input=demo", f"output={tmp_path / 'run'}", f"ray.address=127.0.0.1:{port}",
                             "ray.connect_timeout_s=1", "synth.frames=3", "synth.width=80", "synth.height=60",
                             "progress=false"], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert result.returncode == 2, result.stderr[-2000:]
    assert "does not answer" in result.stderr and "Traceback" not in result.stderr

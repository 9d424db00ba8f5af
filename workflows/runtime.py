"""Ray start-up: a private local Ray by default, or an existing cluster named explicitly (``ray=cluster``,
``ray.address=...`` or ``RAY_ADDRESS``)."""

from __future__ import annotations

import logging
import os
import socket
import tempfile
from pathlib import Path

import ray
from omegaconf import DictConfig, OmegaConf

from gtr.errors import GtrError, Problem

log = logging.getLogger(__name__)


def ensure_ray(ray_cfg: DictConfig) -> None:
    """Start (or join) Ray once per process; later calls are no-ops.

    Without an address (``ray=local``, and no ``RAY_ADDRESS`` in the environment) this is always a new,
    private instance (``address="local"``): a cluster some ``ray start`` left on the machine is neither
    joined nor needed. An explicit address is probed first (``ray.connect_timeout_s``): one that does not
    answer is one error line instead of Ray's endless "Failed to connect to GCS" retries."""
    if ray.is_initialized():
        return
    os.environ.setdefault("RAY_ACCEPT_CLUSTER_WITHOUT_GCS_FT", "1")
    kwargs = {"include_dashboard": bool(ray_cfg.include_dashboard), "log_to_driver": True,
              "configure_logging": False}
    address = ray_cfg.address or os.environ.get("RAY_ADDRESS") or None
    if address and address != "local":
        check_reachable(str(address), float(ray_cfg.get("connect_timeout_s", 10.0)))
        ray.init(address=address, **kwargs)
    else:
        ray.init(address="local", num_cpus=ray_cfg.num_cpus, **kwargs)
    log.info("ray: %s", f"cluster {address}" if address and address != "local" else "private local instance")


def check_reachable(address: str, timeout_s: float) -> None:
    """Raise :class:`GtrError` unless the Ray address (``auto``, ``host:port`` or ``ray://host:port``) accepts
    a TCP connection within ``timeout_s``. ``auto`` is the cluster recorded by ``ray start`` on this machine."""
    target = address
    if address == "auto":
        record = Path(tempfile.gettempdir()) / "ray" / "ray_current_cluster"
        if not record.is_file():
            raise GtrError([Problem(Path("ray.address"), "auto: no Ray cluster was started on this machine "
                                                         "(`ray start --head`); use ray=local for a private one")])
        target = record.read_text().strip().splitlines()[0] if record.read_text().strip() else ""
    host_port = target.split("://", 1)[-1]
    host, _, port = host_port.rpartition(":")
    if not host or not port.isdigit():
        host, port = host_port, "10001" if target.startswith("ray://") else "6379"
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as error:
        where = f"{address} ({target})" if target != address else address
        raise GtrError([Problem(Path("ray.address"), f"{where} does not answer within {timeout_s:g} s "
                                                     f"({error.strerror or error}); start the cluster or use "
                                                     f"ray=local")]) from None


def run_stage(ray_cfg: DictConfig, options: dict, function, *args):
    """``function(*args)`` as a Ray task with ``options`` — or in this process when ``ray.inline`` is set
    (a batch job that Ray already placed on a node with its CPUs runs every stage where it is)."""
    if ray_cfg.get("inline", False):
        return function(*args)
    return ray.get(ray.remote(**options)(function).remote(*args))


def remote_options(ray_cfg: DictConfig) -> dict:
    """Keyword arguments for ``ray.remote(**options)`` from ``ray.remote`` of the config."""
    return dict(OmegaConf.to_container(ray_cfg.remote, resolve=True))


def offline_options(ray_cfg: DictConfig) -> dict:
    """``ray.remote`` keyword arguments for the heavy offline tasks (``ray.offline``, else ``ray.remote``);
    ``num_cpus`` is capped at what the running Ray cluster has, so a small machine never waits forever."""
    options = dict(OmegaConf.to_container(ray_cfg.get("offline") or ray_cfg.remote, resolve=True))
    if ray.is_initialized() and options.get("num_cpus") and not ray_cfg.get("inline", False):
        options["num_cpus"] = min(float(options["num_cpus"]), float(ray.cluster_resources().get("CPU", 1.0)))
    return options


def actor_options(ray_cfg: DictConfig) -> dict:
    """Keyword arguments for ``ray.remote(**options)`` on an actor class, from ``ray.actor``."""
    return dict(OmegaConf.to_container(ray_cfg.actor, resolve=True))

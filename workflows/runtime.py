"""Ray start-up: an embedded single-node Ray by default, or an existing cluster via ``ray.address``."""

from __future__ import annotations

import logging
import os

import ray
from omegaconf import DictConfig, OmegaConf

log = logging.getLogger(__name__)


def ensure_ray(ray_cfg: DictConfig) -> None:
    """Start (or join) Ray once per process; later calls are no-ops."""
    if ray.is_initialized():
        return
    os.environ.setdefault("RAY_ACCEPT_CLUSTER_WITHOUT_GCS_FT", "1")
    kwargs = {"include_dashboard": bool(ray_cfg.include_dashboard), "log_to_driver": True,
              "configure_logging": False}
    if ray_cfg.address:
        ray.init(address=ray_cfg.address, **kwargs)
    else:
        ray.init(num_cpus=ray_cfg.num_cpus, **kwargs)
    log.info("ray: %s", "cluster " + str(ray_cfg.address) if ray_cfg.address else "embedded")


def remote_options(ray_cfg: DictConfig) -> dict:
    """Keyword arguments for ``ray.remote(**options)`` from ``ray.remote`` of the config."""
    return dict(OmegaConf.to_container(ray_cfg.remote, resolve=True))


def offline_options(ray_cfg: DictConfig) -> dict:
    """``ray.remote`` keyword arguments for the heavy offline tasks (``ray.offline``, else ``ray.remote``);
    ``num_cpus`` is capped at what the running Ray cluster has, so a small machine never waits forever."""
    options = dict(OmegaConf.to_container(ray_cfg.get("offline") or ray_cfg.remote, resolve=True))
    if ray.is_initialized() and options.get("num_cpus"):
        options["num_cpus"] = min(float(options["num_cpus"]), float(ray.cluster_resources().get("CPU", 1.0)))
    return options


def actor_options(ray_cfg: DictConfig) -> dict:
    """Keyword arguments for ``ray.remote(**options)`` on an actor class, from ``ray.actor``."""
    return dict(OmegaConf.to_container(ray_cfg.actor, resolve=True))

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


def actor_options(ray_cfg: DictConfig) -> dict:
    """Keyword arguments for ``ray.remote(**options)`` on an actor class, from ``ray.actor``."""
    return dict(OmegaConf.to_container(ray_cfg.actor, resolve=True))

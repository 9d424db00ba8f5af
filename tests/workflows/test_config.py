"""Every refine option composes into a TrackerConfig (the Hydra groups and the dataclasses agree)."""

from __future__ import annotations

import pytest
from hydra import compose, initialize_config_module
from omegaconf import OmegaConf

from gtr.splat.keyframes import SplatRefineConfig
from workflows.track import tracker_config


@pytest.mark.parametrize("refine", ["icp", "auto", "gs"])
def test_refine_groups_compose(refine):
    with initialize_config_module("conf", version_base=None):
        cfg = compose("config", overrides=[f"refine={refine}", "input=x", "output=y", "render=gsplat"])
    config = tracker_config(OmegaConf.to_container(cfg.tracker, resolve=True),
                            OmegaConf.to_container(cfg.refine, resolve=True))
    assert config.splat.mode == refine
    assert config.splat.render == "gsplat" and config.splat.pose.render == "gsplat"
    defaults = SplatRefineConfig()  # the shipped configs and the code's defaults agree
    assert (config.splat.neighbours, config.splat.pose.levels, config.splat.pose.iterations,
            config.splat.pose.lambda_alpha) == (defaults.neighbours, defaults.pose.levels, defaults.pose.iterations,
                                                defaults.pose.lambda_alpha) == (1, (1,), (40,), 0.0)


@pytest.mark.parametrize("refine", ["icp", "auto", "gs"])
def test_every_refine_option_is_the_tracker_defaults_but_its_splat_mode(refine):
    """auto.yaml and gs.yaml extend icp.yaml; every key but ``splat.mode`` equals the dataclass default, so
    a knob added in one place cannot drift between the three."""
    import dataclasses

    from gtr.tracking.tracker import TrackerConfig

    with initialize_config_module("conf", version_base=None):
        cfg = compose("config", overrides=[f"refine={refine}", "input=x", "output=y"])
    config = tracker_config(OmegaConf.to_container(cfg.tracker, resolve=True),
                            OmegaConf.to_container(cfg.refine, resolve=True))
    assert config.splat.mode == refine
    config.splat.mode = TrackerConfig().splat.mode
    assert dataclasses.asdict(config) == dataclasses.asdict(TrackerConfig())


@pytest.mark.parametrize("pgo, enabled, offline", [("on", True, False), ("off", False, False),
                                                   ("offline", False, True)])
def test_pgo_groups_compose(pgo, enabled, offline):
    with initialize_config_module("conf", version_base=None):
        cfg = compose("config", overrides=[f"pgo={pgo}", "input=x", "output=y"])
    config = tracker_config(OmegaConf.to_container(cfg.tracker, resolve=True),
                            OmegaConf.to_container(cfg.refine, resolve=True),
                            OmegaConf.to_container(cfg.pgo, resolve=True))
    assert config.pgo.enabled is enabled and config.pgo.offline is offline
    if enabled or offline:
        assert config.pgo.deltas_px == (32.0, 8.0, 2.0) and config.pgo.kernel == "cauchy"


@pytest.mark.parametrize("spin, enabled", [("on", True), ("off", False)])
def test_spin_groups_compose_to_the_dataclass_defaults(spin, enabled):
    import dataclasses

    from gtr.pgo.spin import SpinGraphConfig

    with initialize_config_module("conf", version_base=None):
        cfg = compose("config", overrides=[f"spin={spin}", "input=x", "output=y"])
    config = tracker_config(OmegaConf.to_container(cfg.tracker, resolve=True),
                            OmegaConf.to_container(cfg.refine, resolve=True),
                            OmegaConf.to_container(cfg.pgo, resolve=True),
                            OmegaConf.to_container(cfg.spin, resolve=True))
    assert config.spin.enabled is enabled
    assert dataclasses.asdict(config.spin) == dataclasses.asdict(dataclasses.replace(SpinGraphConfig(), enabled=enabled))

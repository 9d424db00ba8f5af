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


def _compose(overrides: list[str]):
    with initialize_config_module("conf", version_base=None):
        return compose("config", overrides=["input=x", "output=y", *overrides])


@pytest.mark.parametrize("override, complaint", [
    ("tracker.low_textur_threshold=3", "low_textur_threshold"),   # a typo: no such key
    ("spin.min_coverag=0.3", "min_coverag"),
    ("tracker.low_texture_threshold=many", "low_texture_threshold"),  # a value of the wrong type
    ("refine.coast_window=1.5", "coast_window"),
])
def test_a_key_no_schema_has_or_a_wrong_type_fails_to_compose(override, complaint):
    from hydra.errors import ConfigCompositionException

    with pytest.raises(ConfigCompositionException) as failure:
        _compose([override])
    assert complaint in str(failure.value) + str(failure.value.__cause__)


def test_the_groups_compose_to_the_dataclass_defaults_and_nested_keys_can_be_set():
    """A nested group's keys (``tracker.propagation.*``, a frozen dataclass; ``refine.splat.pose.*``) can be
    set from the command line (a frozen schema made them read-only: session 34), and the composed defaults
    are the dataclasses' own, a nested field's own default instance included (``pose.levels`` (1,))."""
    from gtr.tracking.config import TrackerConfig

    def composed(overrides):
        cfg = _compose(overrides)
        return tracker_config(*(OmegaConf.to_container(cfg[k], resolve=True) for k in ("tracker", "refine", "pgo",
                                                                                         "spin")))

    assert composed([]) == TrackerConfig()
    config = composed(["tracker.propagation.support_gap_m=0.25", "refine.splat.pose.lr_decay=0.5"])
    assert config.propagation.support_gap_m == 0.25 and config.splat.pose.lr_decay == 0.5
    assert config.propagation.grow_px == TrackerConfig().propagation.grow_px


def test_every_tracker_field_is_in_exactly_one_group():
    import dataclasses

    from conf.schemas import OWN_GROUPS, REFINE_KEYS, TRACKER_KEYS
    from gtr.tracking.config import TrackerConfig

    fields = [f.name for f in dataclasses.fields(TrackerConfig)]
    assert sorted(TRACKER_KEYS + REFINE_KEYS + OWN_GROUPS) == sorted(fields)
    assert not set(TRACKER_KEYS) & set(REFINE_KEYS)


def test_every_key_the_readme_documents_for_a_group_is_in_it():
    """The README's configuration table names each group's keys as `key` (default); every one must be a
    key of the composed group (at any depth: `propagation.*`, `splat.*`), or the README promises a knob
    that fails to compose (``pgo.consecutive_edges`` and ``pgo.closing_edge`` did before the schemas)."""
    import re
    from pathlib import Path

    readme = (Path(__file__).parents[2] / "README.md").read_text()
    table = readme.split("\n## Configuration", 1)[1].split("\n## ", 1)[0]
    cfg = OmegaConf.to_container(_compose(["pgo=on"]), resolve=False)

    def keys(node) -> set[str]:
        found = set()
        if isinstance(node, dict):
            for key, value in node.items():
                found |= {key} | keys(value)
        return found

    checked = 0
    for group in ("tracker", "refine", "pgo", "spin"):
        row = next(line for line in table.splitlines() if line.startswith(f"| `{group}="))
        documented = set(re.findall(r"`([a-z_]+)` \(", row))
        missing = documented - keys(cfg[group])
        assert not missing, f"README documents {group}.{sorted(missing)}, not in conf"
        checked += len(documented)
    assert checked > 60

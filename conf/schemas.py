"""The config groups of the tracker and the reconstruction as Hydra structured-config schemas (ConfigStore).

The dataclasses (``TrackerConfig``, ``PGOConfig``, ``SpinGraphConfig``; ``TsdfConfig``,
``GaussianReconConfig``, ``TextureConfig`` for ``recon``) are the one source of every
default: each group's YAML option starts from its ``schema`` (``defaults: [schema, _self_]``) and sets only
what makes it that option (``mode: dense``, ``enabled: true``). Every field of the dataclasses can be set,
and a value of the wrong type fails when the config is composed, as a key no dataclass has does.
``TrackerConfig`` is split over two groups: ``refine`` holds the refinement's
keys (``REFINE_KEYS``), ``tracker`` every other one but the ``pgo`` and ``spin`` groups' own.
"""

from __future__ import annotations

import dataclasses
import typing

from hydra.core.config_store import ConfigStore

from gtr.pgo.loop import PGOConfig
from gtr.pgo.spin import SpinGraphConfig
from gtr.recon.gaussian_mesh import GaussianReconConfig
from gtr.recon.texture import TextureConfig
from gtr.recon.tsdf import TsdfConfig
from gtr.tracking.config import TrackerConfig

SCHEMA = "schema"  # the option name of every group's schema

REFINE_KEYS = (
    "voxel_m", "icp_distances_m", "icp_min_fitness", "icp_max_correction_deg", "icp_max_correction_m",
    "photometric_points", "photometric_blur_px", "refine_iterations", "image_term_low_texture",
    "image_term_max_complexity",
    "static_appearance_tol", "static_retry_spin_deg", "spin_scan_deg", "spin_scan_step_deg", "spin_scan_min_gain",
    "spin_scan_min_distinct",
    "spin_scan_min_samples", "spin_scan_min_revolution",
    "spin_print_frames", "spin_print_static_tol", "spin_print_min_gain",
    "spin_scan_gap_deg", "spin_scan_lookback", "spin_scan_static_exclusion_deg", "spin_scan_holds",
    "spin_scan_lost",
    "verify_geometry", "verify_fitness_margin", "verify_rmse_ratio", "verify_rejected", "verify_jump_deg",
    "refine_repeat_rounds", "refine_repeat_deg", "refine_repeat_m", "silhouette_margin",
    "silhouette_tolerance_px", "silhouette_propagated", "geometric_sigma_m", "anchor_points_lost", "anchor_points",
    "lost_anchor",
    "lost_observable_ratio", "lost_observable_ratio_translation", "coast_window", "coast_break_deg",
    "coast_break_occluded", "coast_rate_from_scans",
    "refine_all_frames", "splat",
)
OWN_GROUPS = ("pgo", "spin")   # TrackerConfig fields that are config groups of their own
TRACKER_KEYS = tuple(f.name for f in dataclasses.fields(TrackerConfig)
                     if f.name not in REFINE_KEYS and f.name not in OWN_GROUPS)


def schema_of(source: type, keys: typing.Iterable[str], name: str) -> type:
    """A mutable dataclass ``name`` with the fields ``keys`` of the dataclass ``source``: the same types
    and defaults (frozen sources, too: Hydra's overrides must be able to set them)."""
    hints = typing.get_type_hints(source)
    wanted = set(keys)
    fields = []
    for f in dataclasses.fields(source):
        if f.name not in wanted:
            continue
        kind = hints[f.name]
        if dataclasses.is_dataclass(kind):   # a nested group (``tracker.propagation``): mutable at every depth
            value = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
            kind = schema_of(kind, [g.name for g in dataclasses.fields(kind)], f"{kind.__name__}Schema")
            default = dataclasses.field(default_factory=lambda kind=kind, value=value: _as_schema(value, kind))
        elif f.default_factory is not dataclasses.MISSING:
            default = dataclasses.field(default_factory=f.default_factory)
        else:
            default = dataclasses.field(default=f.default)
        fields.append((f.name, kind, default))
    missing = wanted - {f[0] for f in fields}
    if missing:
        raise ValueError(f"{source.__name__} has no field {sorted(missing)}")
    return dataclasses.make_dataclass(name, fields)


def _as_schema(value: object, schema: type) -> object:
    """The dataclass instance ``value`` as an instance of its mutable ``schema`` (:func:`schema_of`), nested
    groups too: a field's own default instance (``PoseRefineConfig(levels=(1,))``), not its class's."""
    hints = typing.get_type_hints(schema)
    return schema(**{f.name: _as_schema(getattr(value, f.name), hints[f.name])
                     if dataclasses.is_dataclass(hints[f.name]) else getattr(value, f.name)
                     for f in dataclasses.fields(schema)})


TrackerSchema = schema_of(TrackerConfig, TRACKER_KEYS, "TrackerSchema")
RefineSchema = schema_of(TrackerConfig, REFINE_KEYS, "RefineSchema")
PGOSchema = schema_of(PGOConfig, [f.name for f in dataclasses.fields(PGOConfig)], "PGOSchema")
SpinSchema = schema_of(SpinGraphConfig, [f.name for f in dataclasses.fields(SpinGraphConfig)], "SpinSchema")


def recon_schema(method: str, gaussians: bool, name: str) -> type:
    """The ``recon`` group of one route: ``method``, the TSDF's keys (``TsdfConfig``) at the top,
    ``gaussians`` (``GaussianReconConfig``, the 3DGS route only) and ``texture`` (``TextureConfig``)."""
    hints = typing.get_type_hints(TsdfConfig)
    fields = [("method", str, dataclasses.field(default=method))]
    fields += [(f.name, hints[f.name], dataclasses.field(default=f.default)) for f in dataclasses.fields(TsdfConfig)]
    if gaussians:
        fields.append(("gaussians", GaussianReconConfig, dataclasses.field(default_factory=GaussianReconConfig)))
    fields.append(("texture", TextureConfig, dataclasses.field(default_factory=TextureConfig)))
    return dataclasses.make_dataclass(name, fields)


GaussianReconSchema = recon_schema("gs_tsdf", True, "GaussianReconSchema")
KeyframeReconSchema = recon_schema("keyframe_tsdf", False, "KeyframeReconSchema")


def register_schemas() -> None:
    """Store each group's schema as its ``schema`` option (idempotent)."""
    store = ConfigStore.instance()
    for group, schema in (("tracker", TrackerSchema), ("refine", RefineSchema), ("pgo", PGOSchema),
                          ("spin", SpinSchema)):
        store.store(group=group, name=SCHEMA, node=schema)
    store.store(group="recon", name="gs_tsdf_schema", node=GaussianReconSchema)
    store.store(group="recon", name="keyframe_tsdf_schema", node=KeyframeReconSchema)

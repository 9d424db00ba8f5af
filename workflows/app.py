"""The Hydra application behind ``gtr input=SEQ output=OUT`` (and ``gtr -m ...`` sweeps)."""

from __future__ import annotations

import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from gtr.errors import GtrError
from workflows.pipeline import run_pipeline


def report_error(error: GtrError) -> None:
    """Print one ``gtr: error: <file>: <problem>`` line per problem."""
    for problem in error.problems:
        print(f"gtr: error: {problem}", file=sys.stderr)


@hydra.main(config_path="../conf", config_name="config", version_base=None)
def hydra_main(cfg: DictConfig) -> None:
    out_dir = Path(HydraConfig.get().runtime.output_dir)
    try:
        run_pipeline(cfg, out_dir)
    except GtrError as error:
        report_error(error)
        sys.exit(2)

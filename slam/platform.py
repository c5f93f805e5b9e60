"""The platform model from boat.yaml: what carries the sensors and its surface prior.

boat.yaml keys (all optional; DESIGN.md fixes `base_height_m`):

    platform: water          # water | ground | free (see slam.config.Platform)
    base_height_m: 0.03      # base_link above the waterline (or floor) at rest, m
    surface_prior: {heave_sigma_m: 0.01, tilt_sigma_rad: 0.052}
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

from slam.config import EstimatorConfig, Platform
from tags.yamlio import Fields, load_yaml

__all__ = ["PlatformSettings", "load_platform", "platform_from_fields"]


@dataclass(frozen=True)
class PlatformSettings:
    """The platform keys of boat.yaml.

    Attributes:
        platform: water, ground or free.
        base_height_m: base_link above the surface at rest, m.
        heave_sigma_m: surface prior z sigma, m.
        tilt_sigma_rad: surface prior roll and pitch sigma, rad.
    """

    platform: Platform = Platform.WATER
    base_height_m: float = 0.0
    heave_sigma_m: float = 0.01
    tilt_sigma_rad: float = math.radians(3.0)

    def apply(self, config: EstimatorConfig, platform: Platform | None = None
              ) -> EstimatorConfig:
        """Return `config` with these settings (`platform`, e.g. a CLI flag, overrides)."""
        return replace(config, platform=platform or self.platform,
                       base_height_m=self.base_height_m, heave_sigma_m=self.heave_sigma_m,
                       tilt_sigma_rad=self.tilt_sigma_rad)


def platform_from_fields(fields: Fields) -> PlatformSettings:
    """Read the platform keys from an already loaded boat.yaml.

    Raises:
        ConfigError: naming the file and field.
    """
    default = PlatformSettings()
    prior = fields.sub("surface_prior", {})
    return PlatformSettings(
        platform=Platform(fields.string("platform", default.platform.value,
                                        choices=[p.value for p in Platform])),
        base_height_m=fields.number("base_height_m", default.base_height_m, lo=-10.0, hi=10.0),
        heave_sigma_m=prior.number("heave_sigma_m", default.heave_sigma_m, positive=True),
        tilt_sigma_rad=prior.number("tilt_sigma_rad", default.tilt_sigma_rad, positive=True))


def load_platform(path: str | Path) -> PlatformSettings:
    """Load the platform keys of a boat.yaml (defaults for those absent).

    Raises:
        ConfigError: naming the file and field on any problem.
    """
    return platform_from_fields(Fields(load_yaml(path), path))

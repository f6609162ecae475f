"""The lantern flags shared by the CLIs (``wfs-noise``, ``trade pl``): preset, geometry overrides, f-number, flux.

    add_lantern_arguments(parser)          # --lantern, --mm-diameter-um, ..., --f-number, --flux
    options = lantern_options(args)        # LanternOptions; InputError naming the flag on a bad value
    sensor = make_sensor("pl-dispersed", **options.sensor_kwargs())
"""
from __future__ import annotations

import argparse
from dataclasses import dataclass, field
from typing import Any

from wavedriver_sim.errors import require

from .geometry import PAPER_F_NUMBER, LanternGeometry
from .injection import Injection
from .presets import FLUX_MODES, PAPER_LITERAL, PRESETS, geometry_record, lantern_geometry

ALL = "all"


@dataclass(frozen=True)
class LanternOptions:
    """Parsed lantern flags: presets (one, or several for a trade study), overrides (SI), f-number, flux mode."""

    presets: tuple[str, ...] = (PAPER_LITERAL,)
    overrides: dict[str, float] = field(default_factory=dict)
    f_number: float = PAPER_F_NUMBER
    flux: str = "detected"

    def __post_init__(self) -> None:
        require(len(self.presets) >= 1, "--lantern needs at least one preset")
        require(self.flux in FLUX_MODES, f"--flux must be one of {', '.join(FLUX_MODES)}; got {self.flux!r}")
        Injection(self.f_number)  # InputError naming f_number
        for preset in self.presets:
            lantern_geometry(preset, **self.overrides)  # validate every geometry up front

    @property
    def preset(self) -> str:
        """The single preset (InputError if several were given where one is expected)."""
        require(len(self.presets) == 1, f"--lantern takes one preset here, got {', '.join(self.presets)}")
        return self.presets[0]

    def geometry(self, preset: str | None = None) -> LanternGeometry:
        return lantern_geometry(self.preset if preset is None else preset, **self.overrides)

    def sensor_kwargs(self, preset: str | None = None) -> dict[str, Any]:
        """Keyword arguments of :func:`wavedriver_wfs.lantern.make_sensor` for ``preset`` (default: the one)."""
        preset = self.preset if preset is None else preset
        return {"geometry": self.geometry(preset), "preset": preset, "f_number": self.f_number, "flux": self.flux}

    def record(self, preset: str | None = None) -> dict[str, Any]:
        """JSON: ``lantern`` (preset + geometry), ``f_number``, ``flux``."""
        preset = self.preset if preset is None else preset
        return {"lantern": geometry_record(preset, self.geometry(preset)), "f_number": self.f_number,
                "flux": self.flux}


def add_lantern_arguments(parser: argparse.ArgumentParser | Any, multiple: bool = False,
                          f_number_help: str | None = None) -> None:
    """Add --lantern, the geometry overrides, --f-number and --flux to ``parser`` (or an argument group).

    ``multiple``: --lantern also takes ``all`` or a comma list (default then: every preset).
    """
    if multiple:
        parser.add_argument("--lantern", default=ALL,
                            help=f"lantern preset(s): {', '.join(PRESETS)}, a comma list, or {ALL} (default {ALL})")
    else:
        parser.add_argument("--lantern", default=PAPER_LITERAL, choices=PRESETS,
                            help=f"lantern preset (default {PAPER_LITERAL})")
    parser.add_argument("--mm-diameter-um", type=float, default=None,
                        help="override: multimode-end diameter, um (sets the taper factor)")
    parser.add_argument("--taper-factor", type=float, default=None,
                        help="override: taper factor SM end / MM end (paper-literal 7.14)")
    parser.add_argument("--mm-na", type=float, default=None,
                        help="override: multimode-end NA, cladding vs jacket (sets --n-jacket)")
    parser.add_argument("--n-core", type=float, default=None, help="override: SM core index (1.4631)")
    parser.add_argument("--n-cladding", type=float, default=None, help="override: cladding index (1.4584)")
    parser.add_argument("--n-jacket", type=float, default=None, help="override: jacket index (1.4530)")
    parser.add_argument("--taper-length-mm", type=float, default=None, help="override: taper length, mm (10)")
    parser.add_argument("--f-number", type=float, default=PAPER_F_NUMBER,
                        help=f_number_help or f"injection f-number onto the MM end (default {PAPER_F_NUMBER:g})")
    parser.add_argument("--flux", choices=FLUX_MODES, default="detected",
                        help="detected: port fluxes after the lantern's loss (physical, default); incident: each "
                             "wavelength image normalised to its share of the photons entering the lantern (paper)")


def parse_presets(text: str) -> tuple[str, ...]:
    """``all`` or a comma list of presets -> tuple; InputError naming --lantern."""
    if text.strip() == ALL:
        return PRESETS
    names = tuple(dict.fromkeys(x.strip() for x in text.split(",") if x.strip()))
    require(names and all(n in PRESETS for n in names),
            f"--lantern must be {ALL} or a comma list of {', '.join(PRESETS)}; got {text!r}")
    return names


def lantern_options(args: argparse.Namespace) -> LanternOptions:
    """The :class:`LanternOptions` of parsed flags (added by :func:`add_lantern_arguments`)."""
    um, mm = 1e-6, 1e-3
    raw = {"multimode_diameter": (args.mm_diameter_um, um), "taper_factor": (args.taper_factor, 1.0),
           "multimode_na": (args.mm_na, 1.0), "n_core": (args.n_core, 1.0), "n_cladding": (args.n_cladding, 1.0),
           "n_jacket": (args.n_jacket, 1.0), "taper_length": (args.taper_length_mm, mm)}
    overrides = {k: v * scale for k, (v, scale) in raw.items() if v is not None}
    require(args.f_number is not None and args.f_number > 0, f"--f-number must be > 0, got {args.f_number}")
    return LanternOptions(parse_presets(args.lantern), overrides, float(args.f_number), args.flux)

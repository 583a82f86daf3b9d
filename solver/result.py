"""What :func:`solver.simulate` returns: a result object that says what happened."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd
import xarray as xr

from solver.scene import Scene

# Every scalar metric a run reports, with its unit and meaning (datasets copy these into attrs).
METRICS: dict[str, tuple[str, str]] = {
    "shots": ("1", "shots emitted by the nozzle"),
    "plate_impacts": ("1", "shot-plate impacts, all (a resting contact counts once)"),
    "first_impacts": ("1", "shots that reached the plate at least once"),
    "never_reached": ("1", "shots that left the scene without touching the plate"),
    "resting_contacts": ("1", "impacts that ended in a shot resting on the plate"),
    "shot_collisions": ("1", "shot-shot collisions"),
    "incident_energy_J": ("J", "kinetic energy 1/2 m |v|^2 of the shots at their plate impacts, "
                               "summed over every impact"),
    "absorbed_energy_J": ("J", "energy the plate absorbs, 1/2 m v_z^2 (1 - C_r^2) an impact "
                               "(all of it at a resting contact), total"),
    "incident_energy_per_impact_J": ("J", "mean kinetic energy of a shot at a plate impact"),
    "absorbed_energy_per_shot_J": ("J", "energy the plate absorbs per emitted shot"),
    "first_impact_velocity_m_s": ("m/s", "mean normal velocity of first impacts"),
    "impact_velocity_m_s": ("m/s", "mean normal velocity of all plate impacts"),
    "impact_velocity_max_m_s": ("m/s", "largest normal impact velocity"),
    "impact_spread_mm": ("mm", "standard deviation of the first-impact position x"),
    "collision_height_mm": ("mm", "mean height of shot-shot collisions above the plate"),
    # outputs.dents only (solver/surface.py): over the plate impacts, NaN without any
    "dent_diameter_mm": ("mm", "mean dent diameter of the plate impacts"),
    "dent_p10_mm": ("mm", "10th percentile of the dent diameters"),
    "dent_p90_mm": ("mm", "90th percentile of the dent diameters"),
    # outputs.coverage only (solver/coverage.py), at the jet's emission rate; NaN without dents
    "coverage_time_98_s": ("s", "exposure to 98 % coverage (SAE J2277's 100 %) at the jet's "
                                "centre, over the disk within the nozzle's radius"),
    "coverage_rate_cm2_s": ("cm2/s", "area brought to 98 % coverage per second when the dose "
                                     "is spread evenly: the dent area rate over ln 50"),
    "coverage_uniformity": ("ratio", "dent area rate at the half-dose radius over that at the "
                                 "centre (98 % time at the centre over that at r_50)"),
    # path.traverse_speed_mm_s only (solver/raster.py): the panel after the raster's passes
    "panel_coverage_min": ("fraction", "least coverage over the panel after the passes"),
    "panel_coverage_mean": ("fraction", "mean coverage over the panel after the passes"),
    "panel_passes_98": ("passes", "passes of the raster that bring every place of the panel to "
                                  "98 %"),
    "panel_time_s": ("s", "time the nozzle takes for the raster's passes"),
    # outputs.impact_maps only, over the plate impacts
    "impact_angle_deg": ("deg", "mean angle of the incoming velocity to the plate's normal"),
    "impact_angle_p90_deg": ("deg", "90th percentile of the impact angle"),
    "simulated_time_s": ("s", "simulated time until the last shot left"),
    "steps": ("1", "time steps taken"),
    "shot_steps": ("1", "shot-steps integrated (shots in flight summed over steps)"),
}

# One short human name per metric, used with its unit wherever a person reads it (figures,
# tables, sentences: doe/labels.py); METRICS' long name is its definition.
LABELS: dict[str, str] = {
    "shots": "shots emitted",
    "plate_impacts": "plate impacts",
    "first_impacts": "shots reaching the plate",
    "never_reached": "shots never reaching the plate",
    "resting_contacts": "resting contacts",
    "shot_collisions": "shot-shot collisions",
    "incident_energy_J": "incident energy",
    "absorbed_energy_J": "absorbed energy",
    "incident_energy_per_impact_J": "incident energy per impact",
    "absorbed_energy_per_shot_J": "absorbed energy per shot",
    "first_impact_velocity_m_s": "first-impact velocity",
    "impact_velocity_m_s": "impact velocity",
    "impact_velocity_max_m_s": "largest impact velocity",
    "impact_spread_mm": "impact spread",
    "collision_height_mm": "collision height",
    "dent_diameter_mm": "dent diameter",
    "dent_p10_mm": "dent diameter, 10th percentile",
    "dent_p90_mm": "dent diameter, 90th percentile",
    "coverage_time_98_s": "time to 98 % coverage at the centre",
    "coverage_rate_cm2_s": "area brought to 98 % coverage per second",
    "coverage_uniformity": "coverage uniformity",
    "panel_coverage_min": "least panel coverage",
    "panel_coverage_mean": "mean panel coverage",
    "panel_passes_98": "passes to 98 % over the panel",
    "panel_time_s": "raster time",
    "impact_angle_deg": "impact angle",
    "impact_angle_p90_deg": "impact angle, 90th percentile",
    "simulated_time_s": "simulated time",
    "steps": "time steps",
    "shot_steps": "shot-steps",
}

# Means over events a run may not have (no impacts, no collisions): NaN there is an honest
# "undefined", not a failure; any other non-finite metric is one.
UNDEFINED_WHEN_EMPTY = frozenset({"first_impact_velocity_m_s", "impact_velocity_m_s",
                                  "impact_spread_mm", "collision_height_mm",
                                  "dent_diameter_mm", "dent_p10_mm", "dent_p90_mm",
                                  "coverage_time_98_s", "coverage_rate_cm2_s",
                                  "coverage_uniformity", "impact_angle_deg",
                                  "impact_angle_p90_deg", "panel_passes_98"})

# The size-class table of a run with mixed sizes (SimulationResult.size_classes): column -> (unit,
# meaning), a row per class; the means are NaN in a class with no impacts.
SIZE_CLASS_COLUMNS: dict[str, tuple[str, str]] = {
    "diameter_mm": ("mm", "the class's shot diameter"),
    "mass_fraction": ("1", "the class's share of the shot mass asked for (shot.diameter_mm)"),
    "shots": ("1", "shots of the class emitted"),
    "plate_impacts": ("1", "the class's plate impacts"),
    "first_impacts": ("1", "shots of the class that reached the plate"),
    "never_reached": ("1", "shots of the class that left without touching the plate"),
    "incident_energy_J": ("J", "kinetic energy of the class's shots as they hit the plate"),
    "absorbed_energy_J": ("J", "energy the plate absorbed from the class's impacts"),
    "absorbed_energy_per_shot_J": ("J", "absorbed energy per emitted shot of the class"),
    "first_impact_velocity_m_s": ("m/s", "the class's mean normal velocity of first impacts"),
    "impact_velocity_m_s": ("m/s", "the class's mean normal velocity of all impacts"),
}

# Histograms a run reports: name -> (quantity, unit of the bins, weight).
HISTOGRAMS: dict[str, tuple[str, str, str]] = {
    "impact_x": ("plate impact position x", "mm", "impacts"),
    "impact_velocity": ("normal impact velocity", "m/s", "impacts"),
    "incident_energy_x": ("incident kinetic energy of plate impacts by position x", "mm", "J"),
    "absorbed_energy_x": ("energy absorbed by the plate by position x", "mm", "J"),
    "collision_x": ("shot-shot collision position x", "mm", "collisions"),
    "collision_z": ("shot-shot collision height z", "mm", "collisions"),
    "collision_vz": ("axial velocity of colliding shots", "m/s", "shots"),
}
# Histograms computed after the run from the ones above or the impact table (not kernel rows)
DERIVED_HISTOGRAMS: dict[str, tuple[str, str, str]] = {
    "dent_diameter": ("dent diameter (outputs.dents)", "mm", "impacts"),
    "impact_angle": ("impact angle to the plate's normal (outputs.impact_maps)", "deg",
                     "impacts"),
}


@dataclass(slots=True)
class Histogram:
    """Counts (or summed weights) over bins; ``edges`` has one more entry than ``counts``. (Not
    frozen, as its arrays are not: a frozen dataclass's fields cost its init 4x, and a run
    makes seven of these.)"""

    name: str
    edges: np.ndarray
    counts: np.ndarray
    quantity: str
    units: str
    weight: str

    @property
    def centres(self) -> np.ndarray:
        return 0.5 * (self.edges[1:] + self.edges[:-1])


@dataclass
class SimulationResult:
    """One scene's outcome, in the manner of scipy's OdeResult.

    ``status`` is ``"success"`` when every shot left the scene, ``"max_time"`` when the time limit
    stopped the run first; ``message`` says why in words.
    """

    status: str
    message: str
    scene: Scene
    metrics: dict[str, float]
    histograms: dict[str, Histogram]
    impacts: pd.DataFrame | None = None
    collisions: pd.DataFrame | None = None
    trajectories: pd.DataFrame | None = None
    size_classes: pd.DataFrame | None = None  # mixed sizes: SIZE_CLASS_COLUMNS per class
    # outputs.coverage / impact_maps (solver/coverage.py): "radial" over r, "plane" over (x, y);
    # with a path (solver/raster.py), "panel" over the panel's (x, y)
    maps: dict[str, xr.Dataset] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)

    @property
    def success(self) -> bool:
        return self.status == "success"

    def summary(self) -> str:
        m = self.metrics
        lines = [
            f"status: {self.status} ({self.message})",
            f"shots {m['shots']:.0f}, plate impacts {m['plate_impacts']:.0f} "
            f"(first {m['first_impacts']:.0f}, resting {m['resting_contacts']:.0f}), "
            f"never reached {m['never_reached']:.0f}, shot-shot collisions "
            f"{m['shot_collisions']:.0f}",
            f"energy at the plate: incident {m['incident_energy_J'] * 1e3:.4g} mJ, absorbed "
            f"{m['absorbed_energy_J'] * 1e3:.4g} mJ; mean first-impact normal velocity "
            f"{m['first_impact_velocity_m_s']:.4g} m/s",
            "timings: " + ", ".join(f"{k} {v * 1e3:.1f} ms" for k, v in self.timings.items()),
        ]
        lines += [f"warning: {w}" for w in self.warnings]
        return "\n".join(lines)

"""The simulator's settings: the LiDAR and the density of the world around it."""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np


@dataclass(frozen=True)
class Clutter:
    """What a real street has that a LiDAR sees as upright and pedestrian-sized: unlabelled hard negatives.

    Each density is a mean count per 100 m of each kerb (sim_world._clutter draws a Poisson number of them
    at uniform places); a row (bollards, a fence, a hedge, a terrace, a bicycle rack) counts as one. All
    zero, the default, draws nothing: the world and every later random draw stay those without clutter.
    """

    poles_per_100m: float = 0.0  # bare poles 0.06-0.4 m across, 1-9 m tall, on the kerb strip
    sign_posts_per_100m: float = 0.0  # thin posts 2-3.2 m with one or two plates at the top
    bollard_rows_per_100m: float = 0.0  # rows of 2-8 bollards 0.12-0.3 m across, 0.6-1.2 m tall
    hydrants_per_100m: float = 0.0  # 0.5-0.8 m bodies with side nozzles
    bins_per_100m: float = 0.0  # litter and wheelie bins 0.8-1.25 m tall, alone or in pairs
    trees_per_100m: float = 0.0  # trunks 0.15-0.5 m across under canopies that start at 1.5-3.5 m
    hedges_per_100m: float = 0.0  # 2-15 m of leaves 0.6-1.8 m tall at the back of the sidewalk, scattering
    bushes_per_100m: float = 0.0  # clumps of 2-6 leaf boxes 0.3-1.2 m across
    fences_per_100m: float = 0.0  # 4-20 m of posts and rails, with whole sections missing
    bicycle_racks_per_100m: float = 0.0  # 1-6 parked bicycles side by side, no rider (not cyclists)
    motorcycles_per_100m: float = 0.0  # parked motorcycles and scooters 1.7-2.3 m long
    terraces_per_100m: float = 0.0  # café tables and chairs, sometimes a parasol, before a building
    canopies_per_100m: float = 0.0  # tree crowns 1-6.5 m up that rays see through (sparse returns inside)
    shrubs_per_100m: float = 0.0  # see-through shrubs 0.5-2.5 m tall at the back of the sidewalk
    ego_return_share: float = 0.0  # share of the rays that meet the ego's body (and mirrors) that return

    def __post_init__(self) -> None:
        for f in fields(self):
            if getattr(self, f.name) < 0:
                raise ValueError(f"{f.name} must not be negative, got {getattr(self, f.name)}")
        if self.ego_return_share > 1:
            raise ValueError(f"ego_return_share must lie in [0, 1], got {self.ego_return_share}")

    @property
    def any(self) -> bool:
        return any(getattr(self, f.name) > 0 for f in fields(self))


# The named worlds: "validation" is the world every figure of the project is measured in (no clutter);
# "clutter" adds the street's hard negatives at the densities of a busy city street, chosen by eye, not
# fitted to any count (docs/architecture.md, "The clutter world"). `lef train --world` draws its training
# sequences in one, `lef eval --world` and `lef simulate --world` score and write in one.
WORLDS: dict[str, Clutter] = {
    "validation": Clutter(),
    "clutter": Clutter(poles_per_100m=5.0, sign_posts_per_100m=4.0, bollard_rows_per_100m=1.5,
                       hydrants_per_100m=1.0, bins_per_100m=2.5, trees_per_100m=4.0, hedges_per_100m=2.0,
                       bushes_per_100m=3.0, fences_per_100m=1.5, bicycle_racks_per_100m=2.0,
                       motorcycles_per_100m=1.0, terraces_per_100m=0.8, ego_return_share=0.5),
    # the foliage the real frames' phantom pedestrians sit on (docs/real_sweeps.md): crowns and shrubs that
    # rays see into, returning sparse points spread through them
    "foliage": Clutter(canopies_per_100m=6.0, shrubs_per_100m=4.0),
}


def world_clutter(name: str) -> Clutter:
    """The clutter of a named world; ValueError naming the known ones."""
    if name not in WORLDS:
        raise ValueError(f"unknown world {name!r}; one of {sorted(WORLDS)}")
    return WORLDS[name]


@dataclass(frozen=True)
class SimConfig:
    """LiDAR and world of the simulator. Densities are means; the counts are Poisson or exponential draws."""

    beams: int = 64  # beams spread uniformly over [elevation_min_deg, elevation_max_deg]
    elevation_max_deg: float = 2.4
    elevation_min_deg: float = -17.6
    elevations_deg: tuple[float, ...] | None = None  # an explicit beam pattern; overrides the three above
    azimuth_steps: int = 2000  # rays per beam and sweep
    max_range: float = 75.0  # metres from the sensor; farther surfaces give no return
    sensor_height: float = 2.0  # LiDAR above the ground; vehicle-frame origin is on the ground below it
    range_noise: float = 0.02  # metres, Gaussian std
    beam_dropout: float = 0.05  # probability a return is lost
    # the ground tilted against the sensor by a roll and a pitch drawn per sequence from +-max_tilt_deg
    # (a crowned or sloped road, a car that rolls or pitches); the world's objects stand on it
    max_tilt_deg: float = 0.0
    frame_rate: float = 10.0  # Hz
    parked_per_100m: float = 8.0  # parked vehicles per 100 m of road, both kerbs together
    # the share of kerbs lined bumper to bumper instead (gaps of 0.8-2.5 m), as on city streets: the
    # labelled Argoverse 2 sweep has 8 cars in 40 m along one kerb; 0 (the validation world) draws nothing
    parked_row_share: float = 0.0
    vehicles_per_100m: float = 2.5  # moving vehicles per 100 m of each traffic lane
    large_share: float = 0.35  # share of vehicles longer than 7 m (trucks, buses, trailers)
    cyclists_per_100m: float = 2.0  # both bike lanes together
    pedestrians_per_100m: float = 12.0  # both sidewalks together
    intersection_probability: float = 0.8  # chance a straight piece of road has a crossing street
    turns_per_intersection: float = 1.5  # vehicles turning from the cross street onto the road
    crossing_pedestrians: float = 2.0  # pedestrians walking across the road at each intersection
    building_fill: float = 0.7  # share of the road side lined with buildings (the rest: walls, bushes)
    poles_per_100m: float = 7.0  # poles, lamps and trees per 100 m of each kerb
    clutter: Clutter = field(default_factory=Clutter)  # the street's hard negatives (WORLDS)
    # the sensor's intensity response: every return's intensity in [0, 1] raised to this power. Real
    # sensors scale it apart: the median return reads 0.25-0.30 on the KITTI frames, about 0.045 on the
    # nuScenes and Argoverse 2 sweeps, 0.13 here (1: the simulator's own; training draws it per sequence)
    intensity_gamma: float = 1.0

    def __post_init__(self) -> None:
        if not 0 <= self.max_tilt_deg <= 10:
            raise ValueError(f"max_tilt_deg must lie in [0, 10], got {self.max_tilt_deg}")
        if not 0 <= self.parked_row_share <= 1:
            raise ValueError(f"parked_row_share must lie in [0, 1], got {self.parked_row_share}")
        if not 0 < self.intensity_gamma < 100:
            raise ValueError(f"intensity_gamma must lie in (0, 100), got {self.intensity_gamma}")
        if not 0 <= self.beam_dropout < 1:
            raise ValueError(f"beam_dropout must lie in [0, 1), got {self.beam_dropout}")
        for name in ("max_range", "sensor_height", "frame_rate"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if self.azimuth_steps < 1 or len(self.beam_elevations_deg()) < 1:
            raise ValueError(f"need at least one beam and one azimuth step, got {self.beams} beams, "
                             f"{self.azimuth_steps} steps")

    def beam_elevations_deg(self) -> np.ndarray:
        """(B,) beam elevations in degrees, top beam first."""
        if self.elevations_deg is not None:
            return np.asarray(self.elevations_deg, dtype=np.float64)
        return np.linspace(self.elevation_max_deg, self.elevation_min_deg, self.beams)


# Real sensors' beam patterns (elevation in degrees, top beam first), as their makers publish them
# (rounded to 0.01 degree; the two HDL-64E blocks are taken as evenly spaced), with a typical rate of
# azimuth steps at 10 Hz and mounting height on a car. `lef sim-vs-real` compares a real sweep with the
# preset of its sensor.
_VLP32C = (15.0, 10.33, 7.0, 4.67, 3.33, 2.33, 1.67, 1.33, 1.0, 0.67, 0.33, 0.0, -0.33, -0.67, -1.0, -1.33,
           -1.67, -2.0, -2.33, -2.67, -3.0, -3.33, -3.67, -4.0, -4.67, -5.33, -6.15, -7.25, -8.84, -11.31,
           -15.64, -25.0)
SENSOR_PRESETS: dict[str, dict] = {
    "hdl64e": {"elevations_deg": tuple(np.round(np.r_[np.linspace(2.0, -8.33, 32),
                                                       np.linspace(-8.83, -24.33, 32)], 2).tolist()),
               "azimuth_steps": 2000, "sensor_height": 1.73, "max_range": 120.0},  # KITTI
    "vlp32c": {"elevations_deg": _VLP32C, "azimuth_steps": 1800, "sensor_height": 1.9, "max_range": 200.0},
    "hdl32e": {"elevations_deg": tuple(np.round(np.linspace(10.67, -30.67, 32), 2).tolist()),
               "azimuth_steps": 1080, "sensor_height": 1.84, "max_range": 100.0},  # nuScenes
    "os1_64": {"elevations_deg": tuple(np.round(np.linspace(16.6, -16.6, 64), 2).tolist()),
               "azimuth_steps": 1024, "sensor_height": 1.8, "max_range": 120.0},
    "os1_128": {"elevations_deg": tuple(np.round(np.linspace(22.5, -22.5, 128), 2).tolist()),
                "azimuth_steps": 1024, "sensor_height": 1.8, "max_range": 120.0},
}
# Argoverse 2: two VLP-32C stacked on the roof, read as one sweep; the second taken 0.17 degrees lower
# (half the finest spacing) so that the two do not cast the same rays (the real offset is not modelled)
SENSOR_PRESETS["av2_2x_vlp32c"] = {**SENSOR_PRESETS["vlp32c"], "elevations_deg": tuple(
    sorted((*_VLP32C, *(round(e - 0.17, 2) for e in _VLP32C)), reverse=True))}


# Real cars roll and pitch and real roads are crowned (about 2 %) and sloped: on the labelled AV2 sweep the
# road under the parked cars 10.5 m to the side lies 0.3 m below the road under the car (1.6 degrees), so
# every preset tilts its ground by up to 1.5 degrees a sequence.
for _preset in SENSOR_PRESETS.values():
    _preset["max_tilt_deg"] = 1.5
# The simulator's own 64-beam sensor (SimConfig's defaults, flat ground) as a preset, so that a training mix
# can keep it: `lef train --sensors sim64,sim64,hdl64e` draws it for two sequences in three.
_OWN = SimConfig()
SENSOR_PRESETS["sim64"] = {"elevations_deg": tuple(_OWN.beam_elevations_deg().tolist()),
                           "azimuth_steps": _OWN.azimuth_steps, "sensor_height": _OWN.sensor_height,
                           "max_range": _OWN.max_range, "max_tilt_deg": _OWN.max_tilt_deg}


def sensor_preset(name: str, **overrides) -> SimConfig:
    """The simulator with a real sensor's beams, azimuth steps, mounting height and range."""
    if name not in SENSOR_PRESETS:
        raise ValueError(f"unknown sensor preset {name!r}; one of {sorted(SENSOR_PRESETS)}")
    return SimConfig(**{**SENSOR_PRESETS[name], **overrides})

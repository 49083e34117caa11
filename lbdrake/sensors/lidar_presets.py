"""Beam tables and timing of real lidars.

Elevations are listed in firing order (the order the lasers fire within one column); the
``ring`` of a point is the rank of its beam's elevation, 0 the lowest, as Velodyne drivers
publish it. Sources are the seeds (../shared/seeds, via DESIGN.md) unless a field says datasheet.
"""

import dataclasses as dc

import numpy as np


@dc.dataclass(frozen=True)
class LidarPreset:
    name: str
    elevations_deg: tuple  # beam elevations in firing order
    azimuth_step_deg: float  # horizontal resolution at rotation_rate_hz
    rotation_rate_hz: float  # revolutions (or frames, solid state) per second
    horizontal_fov_deg: float  # 360 for spinning lidars
    min_range_m: float
    max_range_m: float
    range_sigma_m: float  # 1-sigma range noise (the datasheet's accuracy figure)
    laser_firing_dt_s: float  # time between consecutive lasers of one column
    spinning: bool = True
    # Reflectivity at which max_range_m is specified: the detection threshold (50 % return
    # probability) sits at that reflectivity at normal incidence and max range.
    max_range_reflectivity: float = 0.1
    source: str = ""

    @property
    def channels(self) -> int:
        return len(self.elevations_deg)

    @property
    def columns(self) -> int:
        return int(round(self.horizontal_fov_deg / self.azimuth_step_deg))


def _vlp16_firing_order() -> tuple:
    # Laser IDs 0..15 fire in order at -15, +1, -13, +3, ..., -1, +15 deg.
    return tuple(float(e) for pair in zip(range(-15, 0, 2), range(1, 16, 2)) for e in pair)


def _pandar40() -> tuple:
    # -16..+7 deg: 1 deg steps below -6 and above +2, 1/3 deg between (seed 001 table 4.1:
    # FOV -16 to 7, vertical resolution 0.33 to 1 deg, nonlinear). Listed top to bottom, the
    # order Hesai numbers its channels.
    upper = [7.0, 6.0, 5.0, 4.0, 3.0]
    middle = [round(2.0 - k / 3.0, 2) for k in range(24)]  # 2.0 .. -5.67
    lower = [float(e) for e in range(-6, -17, -1)]  # -6 .. -16
    return tuple(upper + middle + lower)


PRESETS = {
    "VLP-16": LidarPreset(
        name="VLP-16",
        elevations_deg=_vlp16_firing_order(),
        azimuth_step_deg=0.2,
        rotation_rate_hz=10.0,
        horizontal_fov_deg=360.0,
        min_range_m=0.5,
        max_range_m=100.0,
        range_sigma_m=0.03,
        laser_firing_dt_s=2.304e-6,
        source="seed 003 table 3 (16 channels, 100 m); DESIGN presets (-15..+15 every 2 deg, "
        "laser order -15,+1,-13,+3,..., 0.2 deg at 10 Hz, +-3 cm); firing interval and "
        "0.5 m minimum range: datasheet",
    ),
    "Helios-16": LidarPreset(
        name="Helios-16",
        elevations_deg=tuple(float(e) for e in range(-15, 16, 2)),
        azimuth_step_deg=0.2,
        rotation_rate_hz=10.0,
        horizontal_fov_deg=360.0,
        min_range_m=0.2,
        max_range_m=150.0,
        range_sigma_m=0.02,
        laser_firing_dt_s=1.0e-6,
        source="seed 000 §4.2.1 (16 beams, -15..+15 deg, 360 deg); resolution, range and accuracy: datasheet",
    ),
    "Pandar40": LidarPreset(
        name="Pandar40",
        elevations_deg=_pandar40(),
        azimuth_step_deg=0.4,
        rotation_rate_hz=20.0,
        horizontal_fov_deg=360.0,
        min_range_m=0.3,
        max_range_m=200.0,
        range_sigma_m=0.02,
        laser_firing_dt_s=1.3e-6,
        source="seed 001 table 4.1 (40 channels, 0.3-200 m, +-2 cm, 0.4 deg, -16..+7 deg, "
        "0.33-1 deg nonlinear); per-channel split as the datasheet's",
    ),
    "Pandar20B": LidarPreset(
        name="Pandar20B",
        elevations_deg=(
            3.0,
            2.0,
            1.33,
            1.0,
            0.67,
            0.33,
            0.0,
            -0.33,
            -0.67,
            -1.0,
            -1.33,
            -2.0,
            -3.0,
            -4.0,
            -5.0,
            -6.0,
            -8.0,
            -10.0,
            -14.0,
            -19.0,
        ),
        azimuth_step_deg=0.4,
        rotation_rate_hz=20.0,
        horizontal_fov_deg=360.0,
        min_range_m=0.3,
        max_range_m=200.0,
        range_sigma_m=0.02,
        laser_firing_dt_s=2.6e-6,
        source="seed 001 table 4.1 (20 channels, 0.3-200 m, +-2 cm, 0.4 deg, -19..+3 deg, "
        "0.33-5 deg nonlinear); the per-channel table is reconstructed to that span and "
        "spacing (the seeds do not list it)",
    ),
    "Livox-HAP": LidarPreset(
        name="Livox-HAP",
        elevations_deg=tuple(float(e) for e in np.round(np.arange(-12.5, 12.5 + 1e-9, 25.0 / 108), 4)),
        azimuth_step_deg=0.18,
        rotation_rate_hz=10.0,
        horizontal_fov_deg=120.0,
        min_range_m=0.5,
        max_range_m=150.0,
        range_sigma_m=0.02,
        laser_firing_dt_s=0.0,
        spinning=False,
        source="seed 002 table 3 (120 x 25 deg, 0.18 x 0.23 deg, 10 Hz, <2 cm, 150 m @ 10 %); "
        "modelled as a regular grid swept column by column over the frame (the real "
        "non-repetitive pattern is not in the seeds)",
    ),
}

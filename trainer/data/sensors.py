"""Simulated IMU readings and N-pose calibration: the trainer's name for :mod:`sparsepose.core.sensors`.

The simulation moved to the core so that the host (``verify --raw-sensors``), which must not import
the trainer, shares it; the trainer keeps importing it from here.
"""

from __future__ import annotations

from sparsepose.core.sensors import (
    PAPER_MEASURED_NOISE,
    Z_AXIS,
    NoiseModel,
    apply_noise,
    calibrate_mounts,
    npose_mean,
    random_mounts,
    sensor_to_segment,
    simulate,
    simulate_raw,
)

__all__ = [
    "PAPER_MEASURED_NOISE",
    "Z_AXIS",
    "NoiseModel",
    "apply_noise",
    "calibrate_mounts",
    "npose_mean",
    "random_mounts",
    "sensor_to_segment",
    "simulate",
    "simulate_raw",
]

"""The sensor rig of the synthetic car: nuScenes' real calibration (vehicle n015, scene-0061) and timing.

Translations are metres in the ego frame (x forward, y left, z up, origin at the rear axle on the ground);
rotations are (w, x, y, z) sensor-to-ego quaternions; intrinsics are for 1600x900 images.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

IMAGE_WIDTH = 1600
IMAGE_HEIGHT = 900


@dataclass(frozen=True)
class SensorSpec:
    channel: str
    modality: str
    translation: tuple[float, float, float]
    rotation: tuple[float, float, float, float]
    intrinsic: tuple[tuple[float, float, float], ...] | None = None
    # Camera exposure time relative to the lidar sweep it belongs to, microseconds (real nuScenes: the cameras fire
    # as the lidar beam sweeps past them, so each camera's ego pose differs from the lidar's by a few ms).
    time_offset_us: int = 0

    @property
    def token(self) -> str:
        import hashlib

        return hashlib.md5(f"sensor:{self.channel}".encode()).hexdigest()

    @property
    def K(self) -> np.ndarray:
        return np.array(self.intrinsic, dtype=np.float64)


LIDAR_SPEC = SensorSpec(
    "LIDAR_TOP",
    "lidar",
    (0.943713, 0.0, 1.84023),
    (0.7077955119163518, -0.006492242056004365, 0.010646214713995808, -0.7063073142877817),
)

CAMERA_SPECS: tuple[SensorSpec, ...] = (
    SensorSpec("CAM_FRONT", "camera", (1.70079118954, 0.0159456324149, 1.51095763913), (0.4998015430569128, -0.5030316162024876, 0.4997798114386805, -0.49737083824542755), ((1266.417203046554, 0.0, 816.2670197447984), (0.0, 1266.417203046554, 491.50706579294757), (0.0, 0.0, 1.0)), -35491),
    SensorSpec("CAM_FRONT_RIGHT", "camera", (1.5508477543, -0.493404796419, 1.49574800619), (0.2060347966337182, -0.2026940577919598, 0.6824507824531167, -0.6713610884174485), ((1260.8474446004698, 0.0, 807.968244525554), (0.0, 1260.8474446004698, 495.3344268742088), (0.0, 0.0, 1.0)), -27612),
    SensorSpec("CAM_FRONT_LEFT", "camera", (1.52387798135, 0.494631336551, 1.50932822144), (0.6757265034669446, -0.6736266522251881, 0.21214015046209478, -0.21122827103904068), ((1272.5979470598488, 0.0, 826.6154927353808), (0.0, 1272.5979470598488, 479.75165386361925), (0.0, 0.0, 1.0)), -43107),
    SensorSpec("CAM_BACK", "camera", (0.0283260309358, 0.00345136761476, 1.57910346144), (0.5037872666382278, -0.49740249788611096, -0.4941850223835201, 0.5045496097725578), ((809.2209905677063, 0.0, 829.2196003259838), (0.0, 809.2209905677063, 481.77842384512485), (0.0, 0.0, 1.0)), -10426),
    SensorSpec("CAM_BACK_LEFT", "camera", (1.03569100218, 0.484795032713, 1.59097014818), (0.6924185592174665, -0.7031619420114925, -0.11648342771943819, 0.11203317912370753), ((1256.7414812095406, 0.0, 792.1125740759628), (0.0, 1256.7414812095406, 492.7757465151356), (0.0, 0.0, 1.0)), -528),
    SensorSpec("CAM_BACK_RIGHT", "camera", (1.0148780988, -0.480568219723, 1.56239545128), (0.12280980120078765, -0.132400842670559, -0.7004305821388234, 0.690496031265798), ((1259.5137405846733, 0.0, 807.2529053838625), (0.0, 1259.5137405846733, 501.19579884916527), (0.0, 0.0, 1.0)), -20058),
)  # fmt: skip

# The ego car's roof under the lidar, ego frame: the lowest five or six rings hit it at under 1 m, as in real
# nuScenes sweeps (ring 3's median range is 0.9 m there, ring 6's already the ground at 4.5 m). Only the roof is
# modelled, so that no camera looks at the car's own body.
EGO_BODY_CENTER = (0.95, 0.0, 0.8)
EGO_BODY_SIZE_LWH = (1.0, 1.2, 1.6)

# HDL-32E: 32 lasers from +10.67 to -30.67 degrees, 1,084 firings per revolution at 20 Hz.
LIDAR_RINGS = 32
LIDAR_ELEVATION_DEG = tuple(float(v) for v in np.linspace(-30.67, 10.67, LIDAR_RINGS))  # ring 0 lowest, as nuScenes
LIDAR_COLUMNS = 1084
LIDAR_MAX_RANGE = 100.0
LIDAR_RATE_HZ = 20
KEYFRAME_RATE_HZ = 2

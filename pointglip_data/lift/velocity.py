"""Velocity from an earlier lidar sweep: displacement of the object's cluster centroid over the sweeps' time lag.

The earlier sweep is moved into the keyframe's lidar frame through both ego poses (motion compensation), so static
points coincide and a cluster's shift is its own motion. Where no earlier sweep exists, or no earlier cluster of a
similar size lies within reach (max_speed x lag), or the shift implies more than max_speed, the velocity is [0, 0].
The earlier clusters are whole objects while the keyframe's are what a 2D box shows, so a partly seen object's
velocity is biased by the part it misses (documented in docs/lift.md).
"""

from __future__ import annotations

import numpy as np

from pointglip_data.geometry.clustering import voxel_connected_components
from pointglip_data.geometry.segments import group_reduce
from pointglip_data.lift.config import LiftConfig


def centroid_velocity(
    earlier_ego: np.ndarray,
    lag_s: float,
    cluster_xy: np.ndarray,
    num_points: np.ndarray,
    size_wlh: np.ndarray,
    config: LiftConfig,
    voxel_size: float = 0.5,
) -> np.ndarray:
    """Velocity (D, 2), ego axes, m/s, of D objects with bird's-eye centroids cluster_xy (D, 2) (NaN: no points),
    from the earlier sweep's non-ground points earlier_ego (M, 3) taken lag_s seconds before the keyframe.

    The earlier cloud is clustered once (voxel connected components at `voxel_size`); per object, the clusters
    with at least 30% of its point count whose centroid lies within max_speed x lag + half the box diagonal of
    its centroid compete, and the nearest wins.
    """
    D = len(cluster_xy)
    out = np.zeros((D, 2))
    live = np.flatnonzero(np.isfinite(cluster_xy).all(axis=1) & (num_points > 0))
    if len(live) == 0 or len(earlier_ego) == 0 or lag_s <= 0:
        return out
    labels, n = voxel_connected_components(earlier_ego, voxel_size)
    count = np.bincount(labels, minlength=n)
    centroid = group_reduce(earlier_ego[:, :2], labels, n, "mean")  # (C, 2)
    reach = config.max_speed * lag_s + 0.5 * np.hypot(size_wlh[live, 0], size_wlh[live, 1])
    dist = np.hypot(*(centroid[None, :, :] - cluster_xy[live, None, :]).transpose(2, 0, 1))  # (L, C)
    eligible = (dist <= reach[:, None]) & (
        count[None, :] >= np.maximum(config.min_cluster_points, 0.3 * num_points[live])[:, None]
    )
    dist = np.where(eligible, dist, np.inf)
    best = np.argmin(dist, axis=1)
    found = np.isfinite(dist[np.arange(len(live)), best])
    v = (cluster_xy[live] - centroid[best]) / lag_s
    v[~found | (np.hypot(v[:, 0], v[:, 1]) > config.max_speed)] = 0.0
    out[live] = v
    return out

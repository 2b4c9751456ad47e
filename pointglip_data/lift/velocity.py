"""Velocity from an earlier lidar sweep: displacement of the object's cluster centroid over the sweeps' time lag.

The earlier sweep is moved into the keyframe's lidar frame through both ego poses (motion compensation), so static
points coincide and a cluster's shift is its own motion. Where no earlier sweep exists, or no earlier cluster of a
similar size lies within reach (max_speed x lag), or the shift implies more than max_speed, the velocity is [0, 0].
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
    sensor_xy: np.ndarray,
    config: LiftConfig,
) -> np.ndarray:
    """Velocity (D, 2), ego axes, m/s, of D objects with bird's-eye centroids cluster_xy (D, 2) (NaN: no points),
    from the earlier sweep's non-ground points earlier_ego (M, 3) taken lag_s seconds before the keyframe.

    Per object: the earlier points within max_speed x lag + half the box diagonal of its centroid are clustered
    (as its frustum was), clusters with at least 30% of its point count compete, and the nearest centroid wins.
    """
    D = len(cluster_xy)
    out = np.zeros((D, 2))
    live = np.flatnonzero(np.isfinite(cluster_xy).all(axis=1) & (num_points > 0))
    if len(live) == 0 or len(earlier_ego) == 0 or lag_s <= 0:
        return out
    reach = config.max_speed * lag_s + 0.5 * np.hypot(size_wlh[live, 0], size_wlh[live, 1])
    d2 = ((earlier_ego[None, :, :2] - cluster_xy[live, None, :]) ** 2).sum(axis=2)  # (L, M)
    li, pi = np.nonzero(d2 <= reach[:, None] ** 2)
    if len(li) == 0:
        return out
    rng_m = np.hypot(*(cluster_xy[live] - sensor_xy).T)
    voxel = np.maximum(config.voxel_size, config.voxel_per_metre * rng_m)
    labels, n = voxel_connected_components(earlier_ego[pi], voxel[li], groups=li)
    owner = np.zeros(n, dtype=np.int64)
    owner[labels] = li
    count = np.bincount(labels, minlength=n)
    centroid = group_reduce(earlier_ego[pi, :2], labels, n, "mean")
    dist = np.hypot(*(centroid - cluster_xy[live[owner]]).T)
    eligible = count >= np.maximum(config.min_cluster_points, 0.3 * num_points[live[owner]])
    dist = np.where(eligible, dist, np.inf)
    best = group_reduce(dist, owner, len(live), "min", fill=np.inf)
    winner = np.flatnonzero(np.isfinite(dist) & (dist == best[owner]))
    winner = winner[np.unique(owner[winner], return_index=True)[1]]  # one per object on exact ties
    v = (cluster_xy[live[owner[winner]]] - centroid[winner]) / lag_s
    fast = np.hypot(v[:, 0], v[:, 1]) > config.max_speed
    v[fast] = 0.0
    out[live[owner[winner]]] = v
    return out

"""A picture of an estimate: the segment and the template at the estimated pose, over the image and in 3D."""

from __future__ import annotations

import os

import numpy as np

from pointglip_data.io.atomic import atomic_path
from pointglip_data.pose.records import RGBDFrame, Segment, Template


def project(points_cam: np.ndarray, intrinsic: np.ndarray) -> np.ndarray:
    """Pixel coordinates (N, 2) of camera-frame points (N, 3) with z > 0."""
    uvw = points_cam @ intrinsic.T
    return uvw[:, :2] / uvw[:, 2:3]


def save_overlay(
    path: str | os.PathLike[str],
    frame: RGBDFrame,
    segment: Segment,
    template: Template,
    T_cam_from_obj: np.ndarray,
    title: str = "",
    T_true: np.ndarray | None = None,
    max_template_points: int = 1500,
) -> None:
    """Write a PNG: left, the box crop with the segment (white dots) and the template at the estimate (its own
    colours, black outline) projected; right, the same in 3D, camera frame. `T_true` adds the true pose's template
    as a thin grey cloud on the right."""
    # A Figure with its own Agg canvas: no pyplot, no backend switch, nothing process-global is touched.
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

    rng = np.random.default_rng(0)
    take = np.sort(
        rng.choice(len(template.points_obj), min(max_template_points, len(template.points_obj)), replace=False)
    )
    tpl_cam = template.points_obj[take] @ T_cam_from_obj[:3, :3].T + T_cam_from_obj[:3, 3]
    tpl_colors = template.colors[take]
    K = frame.intrinsic
    u0, v0, u1, v1 = segment.box_xyxy.astype(int)
    half = int(0.65 * max(u1 - u0, v1 - v0))  # a square crop around the box
    mu, mv = (u0 + u1) // 2, (v0 + v1) // 2
    cu0, cv0 = max(mu - half, 0), max(mv - half, 0)
    cu1, cv1 = min(mu + half, frame.width), min(mv + half, frame.height)

    fig = Figure(figsize=(9.6, 4.2), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 2, 1)
    ax.imshow(frame.color[cv0:cv1, cu0:cu1], extent=(cu0 - 0.5, cu1 - 0.5, cv1 - 0.5, cv0 - 0.5))
    seg_uv = project(segment.points_cam, K)
    normals_cam = template.normals_obj[take] @ T_cam_from_obj[:3, :3].T
    facing = np.einsum("nd,nd->n", normals_cam, tpl_cam) < 0  # only the side the camera sees
    tpl_uv = project(tpl_cam[facing], K)
    ax.scatter(
        tpl_uv[:, 0],
        tpl_uv[:, 1],
        s=6,
        c=tpl_colors[facing],
        edgecolors="black",
        linewidths=0.3,
        label="template at estimate",
    )
    ax.scatter(seg_uv[:, 0], seg_uv[:, 1], s=1.5, c="white", alpha=0.8, label="segment")
    ax.add_patch(Rectangle((u0, v0), u1 - u0, v1 - v0, fill=False, color="lime", lw=1.2))
    ax.set_xlim(cu0, cu1)
    ax.set_ylim(cv1, cv0)
    ax.set_title("image crop: box, segment, template", fontsize=9)
    ax.legend(loc="lower left", fontsize=7, markerscale=2)
    ax.set_xticks([])
    ax.set_yticks([])

    ax3 = fig.add_subplot(1, 2, 2, projection="3d")
    seg = segment.points_cam
    ax3.scatter(
        tpl_cam[:, 0], tpl_cam[:, 2], -tpl_cam[:, 1], s=2, c=tpl_colors, alpha=0.45, label="template at estimate"
    )
    ax3.scatter(seg[:, 0], seg[:, 2], -seg[:, 1], s=1, c="black", label="segment")
    if T_true is not None:
        true_cam = template.points_obj[take] @ T_true[:3, :3].T + T_true[:3, 3]
        ax3.scatter(
            true_cam[:, 0], true_cam[:, 2], -true_cam[:, 1], s=0.3, c="grey", alpha=0.3, label="template at truth"
        )
    allp = np.concatenate([seg, tpl_cam])
    centre = 0.5 * (allp.min(axis=0) + allp.max(axis=0))
    half = 0.5 * float((allp.max(axis=0) - allp.min(axis=0)).max())
    ax3.set_xlim(centre[0] - half, centre[0] + half)
    ax3.set_ylim(centre[2] - half, centre[2] + half)
    ax3.set_zlim(-centre[1] - half, -centre[1] + half)
    ax3.set_xlabel("x (m)", fontsize=7)
    ax3.set_ylabel("z, depth (m)", fontsize=7)
    ax3.set_zlabel("-y (m)", fontsize=7)
    ax3.tick_params(labelsize=6)
    ax3.view_init(elev=20, azim=-60)
    ax3.legend(loc="upper left", fontsize=7, markerscale=3)
    ax3.set_title("camera frame", fontsize=9)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", pil_kwargs={"optimize": True})

"""`ConvertConfig`: every setting of a conversion, validated once and recorded in the manifest."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

from pointglip_data.errors import UsageError

SPLAT_MODES = ("weighted", "zbuffer")
IMAGE_MODES = ("inverse", "linear", "turbo", "jet")
BOX_MODES = ("clip", "devkit")
FORMATS = ("png", "sparse", "both")
RENDERINGS = ("png", "none")
RING_MODES = ("auto", "column", "elevation")


@dataclass(frozen=True)
class ConvertConfig:
    """How lidar keyframes become depth maps and 3D boxes become COCO boxes (see docs/convert.md)."""

    min_depth: float = 1.0  # metres: points nearer to a camera are dropped (the devkit's min_dist)
    max_points: int = 50_000  # per keyframe, after aggregating sweeps (the paper's cap)
    sweeps: int = 1  # sweeps aggregated per keyframe (1 = the keyframe alone)
    interp_points: int = 5  # points inserted between consecutive returns of one ring (the paper's K)
    max_gap: float = 1.0  # metres: no interpolation across a range jump larger than this
    rings: str = "auto"  # ring index from the data's 5th column, from elevation angles, or auto
    num_rings: int = 32  # beams, when rings come from elevation
    splat: str = "weighted"  # weighted mean over the window, or zbuffer (nearest wins)
    size_x: int = 4  # splat window, pixels (the paper: 1, then 4)
    size_y: int = 4
    image_mode: str = "inverse"  # 8-bit rendering: inverse depth grey (the paper's normalised map), linear, turbo, jet
    render_min_depth: float = 2.0  # metres mapped to white by the 8-bit rendering (nearer is clipped)
    render_max_depth: float = 80.0  # metres mapped to the darkest grey
    scale: float = 1.0  # output resolution relative to the camera's (intrinsics scaled to match)
    format: str = "png"  # png (16-bit depth + 8-bit rendering), sparse (points per camera), both
    renderings: str = "png"  # with the 16-bit PNGs: also write the 8-bit renderings (png) or not (none)
    box_mode: str = "clip"  # clip (near-plane clipped, tight) or devkit (the nuScenes / mmdetection3d recipe)
    min_visibility: float = 0.2  # cull a 2D box whose estimated visible fraction is below this
    min_points: int = 1  # cull a 2D box with fewer lidar points inside its 3D box in that camera
    occlusion_margin: float = 0.5  # metres: lidar depth this much nearer than the box counts as an occluder
    classes: str = "raw"  # raw (23 nuScenes categories), detection (the devkit's 10), or a JSON mapping file
    max_boxes: int = 0  # rows of the padded box tensors (0 = the largest count in the dataset)
    camera_images: bool = False  # also write the camera RGB, resized to the output resolution
    seed: int = 0  # for the --max-points subsampling
    cameras: str = ""  # comma-separated camera channels to convert; "" = the dataroot's rig (nuScenes: the six)

    def validate(self) -> None:
        def need(cond: bool, msg: str) -> None:
            if not cond:
                raise UsageError(msg)

        need(self.min_depth > 0, f"--min-depth must be > 0, got {self.min_depth}")
        need(self.max_points > 0, f"--max-points must be > 0, got {self.max_points}")
        need(self.sweeps >= 1, f"--sweeps must be >= 1, got {self.sweeps}")
        need(self.interp_points >= 0, f"--interp-points must be >= 0, got {self.interp_points}")
        need(self.max_gap > 0, f"--max-gap must be > 0, got {self.max_gap}")
        need(self.rings in RING_MODES, f"--rings must be one of {', '.join(RING_MODES)}, got {self.rings!r}")
        need(self.num_rings >= 1, f"--num-rings must be >= 1, got {self.num_rings}")
        need(self.splat in SPLAT_MODES, f"--splat must be one of {', '.join(SPLAT_MODES)}, got {self.splat!r}")
        need(
            1 <= self.size_x <= 31 and 1 <= self.size_y <= 31,
            f"--size-x/--size-y must be 1..31, got {self.size_x}x{self.size_y}",
        )
        need(
            self.image_mode in IMAGE_MODES,
            f"--image-mode must be one of {', '.join(IMAGE_MODES)}, got {self.image_mode!r}",
        )
        need(
            0 < self.render_min_depth < self.render_max_depth,
            "--render-min-depth must be > 0 and below --render-max-depth",
        )
        need(0 < self.scale <= 1.0, f"--scale must be in (0, 1], got {self.scale}")
        need(self.format in FORMATS, f"--format must be one of {', '.join(FORMATS)}, got {self.format!r}")
        need(
            self.renderings in RENDERINGS,
            f"--renderings must be one of {', '.join(RENDERINGS)}, got {self.renderings!r}",
        )
        need(self.box_mode in BOX_MODES, f"--box-mode must be one of {', '.join(BOX_MODES)}, got {self.box_mode!r}")
        need(0 <= self.min_visibility <= 1, f"--min-visibility must be in [0, 1], got {self.min_visibility}")
        need(self.min_points >= 0, f"--min-points must be >= 0, got {self.min_points}")
        need(self.occlusion_margin >= 0, f"--occlusion-margin must be >= 0, got {self.occlusion_margin}")
        need(self.max_boxes >= 0, f"--max-boxes must be >= 0, got {self.max_boxes}")

    def as_dict(self) -> dict[str, Any]:
        """The settings as the manifest records them; `cameras` only when chosen (so manifests made before the
        option existed, and every nuScenes one without it, stay byte-identical)."""
        d = asdict(self)
        if not self.cameras:
            del d["cameras"]
        return d

    @property
    def camera_list(self) -> tuple[str, ...] | None:
        """The chosen cameras in order, or None for the dataroot's own set."""
        if not self.cameras:
            return None
        return tuple(c.strip() for c in self.cameras.split(",") if c.strip())

    @property
    def writes_png(self) -> bool:
        return self.format in ("png", "both")

    @property
    def writes_renderings(self) -> bool:
        return self.writes_png and self.renderings == "png"

    @property
    def writes_sparse(self) -> bool:
        return self.format in ("sparse", "both")

"""The particle weights: coherence of the observed segment with the template placed at each particle's pose.

Per observed point i, as in PCL's NearestPairPointCloudCoherence, the criteria of its nearest template point
multiply (each PCL-style 1 / (1 + w x^2) and each switchable for the ablation):

    coherence_i = [d_i < max_distance] / (1 + (d_i / s_d)^2) / (1 + (dc_i / s_c)^2) / (1 + hsv_i / s_hsv^2)

with hsv_i = w_h dh^2 + w_s ds^2 + w_v dv^2 (hue circular, PCL's HSVColorCoherence) and dc the curvature
difference; a particle's score is the mean coherence over the observed points, in [0, 1].

Unlike PCL (template points searched in the scene), the observed points are searched in the template: the segment
is a partial view, so every observed point should lie on the template while most template points are unseen. That
direction allows precomputing, once per template, a voxel field of the distance to the nearest template point and
that point's feature code; the template's (h, s, v, curvature) are vector-quantised to a codebook of K codes, so a
detection first tabulates the colour-curvature coherence of each observed point with each code (N x K), and
scoring a particle-point costs two table lookups instead of a KD-tree query. `score_particles_exact` is the
unquantised reference.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.cluster.vq import kmeans2
from scipy.spatial import cKDTree

from pointglip_data.errors import PoseInputError, require
from pointglip_data.pose.config import LikelihoodSettings
from pointglip_data.pose.features import hsv_coherence, rgb_to_hsv
from pointglip_data.pose.kernels import anneal_beta, score_packed
from pointglip_data.pose.records import Segment, Template

_CHUNK = 512  # particles per block: keeps the (block, N) temporaries in cache


@dataclass(frozen=True)
class TemplateField:
    """A voxel grid over the template's bounding box plus a margin, object frame.

    origin: (3,) corner of voxel (0, 0, 0), metres; resolution: voxel edge, metres; shape: (3,) voxels per axis
    (x-major flat index). Per voxel (G = prod(shape)): distance (G,) float32 to the nearest template point,
    distance_coherence (G,) float32 (the gated distance kernel, or the gate alone when distance is off),
    code (G,) int32 the nearest point's feature code, nearest (G,) int32 its index. codebook: (K, 4) float32
    (h, s, v, curvature) code centres; features: (N_template, 4) the exact values; visibility_points and
    visibility_normals: (K, 3) the first keypoints (farthest point order) for the free-space test. Points outside
    the grid clamp to its border, whose distance already exceeds the gate (margin > max_distance + 2 resolution).
    packed: (G,) uint16, for the compiled scorer: the code in the low `code_bits` bits (6 for 64 codes) and the
    distance coherence quantised in the others (1022 steps with 64 codes, error at most 1 / 2044; the top value
    marks "beyond the gate"), decoded by the `packed_levels` table; one 2-byte gather instead of two 4-byte ones,
    so a 10 cm object's field (about 0.8 MB) stays in the L2 cache. None with more than 256 codes.
    """

    origin: np.ndarray
    resolution: float
    shape: np.ndarray
    distance: np.ndarray
    distance_coherence: np.ndarray
    code: np.ndarray
    nearest: np.ndarray
    codebook: np.ndarray
    features: np.ndarray
    visibility_points: np.ndarray
    visibility_normals: np.ndarray
    packed: np.ndarray | None = None
    packed_levels: np.ndarray | None = None
    code_bits: int = 8

    @property
    def strides(self) -> tuple[int, int]:
        return int(self.shape[1] * self.shape[2]), int(self.shape[2])


def template_features(template: Template) -> np.ndarray:
    """(N, 4) float32 (hue, saturation, value, curvature) of the template points."""
    return np.column_stack([rgb_to_hsv(template.colors), template.curvature]).astype(np.float32)


def _embed(features: np.ndarray, settings: LikelihoodSettings) -> np.ndarray:
    """Features (N, 4) mapped so squared Euclidean distance approximates the kernels' exponents (hue on a circle
    of circumference 1, each axis scaled by sqrt(weight) / sigma)."""
    h, s, v, c = features.T.astype(np.float64)
    a = np.sqrt(settings.hue_weight) / settings.hsv_sigma / (2 * np.pi)
    return np.column_stack(
        [
            a * np.cos(2 * np.pi * h),
            a * np.sin(2 * np.pi * h),
            np.sqrt(settings.saturation_weight) / settings.hsv_sigma * s,
            np.sqrt(settings.value_weight) / settings.hsv_sigma * v,
            c / settings.curvature_sigma,
        ]
    )


def build_codebook(features: np.ndarray, settings: LikelihoodSettings, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Vector-quantise template features (N, 4) to at most `settings.feature_codes` codes (k-means in the kernel's
    metric; exact when there are fewer distinct features). Returns the codebook (K, 4) and codes (N,) int32."""
    distinct, inverse = np.unique(features, axis=0, return_inverse=True)
    if len(distinct) <= settings.feature_codes:
        return distinct.astype(np.float32), inverse.reshape(-1).astype(np.int32)
    emb = _embed(features, settings)
    _, labels = kmeans2(emb, settings.feature_codes, seed=np.random.default_rng(seed), minit="++")
    used, labels = np.unique(labels, return_inverse=True)
    labels = labels.reshape(-1)
    codebook = np.zeros((len(used), 4))
    counts = np.bincount(labels, minlength=len(used))
    for j in (1, 2, 3):
        codebook[:, j] = np.bincount(labels, weights=features[:, j], minlength=len(used)) / counts
    ang = 2 * np.pi * features[:, 0]  # circular mean of the hue
    cos = np.bincount(labels, weights=np.cos(ang), minlength=len(used))
    sin = np.bincount(labels, weights=np.sin(ang), minlength=len(used))
    codebook[:, 0] = np.mod(np.arctan2(sin, cos) / (2 * np.pi), 1.0)
    return codebook.astype(np.float32), labels.astype(np.int32)


def _pack(
    coherence: np.ndarray, gate: np.ndarray, codes: np.ndarray, n_codes: int
) -> tuple[np.ndarray | None, np.ndarray | None, int]:
    """The packed uint16 field, its level table and the code bits (see TemplateField)."""
    code_bits = max(1, int(np.ceil(np.log2(max(n_codes, 2)))))
    if code_bits > 8:
        return None, None, code_bits
    top = (1 << (16 - code_bits)) - 1  # the "beyond the gate" level
    level = np.where(gate, np.rint(coherence * (top - 1)), top).astype(np.uint16)
    table = np.append(np.arange(top, dtype=np.float64) / (top - 1), 0.0).astype(np.float32)
    return (level << np.uint16(code_bits)) | codes.astype(np.uint16), table, code_bits


MAX_FIELD_VOXELS = 60_000_000  # about 4 GB while the field is built


def build_field(template: Template, settings: LikelihoodSettings) -> TemplateField:
    """Precompute the template's voxel field (once per template; about 0.1 s for a 10 cm object at 2 mm)."""
    res = settings.field_resolution_m
    margin = max(settings.field_margin_m, settings.max_distance_m + 2 * res)
    lo = template.points_obj.min(axis=0) - margin
    hi = template.points_obj.max(axis=0) + margin
    shape = np.ceil((hi - lo) / res).astype(np.int64) + 1
    voxels = int(np.prod(shape.astype(np.float64)))
    if voxels > MAX_FIELD_VOXELS:  # ~60 bytes a voxel while it is built
        raise PoseInputError(
            f"template {template.name!r}: its voxel field would hold {voxels:.3g} voxels of {res * 1000:g} mm "
            f"(shape {shape.tolist()}), more than the {MAX_FIELD_VOXELS:.3g} allowed; the template spans "
            f"{(hi - lo - 2 * margin).max():.4g} m (in metres? a coarser field_resolution_m?)"
        )
    axes = [lo[i] + res * (np.arange(shape[i]) + 0.5) for i in range(3)]
    centres = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    dist, idx = cKDTree(template.points_obj).query(centres)
    features = template_features(template)
    codebook, codes = build_codebook(features, settings)
    gate = dist < settings.max_distance_m
    kernel = 1.0 / (1.0 + (dist / settings.distance_sigma_m) ** 2) if settings.use_distance else 1.0
    coherence = (gate * kernel).astype(np.float32)
    packed, levels, code_bits = _pack(coherence, gate, codes[idx], len(codebook))
    return TemplateField(
        lo.astype(np.float32),
        float(res),
        shape,
        dist.astype(np.float32),
        coherence,
        codes[idx],
        idx.astype(np.int32),
        codebook,
        features,
        template.keypoints_obj[: settings.free_space_keypoints],
        template.normals_obj[template.keypoints[: settings.free_space_keypoints]],
        packed,
        levels,
        code_bits,
    )


def nearest_depth(depth_m: np.ndarray, size: int = 5) -> np.ndarray:
    """The nearest valid depth (float32, 0 = none) within a size x size window of each pixel: a surface counts as
    seen through only where the whole window lies behind it, so silhouettes and lateral jitter do not."""
    import cv2

    far = np.where(depth_m > 0, depth_m, np.inf).astype(np.float32)
    near = cv2.erode(far, np.ones((size, size), np.uint8), borderType=cv2.BORDER_REPLICATE)
    return np.where(np.isfinite(near), near, 0.0).astype(np.float32)


@dataclass(frozen=True)
class DepthView:
    """The observed depth where the object may be, for the free-space test: depth_m (h, w) float32 (0 = no
    reading) covering pixels u0 <= u < u0 + w, v0 <= v < v0 + h of a camera with intrinsic (3, 3)."""

    depth_m: np.ndarray
    u0: int
    v0: int
    intrinsic: np.ndarray


@dataclass(frozen=True)
class Observation:
    """The observed points the filter scores, camera frame: points (N, 3) float32 metres, curvature (N,),
    hsv (N, 3) in [0, 1]; view: the depth around them (None: no free-space test)."""

    points_cam: np.ndarray
    curvature: np.ndarray
    hsv: np.ndarray
    view: DepthView | None = None

    @classmethod
    def from_segment(cls, segment: Segment, max_points: int, rng: np.random.Generator) -> Observation:
        """A fixed random subset of at most `max_points` segment points in random order (the voxel filter already
        spreads them)."""
        n = len(segment.points_cam)
        take = rng.choice(n, size=min(max_points, n), replace=False)
        view = None
        if segment.depth_crop_m is not None and segment.intrinsic is not None:
            view = DepthView(
                nearest_depth(segment.depth_crop_m),
                int(segment.box_xyxy[0]),
                int(segment.box_xyxy[1]),
                segment.intrinsic,
            )
        return cls(
            segment.points_cam[take].astype(np.float32),
            segment.features_at(take)[1].astype(np.float32),
            rgb_to_hsv(segment.colors[take]),
            view,
        )

    def head(self, n: int) -> Observation:
        """The first `n` points (a random subset too: the points are in random order)."""
        return Observation(self.points_cam[:n], self.curvature[:n], self.hsv[:n], self.view)

    @property
    def features(self) -> np.ndarray:
        """(N, 4) float32 (hue, saturation, value, curvature)."""
        return np.column_stack([self.hsv, self.curvature]).astype(np.float32)


def feature_coherence(obs_features: np.ndarray, tpl_features: np.ndarray, settings: LikelihoodSettings) -> np.ndarray:
    """Curvature x HSV coherence (broadcast shape) of observed and template features (..., 4) (h, s, v, c)."""
    out = np.ones(np.broadcast_shapes(obs_features.shape, tpl_features.shape)[:-1], dtype=np.float32)
    if settings.use_curvature:
        # Below the floor, curvature is sensor noise (a noisy plane measures about 0.035): compare only above it.
        floor = np.float32(settings.curvature_floor)
        dc = np.maximum(obs_features[..., 3], floor) - np.maximum(tpl_features[..., 3], floor)
        out /= 1.0 + dc * dc / np.float32(settings.curvature_sigma**2)
    if settings.use_hsv:
        out *= hsv_coherence(
            obs_features[..., :3],
            tpl_features[..., :3],
            settings.hsv_sigma,
            settings.hue_weight,
            settings.saturation_weight,
            settings.value_weight,
        )
    return out


def _voxel_transforms(rot_cam_from_obj: np.ndarray, t_cam_from_obj: np.ndarray, field: TemplateField) -> np.ndarray:
    """(P * 3, 4) float32 rows mapping homogeneous camera points to voxel coordinates, 3 rows per particle:
    q = R^T (p - t) / res - origin / res."""
    inv_res = 1.0 / field.resolution
    rt = np.swapaxes(np.asarray(rot_cam_from_obj, dtype=np.float64), 1, 2) * inv_res  # (P, 3, 3)
    offset = np.einsum("pij,pj->pi", rt, np.asarray(t_cam_from_obj, dtype=np.float64)) + field.origin * inv_res
    return np.concatenate([rt, -offset[:, :, None]], axis=2).astype(np.float32).reshape(-1, 4)


def _homogeneous_columns(points: np.ndarray) -> np.ndarray:
    """(4, N) float32 homogeneous coordinates of points (N, 3), contiguous for the matrix product."""
    return np.ascontiguousarray(np.column_stack([points, np.ones(len(points), np.float32)]).T)


def _with_free_space(scores, rot_cam_from_obj, t_cam_from_obj, obs, field, settings) -> np.ndarray:
    if not (settings.use_free_space and obs.view is not None):
        return scores
    violated = free_space_violation(rot_cam_from_obj, t_cam_from_obj, field, obs.view, settings.free_space_margin_m)
    return scores * (1.0 - violated) ** settings.free_space_weight


def _flat_index(q: np.ndarray, field: TemplateField) -> np.ndarray:
    """Flat voxel indices (B, N) int32 of voxel coordinates (B, 3, N), clamped to the grid."""
    # Truncation sends the (-1, 0) sliver to voxel 0 and negatives wrap to huge unsigned values that clamp to the
    # far border: both are border voxels, beyond the gate.
    qi = q.astype(np.int32).view(np.uint32)
    np.minimum(qi, (field.shape - 1).astype(np.uint32)[None, :, None], out=qi)
    s0, s1 = field.strides
    flat = qi[:, 0] * np.uint32(s0)
    flat += qi[:, 1] * np.uint32(s1)
    flat += qi[:, 2]
    return flat.view(np.int32)


def score_particles(
    rot_cam_from_obj: np.ndarray,
    t_cam_from_obj: np.ndarray,
    obs: Observation,
    field: TemplateField,
    settings: LikelihoodSettings,
    backend: str = "numpy",
) -> np.ndarray:
    """Scores (P,) float64 in [0, 1] of particles: rotations (P, 3, 3) and translations (P, 3) of T_cam_from_obj.

    backend "numpy" or "torch" (CPU, float32): the same computation, for the speed comparison.
    """
    rows = _voxel_transforms(rot_cam_from_obj, t_cam_from_obj, field)
    pts_h = _homogeneous_columns(obs.points_cam)
    use_features = settings.use_curvature or settings.use_hsv
    lut = feature_coherence(obs.features[:, None, :], field.codebook[None, :, :], settings).reshape(-1)
    lut_offsets = (np.arange(len(obs.points_cam)) * len(field.codebook)).astype(np.int32)
    if backend == "torch":
        scores = _score_torch(rows, pts_h, field, lut if use_features else None, lut_offsets)
    elif backend == "numba" and field.packed is not None:
        scores = _score_compiled(rows, obs.points_cam, field, lut if use_features else None)
    else:
        scores = _score_numpy(rows, pts_h, field, lut if use_features else None, lut_offsets)
    return _with_free_space(scores, rot_cam_from_obj, t_cam_from_obj, obs, field, settings)


def _score_compiled(rows, points, field, lut) -> np.ndarray:
    # Points in spatial order: consecutive points of a particle then read neighbouring voxels (cache lines).
    order = np.lexsort(np.floor(points / (8 * field.resolution)).T[::-1])
    n_codes = len(field.codebook)
    if lut is None:  # distance only: every code's feature coherence is 1
        lut_sorted = np.ones(len(points) * n_codes, np.float32)
    else:
        lut_sorted = lut.reshape(len(points), n_codes)[order].reshape(-1)
    out = np.empty(len(rows) // 3)
    score_packed(
        np.ascontiguousarray(rows), np.ascontiguousarray(points[order], dtype=np.float32), field.packed,
        field.packed_levels, field.code_bits, lut_sorted, n_codes, field.shape.astype(np.int64), out,
    )  # fmt: skip
    return out


def _score_numpy(rows, pts_h, field, lut, lut_offsets) -> np.ndarray:
    n_particles = len(rows) // 3
    out = np.empty(n_particles)
    for start in range(0, n_particles, _CHUNK):
        stop = min(start + _CHUNK, n_particles)
        q = (rows[3 * start : 3 * stop] @ pts_h).reshape(stop - start, 3, -1)
        flat = _flat_index(q, field)
        coh = field.distance_coherence[flat]
        if lut is not None:
            li = field.code[flat]
            li += lut_offsets
            coh *= lut[li]
        out[start:stop] = coh.mean(axis=1, dtype=np.float64)
    return out


def _score_torch(rows, pts_h, field, lut, lut_offsets) -> np.ndarray:
    torch = require("torch", "detector")
    dist_coh, code = _torch_arrays(field)
    shape_hi = torch.tensor((field.shape - 1).astype(np.int64))
    s0, s1 = field.strides
    strides = torch.tensor([s0, s1, 1], dtype=torch.int64)
    lut_t = torch.from_numpy(lut) if lut is not None else None
    offs = torch.from_numpy(lut_offsets.astype(np.int64))
    n_particles = len(rows) // 3
    out = torch.empty(n_particles, dtype=torch.float64)
    rows_t = torch.from_numpy(rows)
    pts_t = torch.from_numpy(pts_h)
    with torch.no_grad():
        for start in range(0, n_particles, _CHUNK):
            stop = min(start + _CHUNK, n_particles)
            q = (rows_t[3 * start : 3 * stop] @ pts_t).reshape(stop - start, 3, -1)
            qi = q.to(torch.int64)
            qi = torch.minimum(qi.clamp_(min=0), shape_hi[None, :, None])
            flat = (qi * strides[None, :, None]).sum(dim=1)
            coh = dist_coh[flat]
            if lut_t is not None:
                coh = coh * lut_t[code[flat] + offs]
            out[start:stop] = coh.to(torch.float64).mean(dim=1)
    return out.numpy()


_TORCH_CACHE: dict[int, tuple] = {}


def _torch_arrays(field: TemplateField):
    """The field's lookup arrays as torch tensors (shared memory, int64 codes), cached per field."""
    torch = require("torch", "detector")
    cached = _TORCH_CACHE.get(id(field))
    if cached is None or cached[0] is not field:
        _TORCH_CACHE.clear()
        cached = (field, torch.from_numpy(field.distance_coherence), torch.from_numpy(field.code.astype(np.int64)))
        _TORCH_CACHE[id(field)] = cached
    return cached[1], cached[2]


def free_space_violation(
    rot_cam_from_obj: np.ndarray, t_cam_from_obj: np.ndarray, field: TemplateField, view: DepthView, margin_m: float
) -> np.ndarray:
    """Share (P,) of each particle's visibility keypoints facing the camera that the observation contradicts: more
    than `margin_m` in front of the observed depth where they project (the camera sees something behind them).
    Keypoints behind an observed surface (occluded), on a pixel without depth or outside the view (a box may cut
    the object) count as consistent."""
    rot = np.asarray(rot_cam_from_obj, dtype=np.float64)
    n_particles = len(rot)
    kp, kn = field.visibility_points, field.visibility_normals
    # (P, 3, K) keypoints and normals in the camera frame, as one matrix product each.
    p = (rot.reshape(-1, 3) @ kp.T).reshape(n_particles, 3, -1) + np.asarray(t_cam_from_obj)[:, :, None]
    n = (rot.reshape(-1, 3) @ kn.T).reshape(n_particles, 3, -1)
    facing = np.einsum("pdk,pdk->pk", n, p) < 0
    z = p[:, 2]
    K = view.intrinsic
    with np.errstate(divide="ignore", invalid="ignore"):
        y = p[:, 1] / z
        u = np.rint(K[0, 0] * p[:, 0] / z + K[0, 1] * y + K[0, 2]) - view.u0
        v = np.rint(K[1, 1] * y + K[1, 2]) - view.v0
    h, w = view.depth_m.shape
    inside = (z > 0) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    observed = view.depth_m[np.clip(v, 0, h - 1).astype(np.intp), np.clip(u, 0, w - 1).astype(np.intp)]
    seen_through = inside & (observed > 0) & (observed > z + margin_m)
    violated = facing & seen_through
    return violated.sum(axis=1) / np.maximum(facing.sum(axis=1), 1)


def score_particles_exact(
    rot_cam_from_obj: np.ndarray,
    t_cam_from_obj: np.ndarray,
    obs: Observation,
    field: TemplateField,
    settings: LikelihoodSettings,
) -> np.ndarray:
    """The same scores with the nearest template point's exact features instead of its code (reference, slower)."""
    rows = _voxel_transforms(rot_cam_from_obj, t_cam_from_obj, field)
    pts_h = _homogeneous_columns(obs.points_cam)
    q = (rows @ pts_h).reshape(len(rows) // 3, 3, -1)
    flat = _flat_index(q, field)
    coh = field.distance_coherence[flat]
    coh = coh * feature_coherence(obs.features[None, :, :], field.features[field.nearest[flat]], settings)
    scores = coh.mean(axis=1, dtype=np.float64)
    return _with_free_space(scores, rot_cam_from_obj, t_cam_from_obj, obs, field, settings)


def annealed_weights(scores: np.ndarray, ess_fraction: float) -> tuple[np.ndarray, float]:
    """Normalised weights (P,) proportional to exp(beta * score), with beta chosen by bisection so the effective
    sample size 1 / sum(w^2) is about `ess_fraction` * P (as in annealed particle filters). Returns (weights, beta)."""
    s = np.asarray(scores, dtype=np.float64)
    s = s - s.max()
    beta = anneal_beta(s, ess_fraction * len(s))  # bisection on beta, compiled: about 15 passes over P
    w = np.exp(beta * s)
    return w / w.sum(), beta

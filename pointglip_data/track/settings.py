"""The tracker's settings: a frozen dataclass with documented defaults (see docs/tracking.md for the why)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

from pointglip_data.errors import UsageError
from pointglip_data.evaluate3d.config import TRACKING_NAMES


@dataclass(frozen=True)
class TrackSettings:
    """How detections become tracks.

    gate: the largest centre distance (metres, bird's-eye) between a track's predicted centre and a detection that
        may be associated, per tracking class. CenterPoint's nuScenes values (its NUSCENE_CLS_VELOCITY_ERROR): they
        bound how far an object of the class can be from where its velocity puts it after one keyframe (0.5 s).
    max_age: keyframes a track lives on without a detection (its centre predicted forward with its velocity), then
        it dies. 3 (1.5 s) is CenterPoint's value: long enough to bridge a missed detection or a short occlusion,
        short enough that a dead track rarely steals a new object's detection.
    min_hits: detections a track needs before its boxes are written; 1 writes every box (AMOTA rewards recall and
        the evaluation averages each track's score anyway, so a short false track costs little).
    min_score: detections below this score are ignored (neither start nor continue a track).
    birth_score: an unmatched detection starts a new track only at this score or above.
    history_velocity: predict with the velocity from the track's last two detections when the detection's own
        velocity is zero (a lift without motion estimate writes [0, 0]); otherwise the detection's velocity.
    """

    gate: dict[str, float] = field(
        default_factory=lambda: {
            "bicycle": 3.0,
            "bus": 5.5,
            "car": 4.0,
            "motorcycle": 13.0,
            "pedestrian": 1.0,
            "trailer": 3.0,
            "truck": 4.0,
        }
    )
    max_age: int = 3
    min_hits: int = 1
    min_score: float = 0.0
    birth_score: float = 0.0
    history_velocity: bool = True

    def __post_init__(self) -> None:
        if set(self.gate) != set(TRACKING_NAMES):
            raise UsageError(f"gate: needs exactly the tracking classes {', '.join(TRACKING_NAMES)}")
        if any(not (v > 0) for v in self.gate.values()):
            raise UsageError("gate: every distance must be > 0")
        if self.max_age < 0:
            raise UsageError(f"max_age must be >= 0, not {self.max_age}")
        if self.min_hits < 1:
            raise UsageError(f"min_hits must be >= 1, not {self.min_hits}")

    def to_dict(self) -> dict:
        """The settings as recorded in tracks.json (`pointglip.track_settings`)."""
        return asdict(self)


DEFAULT_TRACK_SETTINGS = TrackSettings()

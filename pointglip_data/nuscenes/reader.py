"""Open a nuScenes-format dataroot and read keyframes: `open_dataset(dataroot, version)`.

The reader loads the 13 tables (see `tables.py`), validates them as a whole (see `validate.py`), builds vectorised
reverse indexes (sample -> keyframe sample_data per channel, sample -> annotations), and hands out frozen records.
"""

from __future__ import annotations

import functools
import os
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pointglip_data.errors import DatasetFormatError, PointglipWarning
from pointglip_data.geometry.transforms import apply_transform
from pointglip_data.io.gc import gc_paused
from pointglip_data.nuscenes.cache import (
    CacheInfo,
    EntryBuilder,
    cache_enabled,
    candidate_parents,
    chosen_cache_dir,
    open_cached,
    table_key,
)
from pointglip_data.nuscenes.cameras import rig_cameras
from pointglip_data.nuscenes.pcd import load_pcd_bin
from pointglip_data.nuscenes.records import (
    LIDAR,
    Annotations,
    Calibration,
    EgoPose,
    Keyframe,
    SensorData,
    transform_sensor_to_sensor,
)
from pointglip_data.nuscenes.tables import TABLE_NAMES, Table, load_table
from pointglip_data.nuscenes.validate import Problem, check_geometry, check_references

DEFAULT_VERSION = "v1.0-mini"


@dataclass(frozen=True)
class Sweeps:
    """Aggregated lidar sweeps in the keyframe's lidar frame, as the devkit's `from_file_multisweep` makes them."""

    points: np.ndarray  # (N, 5) float32: x, y, z (keyframe lidar frame, metres), intensity, ring
    time_lag: np.ndarray  # (N,) float32, seconds from each point's sweep to the keyframe (>= 0)
    num_sweeps: int
    sweep_index: np.ndarray  # (N,) int64, 0 for the keyframe's own sweep, 1 for the one before, ...


def open_dataset(
    dataroot: str | os.PathLike[str],
    version: str = DEFAULT_VERSION,
    *,
    strict: bool = True,
    cache: bool | None = None,
    cache_dir: str | os.PathLike[str] | None = None,
) -> NuScenesReader:
    """Load and validate `dataroot/version/*.json`.

    strict=True raises DatasetFormatError on the first error-level problem and emits warnings for repairs;
    strict=False collects every problem in `reader.problems` (what `pointglip info` prints).
    Tables that load without an error are cached as memory-mapped columns (see `cache.py`), so a later open parses
    nothing; `cache=False` (or $POINTGLIP_NO_CACHE) bypasses the cache, `cache_dir` (or $POINTGLIP_CACHE_DIR)
    chooses where it lives. `reader.cache` says which cache was used.
    """
    root = Path(dataroot)
    if not root.is_dir():
        raise DatasetFormatError(f"{root}: dataroot not found")
    table_root = root / version
    if not table_root.is_dir():
        found = sorted(p.name for p in root.iterdir() if p.is_dir() and p.name.startswith("v"))
        hint = f"; versions here: {', '.join(found)}" if found else ""
        raise DatasetFormatError(f"{table_root}: version folder '{version}' not found{hint}")
    key: str | None = None
    parents: list[Path] = []
    cached, rebuilt = None, False
    if cache_enabled(cache):
        parents = candidate_parents(table_root, cache_dir)
        try:
            key = table_key(table_root)
        except OSError:
            key = None  # a table file is missing or unreadable: the parse below names it
        if key is not None:
            cached, rebuilt = open_cached(table_root, key, parents)
    if cached is not None:
        tables, indexes, problems, info = cached.tables, cached.reader_indexes, cached.problems, cached.info
    else:
        info = CacheInfo("off", reason="turned off: --no-cache or $POINTGLIP_NO_CACHE")
        builder: EntryBuilder | None = None
        if key is not None:
            started = EntryBuilder.start(parents, key, explicit=chosen_cache_dir(cache_dir) is not None)
            builder, info = (started, info) if isinstance(started, EntryBuilder) else (None, started)
        try:
            tables, problems = _load_tables(table_root, strict, on_table=builder.add_table if builder else None)
        except BaseException:
            if builder is not None:
                builder.abort()
            raise
        indexes = build_reader_indexes(tables)
        if builder is not None:
            # only tables without errors are cached: those open the same way strict or not, with the same findings
            if any(p.level == "error" for p in problems):
                builder.abort()
                info = CacheInfo("off", reason="not cached: the tables have errors")
            else:
                owned = {name: (READER_INDEX_OWNERS[name], arr) for name, arr in indexes.items()}
                info = builder.finish(tables, owned, problems)
                if rebuilt and info.state == "built":
                    info = CacheInfo("rebuilt", info.path, info.bytes)
    if strict:
        for p in problems:
            if p.level == "error":
                raise DatasetFormatError(p.message)
        for p in problems:
            warnings.warn(p.message, PointglipWarning, stacklevel=2)
    return NuScenesReader(root, version, tables, problems, indexes, cache=info)


def _load_tables(
    table_root: Path, strict: bool, on_table: Callable[[Table], None] | None = None
) -> tuple[dict[str, Table], list[Problem]]:
    """Parse the 13 JSON tables (`on_table` sees each as it is loaded) and validate them as a whole; strict raises
    on a duplicate token at once."""
    tables = {}
    with gc_paused():
        for name in TABLE_NAMES:
            tables[name] = load_table(table_root, name)
            if on_table is not None:
                on_table(tables[name])
    problems: list[Problem] = []
    for t in tables.values():
        try:
            t._index  # noqa: B018 - builds the token index and detects duplicate tokens
        except DatasetFormatError as exc:
            if strict:
                raise
            problems.append(Problem("error", str(exc)))
    problems += check_references(tables)
    problems += check_geometry(tables)
    return tables, problems


# The reader's reverse indexes, each with the table whose rows it follows (the cache stores it with that table).
READER_INDEX_OWNERS: dict[str, str] = {
    "sd_cs": "sample_data",  # sample_data row -> calibrated_sensor row
    "sd_ep": "sample_data",  # sample_data row -> ego_pose row
    "sd_channel": "sample_data",  # sample_data row -> its sensor's channel (bytes)
    "sd_sample": "sample_data",  # sample_data row -> sample row
    "cs_sensor": "calibrated_sensor",  # calibrated_sensor row -> sensor row
    "ann_order": "sample_annotation",  # annotation rows grouped by sample row
    "ann_sample_sorted": "sample_annotation",  # the sample row of each of ann_order
    "ann_category": "sample_annotation",  # annotation row -> category row
    "sample_order": "sample",  # sample rows by scene (scene table order), then time
    "sample_scene": "sample",  # sample row -> scene row
}


def build_reader_indexes(tables: dict[str, Table]) -> dict[str, np.ndarray]:
    """The vectorised reverse indexes of READER_INDEX_OWNERS (-1 where a reference dangles)."""
    t = tables
    sd, cs, sensor, sample = t["sample_data"], t["calibrated_sensor"], t["sensor"], t["sample"]
    sd_cs = cs.rows(sd["calibrated_sensor_token"])
    cs_sensor = sensor.rows(cs["sensor_token"])
    sensor_of_sd = np.where(sd_cs >= 0, cs_sensor[np.maximum(sd_cs, 0)], -1)
    ann = t["sample_annotation"]
    ann_sample = sample.rows(ann["sample_token"])
    ann_order = np.argsort(ann_sample, kind="stable")
    inst_rows = t["instance"].rows(ann["instance_token"])
    cat_rows = t["category"].rows(t["instance"]["category_token"])
    scene_rows = t["scene"].rows(sample["scene_token"])
    return {
        "sd_cs": sd_cs,
        "sd_ep": t["ego_pose"].rows(sd["ego_pose_token"]),
        "sd_channel": np.where(sensor_of_sd >= 0, sensor["channel"][np.maximum(sensor_of_sd, 0)], b""),
        "sd_sample": sample.rows(sd["sample_token"]),
        "cs_sensor": cs_sensor,
        "ann_order": ann_order,
        "ann_sample_sorted": ann_sample[ann_order],
        "ann_category": np.where(inst_rows >= 0, cat_rows[np.maximum(inst_rows, 0)], -1),
        "sample_order": np.lexsort((sample["timestamp"], scene_rows)),
        "sample_scene": scene_rows,
    }


def aggregate_sweeps(dataroot: Path, chain: list[SensorData], *, min_distance: float = 1.0) -> Sweeps:
    """Load the sweeps of `chain` (reference first) and move them into the reference sweep's lidar frame."""
    ref = chain[0]
    clouds, lags, index = [], [], []
    for i, data in enumerate(chain):
        pts = load_pcd_bin(dataroot / data.filename, context=f"sample {ref.sample_token}")
        keep = ~((np.abs(pts[:, 0]) < min_distance) & (np.abs(pts[:, 1]) < min_distance))
        out = pts[keep] if not keep.all() else pts
        if i > 0:  # the reference is in its own frame: its round trip through the global frame would only add noise
            out = out.copy()
            out[:, :3] = apply_transform(transform_sensor_to_sensor(data, ref), out[:, :3]).astype(np.float32)
        clouds.append(out)
        lags.append(np.full(len(out), 1e-6 * (ref.timestamp - data.timestamp), dtype=np.float32))
        index.append(np.full(len(out), i, dtype=np.int64))
    return Sweeps(np.concatenate(clouds), np.concatenate(lags), len(clouds), np.concatenate(index))


class NuScenesReader:
    """Indexed access to a loaded dataroot. Build it with `open_dataset`."""

    def __init__(
        self,
        dataroot: Path,
        version: str,
        tables: dict[str, Table],
        problems: list[Problem],
        indexes: dict[str, np.ndarray] | None = None,
        *,
        cache: CacheInfo | None = None,
    ) -> None:
        self.dataroot = dataroot
        self.version = version
        self.tables = tables
        self.problems = problems
        self.cache = cache or CacheInfo("off")
        ix = build_reader_indexes(tables) if indexes is None else indexes
        self._sd_cs = ix["sd_cs"]
        self._sd_ep = ix["sd_ep"]
        self._cs_sensor = ix["cs_sensor"]
        self._sd_channel = ix["sd_channel"]
        self._ann_order = ix["ann_order"]
        self._ann_sample_sorted = ix["ann_sample_sorted"]
        self._ann_category = ix["ann_category"]
        self._sample_order = ix["sample_order"]
        self._sample_scene = ix["sample_scene"]
        self._sd_sample = ix["sd_sample"]
        # keyframe sample_data grouped by sample row (cheap from sd_sample: a few hundred thousand rows to sort)
        key = np.flatnonzero(tables["sample_data"]["is_key_frame"] & (self._sd_sample >= 0))
        self._key_sd = key[np.argsort(self._sd_sample[key], kind="stable")]
        self._key_sd_sample = self._sd_sample[self._key_sd]

    @property
    def sample_data_channel(self) -> np.ndarray:
        """(S,) bytes: the channel of each sample_data row (b"" where its calibrated sensor or sensor dangles)."""
        return self._sd_channel

    @property
    def sample_data_sample(self) -> np.ndarray:
        """(S,) int64: the sample row of each sample_data row (-1 where its sample token dangles)."""
        return self._sd_sample

    # ------------------------------------------------------------------ listings
    @property
    def sample_tokens(self) -> list[str]:
        """All sample tokens, grouped by scene (in scene table order) and sorted by timestamp."""
        s = self.tables["sample"]
        return [s["token"][i].decode() for i in self._sample_order]

    def scene_names(self) -> list[str]:
        sc = self.tables["scene"]
        return [sc.text("name", i) for i in range(len(sc))]

    def scene_name_of(self, sample_token: str) -> str:
        row = self.tables["sample"].row(sample_token)
        return self.tables["scene"].text("name", int(self._sample_scene[row]))

    def sample_tokens_of_scenes(self, scene_names: set[str] | list[str]) -> list[str]:
        wanted = set(scene_names)
        sc = self.tables["scene"]
        s = self.tables["sample"]
        return [
            s["token"][i].decode() for i in self._sample_order if sc.text("name", int(self._sample_scene[i])) in wanted
        ]

    @functools.cached_property
    def cameras(self) -> tuple[str, ...]:
        """The dataroot's camera channels: nuScenes' six in their order, or another rig's in sensor table order."""
        sensor = self.tables["sensor"]
        return rig_cameras(
            [sensor.text("channel", i) for i in range(len(sensor))],
            [sensor.text("modality", i) for i in range(len(sensor))],
        )

    @functools.cached_property
    def category_names(self) -> list[str]:
        c = self.tables["category"]
        return [c.text("name", i) for i in range(len(c))]

    # ------------------------------------------------------------------ records
    def calibration(self, cs_row: int) -> Calibration:
        cs, sensor = self.tables["calibrated_sensor"], self.tables["sensor"]
        srow = int(self._cs_sensor[cs_row])
        K = cs["camera_intrinsic"][cs_row]
        return Calibration(
            token=cs.text("token", cs_row),
            sensor_token=cs.text("sensor_token", cs_row),
            channel=sensor.text("channel", srow),
            modality=sensor.text("modality", srow),
            translation=cs["translation"][cs_row].copy(),
            rotation=cs["rotation"][cs_row].copy(),
            intrinsic=None if np.isnan(K).all() else K.copy(),
        )

    def ego_pose(self, ep_row: int) -> EgoPose:
        ep = self.tables["ego_pose"]
        return EgoPose(
            token=ep.text("token", ep_row),
            timestamp=int(ep["timestamp"][ep_row]),
            translation=ep["translation"][ep_row].copy(),
            rotation=ep["rotation"][ep_row].copy(),
        )

    def sensor_data(self, token: str) -> SensorData:
        """The sample_data record `token` with its calibration and ego pose."""
        return self._sensor_data_row(self.tables["sample_data"].row(token))

    def _sensor_data_row(self, row: int) -> SensorData:
        sd = self.tables["sample_data"]
        return SensorData(
            token=sd.text("token", row),
            sample_token=sd.text("sample_token", row),
            channel=self._sd_channel[row].decode(),
            filename=sd.text("filename", row),
            fileformat=sd.text("fileformat", row),
            width=int(sd["width"][row]),
            height=int(sd["height"][row]),
            timestamp=int(sd["timestamp"][row]),
            is_key_frame=bool(sd["is_key_frame"][row]),
            prev=sd.text("prev", row),
            next=sd.text("next", row),
            calibration=self.calibration(int(self._sd_cs[row])),
            ego_pose=self.ego_pose(int(self._sd_ep[row])),
        )

    def keyframe_channels(self, sample_token: str) -> dict[str, str]:
        """channel -> keyframe sample_data token of one sample (like the devkit's `sample['data']`)."""
        row = self.tables["sample"].row(sample_token)
        lo, hi = np.searchsorted(self._key_sd_sample, [row, row + 1])
        sd = self.tables["sample_data"]
        return {self._sd_channel[r].decode(): sd.text("token", int(r)) for r in self._key_sd[lo:hi]}

    def annotations(self, sample_token: str) -> Annotations:
        row = self.tables["sample"].row(sample_token)
        lo, hi = np.searchsorted(self._ann_sample_sorted, [row, row + 1])
        rows = self._ann_order[lo:hi]
        ann, cat = self.tables["sample_annotation"], self.tables["category"]
        names = tuple(cat.text("name", int(self._ann_category[r])) for r in rows)
        return Annotations(
            tokens=tuple(ann.text("token", int(r)) for r in rows),
            instance_tokens=tuple(ann.text("instance_token", int(r)) for r in rows),
            category_names=names,
            visibility_tokens=tuple(ann.text("visibility_token", int(r)) for r in rows),
            attribute_tokens=tuple(tuple(ann["attribute_tokens"][int(r)]) for r in rows),  # TokenLists rows
            translation=ann["translation"][rows].copy(),
            size=ann["size"][rows].copy(),
            rotation=ann["rotation"][rows].copy(),
            num_lidar_pts=ann["num_lidar_pts"][rows].copy(),
            num_radar_pts=ann["num_radar_pts"][rows].copy(),
        )

    def keyframe(self, sample_token: str, cameras: tuple[str, ...] | None = None) -> Keyframe:
        """Everything a converter needs about one keyframe, with `cameras` (default: the dataroot's `cameras`);
        DatasetFormatError if LIDAR_TOP or one of those cameras is absent."""
        cameras = self.cameras if cameras is None else cameras
        s = self.tables["sample"]
        row = s.row(sample_token)
        channels = self.keyframe_channels(sample_token)
        if LIDAR not in channels:
            raise DatasetFormatError(f"{s.path}: sample {sample_token} has no {LIDAR} keyframe in sample_data")
        missing = [c for c in cameras if c not in channels]
        if missing:
            raise DatasetFormatError(
                f"{s.path}: sample {sample_token} has no keyframe sample_data for {', '.join(missing)}"
            )
        scene_row = int(self._sample_scene[row])
        return Keyframe(
            token=sample_token,
            timestamp=int(s["timestamp"][row]),
            scene_token=s.text("scene_token", row),
            scene_name=self.tables["scene"].text("name", scene_row),
            dataroot=self.dataroot,
            lidar=self.sensor_data(channels[LIDAR]),
            cameras={c: self.sensor_data(channels[c]) for c in cameras},
            annotations=self.annotations(sample_token),
        )

    def keyframes(
        self, sample_tokens: list[str] | None = None, cameras: tuple[str, ...] | None = None
    ) -> Iterator[Keyframe]:
        for token in self.sample_tokens if sample_tokens is None else sample_tokens:
            yield self.keyframe(token, cameras)

    # ------------------------------------------------------------------ point clouds
    def load_lidar(self, data: SensorData) -> np.ndarray:
        """The sweep of a LIDAR sample_data as (N, 5) float32 in its own lidar frame."""
        return load_pcd_bin(self.dataroot / data.filename, context=f"sample {data.sample_token}")

    def sweep_chain(self, keyframe: Keyframe, num_sweeps: int) -> list[SensorData]:
        """The keyframe's lidar sample_data and up to num_sweeps - 1 predecessors, newest first."""
        if num_sweeps < 1:
            raise ValueError("num_sweeps must be >= 1")
        chain = [keyframe.lidar]
        while len(chain) < num_sweeps and chain[-1].prev:
            chain.append(self.sensor_data(chain[-1].prev))
        return chain

    def load_sweeps(self, keyframe: Keyframe, num_sweeps: int, *, min_distance: float = 1.0) -> Sweeps:
        """Up to `num_sweeps` sweeps (the keyframe and its predecessors) in the keyframe's lidar frame.

        Matches nuscenes-devkit `LidarPointCloud.from_file_multisweep`: each sweep drops points within
        `min_distance` of its sensor in x and y, then moves through its own ego pose to the keyframe's.
        """
        return aggregate_sweeps(self.dataroot, self.sweep_chain(keyframe, num_sweeps), min_distance=min_distance)

    # ------------------------------------------------------------------ summary
    def summary(self) -> dict:
        """Counts for `pointglip info`: scenes, keyframes, sweeps, annotations per category, sensors."""
        t = self.tables
        sd = t["sample_data"]
        lidar = self._sd_channel == LIDAR.encode()
        per_cat: dict[str, int] = {}
        if len(self._ann_category):
            valid = self._ann_category[self._ann_category >= 0]
            counts = np.bincount(valid, minlength=len(t["category"]))
            per_cat = {t["category"].text("name", i): int(c) for i, c in enumerate(counts) if c}
        # rows per sensor row by counting (one pass), then per channel name, as two sensors may share one
        n_sensor = len(t["sensor"])
        sensor_of_sd = np.where(self._sd_cs >= 0, self._cs_sensor[np.maximum(self._sd_cs, 0)], -1)
        known = sensor_of_sd >= 0
        all_rows = np.bincount(sensor_of_sd[known], minlength=n_sensor)
        key_rows = np.bincount(sensor_of_sd[known & sd["is_key_frame"]], minlength=n_sensor)
        channels = [t["sensor"]["channel"][i] for i in range(n_sensor)]
        sensors = {}
        for i, ch in enumerate(channels):
            same = [j for j, other in enumerate(channels) if other == ch]
            sensors[ch.decode()] = {
                "modality": t["sensor"].text("modality", i),
                "sample_data": int(all_rows[same].sum()),
                "keyframes": int(key_rows[same].sum()),
            }
        return {
            "dataroot": str(self.dataroot),
            "version": self.version,
            "scenes": len(t["scene"]),
            "keyframes": len(t["sample"]),
            "lidar_sweeps": int(lidar.sum()),
            "lidar_keyframes": int((lidar & sd["is_key_frame"]).sum()),
            "sample_data": len(sd),
            "annotations": len(t["sample_annotation"]),
            "instances": len(t["instance"]),
            "categories": per_cat,
            "sensors": sensors,
            "problems": [{"level": p.level, "message": p.message} for p in self.problems],
        }

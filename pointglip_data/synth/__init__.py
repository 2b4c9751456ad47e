"""The synthetic nuScenes-format dataset: scene layout, lidar ray casting, camera rendering, table writing."""

from pointglip_data.synth.generate import DEFAULT_VERSION, SynthConfig, generate

__all__ = ["DEFAULT_VERSION", "SynthConfig", "generate"]

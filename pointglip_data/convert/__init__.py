"""Conversion: lidar keyframes to six camera-view depth maps, 3D boxes to COCO 2D boxes and padded tensors."""

from pointglip_data.convert.classes import ClassMap, class_map
from pointglip_data.convert.config import ConvertConfig
from pointglip_data.convert.encode import decode_depth_png
from pointglip_data.convert.pipeline import convert_dataset
from pointglip_data.convert.sparse import load_sparse, render_sparse
from pointglip_data.convert.tensors import BoxTensors, load_box_tensors

__all__ = [
    "BoxTensors",
    "ClassMap",
    "ConvertConfig",
    "class_map",
    "convert_dataset",
    "decode_depth_png",
    "load_box_tensors",
    "load_sparse",
    "render_sparse",
]

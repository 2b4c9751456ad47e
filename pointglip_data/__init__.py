"""pointglip-data: language-grounded 3D object detection research on driving data."""

__version__ = "0.1.0"

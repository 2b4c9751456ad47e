"""Other datasets -> a nuScenes-format dataroot: Argoverse 2 (`import_av2`) and the KITTI object benchmark
(`import_kitti`). The tables are written by `writer.write_dataroot`, shared by both."""

from pointglip_data.importers.av2 import import_av2
from pointglip_data.importers.kitti import import_kitti
from pointglip_data.importers.settings import ImportSettings

__all__ = ["ImportSettings", "import_av2", "import_kitti"]

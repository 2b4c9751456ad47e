"""The detector's public API: lazy (no torch at import), every exported name resolves, every backend has the protocol."""

from __future__ import annotations

import subprocess
import sys

import pytest

import pointglip_data.detector as detector
from pointglip_data.detector.records import DetectorBackend


def test_import_loads_no_torch() -> None:
    code = "import sys, pointglip_data.detector as d; d.TrainConfig; d.DetectSettings; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "False"


@pytest.mark.parametrize("name", detector.__all__)
def test_every_exported_name_resolves(name: str) -> None:
    assert getattr(detector, name) is not None
    assert name in dir(detector)


def test_unknown_name_is_an_attribute_error() -> None:
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        detector.nope  # noqa: B018


def test_every_backend_class_has_the_protocol_members() -> None:
    pytest.importorskip("torch")
    from pointglip_data.detector.backends.hf_grounding_dino import GroundingDinoBackend
    from pointglip_data.detector.backends.hf_owlv2 import Owlv2Backend
    from pointglip_data.detector.baselines import DepthBlobBaseline, RandomBoxesBaseline
    from pointglip_data.detector.infer import BuiltinBackend

    for cls in (BuiltinBackend, GroundingDinoBackend, Owlv2Backend, DepthBlobBaseline, RandomBoxesBaseline):
        missing = [m for m in ("name", "known_names", "predict") if not hasattr(cls, m)]
        assert not missing, f"{cls.__name__} lacks {missing}"
        assert callable(cls.predict) and callable(cls.known_names)
    # a baseline instance is a DetectorBackend at run time too
    assert isinstance(DepthBlobBaseline(), DetectorBackend)

"""The run folder after a failed start: a config.json alone (what a run writes before its first epoch ends) does
not refuse the same command once its input is fixed."""

from __future__ import annotations

import json

import pytest

pytest.importorskip("torch")

from pointglip_data.detector.train import RUN_FILES, check_run_folder
from pointglip_data.errors import OutputError


def _check(out, **kw):
    args = dict(resume=False, overwrite=False, resume_point="last.pt", load_resume_point=dict, config={})
    args.update(kw)
    return check_run_folder(out, RUN_FILES, resumable=set(), data_record={}, **args)


def test_a_config_json_alone_is_a_run_that_never_started(tmp_path):
    (tmp_path / "config.json").write_text(json.dumps({"config": {}}))
    assert _check(tmp_path) is None
    with pytest.raises(OutputError, match="nothing to resume"):
        _check(tmp_path, resume=True)
    (tmp_path / "metrics.json").write_text("{}")  # an epoch ended: a run, refused without --resume / --overwrite
    with pytest.raises(OutputError, match="holds a training run"):
        _check(tmp_path)

"""`pointglip evaluate3d` end to end: the report folder, --json, and bad input (one line, exit code, nothing written)."""

from __future__ import annotations

import json
import math

import pytest
from evaluate3d_predictions import make_results, scene_samples

from pointglip_data.cli.main import main
from pointglip_data.evaluate3d import evaluate3d
from pointglip_data.synth import SynthConfig, generate


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth-e3d-cli")
    generate(SynthConfig(scenes=2, samples_per_scene=3, objects_per_scene=50, sweeps=False, camera_images=False), root)
    splits = json.loads((root / "v1.0-synth" / "splits.json").read_text())
    results = make_results(root, "v1.0-synth", scene_samples(root, "v1.0-synth", splits["synth_val"]), "perturbed", 0)
    path = root / "boxes3d.json"
    path.write_text(json.dumps(results))
    return root, path, results


def test_report_folder_and_json(data, tmp_path, capsys) -> None:
    root, path, _ = data
    out = tmp_path / "report"
    assert (
        main(
            [
                "evaluate3d",
                str(root),
                "-V",
                "v1.0-synth",
                "--results",
                str(path),
                "--split",
                "synth_val",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    table = capsys.readouterr().out
    assert "NDS" in table and "traffic_cone" in table
    summary = json.loads((out / "metrics_summary.json").read_text())
    ours = evaluate3d(root, "v1.0-synth", path, "synth_val").summary()
    assert summary["mean_ap"] == ours["mean_ap"] and summary["nd_score"] == ours["nd_score"]
    assert math.isnan(summary["label_tp_errors"]["traffic_cone"]["vel_err"])  # the devkit's NaN, kept
    assert (out / "metrics_details.json").is_file() and (out / "report.md").is_file()
    assert sorted(p.name for p in (out / "plots").iterdir())[-1] == "tp_errors.png"
    assert len(list((out / "plots").glob("pr_*.png"))) == 10
    assert "| NDS |" in (out / "report.md").read_text()
    # a second run needs --overwrite
    assert main(["evaluate3d", str(root), "--results", str(path), "--split", "synth_val", "--out", str(out)]) == 5
    assert "--overwrite" in capsys.readouterr().err
    # --json: the devkit-format summary on stdout, default split synth_val for a synthetic version
    assert main(["evaluate3d", str(root), "--results", str(path), "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert list(printed) == list(summary) and printed["mean_ap"] == summary["mean_ap"]


@pytest.mark.parametrize(
    "edit, split, code, message",
    [
        (lambda r: r["results"].popitem(), "synth_val", 9, "of the split is missing"),
        (lambda r: None, "synth_train", 9, "not in the split"),
        (lambda r: next(iter(r["results"].values())).append({"sample_token": "x"}), "synth_val", 9, "missing field"),
        (lambda r: None, "nope", 2, "neither an official split nor in"),
        (lambda r: None, "mini_val", 2, "needs a *mini version"),
    ],
)
def test_bad_input_one_line_and_nothing_written(data, tmp_path, capsys, edit, split, code, message) -> None:
    root, _, results = data
    results = json.loads(json.dumps(results))
    edit(results)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(results))
    out = tmp_path / "report"
    args = [str(root), "--results", str(path), "--split", split, "--out", str(out)]
    assert main(["evaluate3d", *args]) == code
    err = capsys.readouterr().err
    assert err.startswith("error: ") and message in err and err.count("\n") == 1 and "Traceback" not in err
    assert not out.exists()


def test_a_results_file_without_any_box_scores_zero(data, tmp_path, capsys) -> None:
    root, _, results = data
    empty = {"meta": results["meta"], "results": {token: [] for token in results["results"]}}
    path = tmp_path / "empty.json"
    path.write_text(json.dumps(empty))
    assert main(["evaluate3d", str(root), "--results", str(path), "--split", "synth_val", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["mean_ap"] == 0.0


def _report_args(data, out, *extra):
    root, path, _ = data
    return ["evaluate3d", str(root), "--results", str(path), "--split", "synth_val", "--out", str(out), *extra]


def test_out_folders_that_are_not_a_report_are_refused(data, tmp_path, capsys) -> None:
    cases = {
        "a user's file": ({"notes.txt": "mine"}, (), "holds files that are not an evaluate3d report (notes.txt)"),
        "a user's file, --overwrite": (
            {"notes.txt": "mine"},
            ("--overwrite",),
            "holds files that are not an evaluate3d report",
        ),
        "a user's report.md": ({"report.md": "my notes"}, (), "already holds a report (report.md); pass --overwrite"),
    }
    for label, (files, extra, message) in cases.items():
        out = tmp_path / label.replace(" ", "_").replace("'", "").replace(",", "")
        out.mkdir()
        for name, text in files.items():
            (out / name).write_text(text)
        assert main(_report_args(data, out, *extra)) == 5, label
        err = capsys.readouterr().err
        assert err.startswith(f"error: {out}: {message}") and err.count("\n") == 1, (label, err)
        assert {p.name: p.read_text() for p in out.iterdir()} == files, label  # nothing changed
    # an empty folder takes a report
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(_report_args(data, empty, "--no-plots")) == 0
    assert sorted(p.name for p in empty.iterdir()) == ["metrics_details.json", "metrics_summary.json", "report.md"]


def test_the_report_is_written_as_a_whole(data, tmp_path, capsys, monkeypatch) -> None:
    from pointglip_data.evaluate3d import report

    out = tmp_path / "report"
    real = report.atomic_write_text

    def interrupted(path, text, **kw):
        if path.name == "metrics_summary.json":  # the last file: plots, report.md and details are written
            raise KeyboardInterrupt
        return real(path, text, **kw)

    monkeypatch.setattr(report, "atomic_write_text", interrupted)
    assert main(_report_args(data, out)) == 130
    assert not out.exists() and not list(tmp_path.iterdir())  # absent, and no temporary left
    monkeypatch.setattr(report, "atomic_write_text", real)
    assert main(_report_args(data, out, "--no-plots")) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    monkeypatch.setattr(report, "atomic_write_text", interrupted)
    assert main(_report_args(data, out, "--overwrite")) == 130
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # the old report, whole
    monkeypatch.setattr(report, "atomic_write_text", real)
    # what a SIGKILL leaves (a temporary report beside, an old one moved aside, temporaries inside) goes on rerun
    (tmp_path / ".tmp-report.999").mkdir()
    (tmp_path / ".tmp-report.999" / "report.md").write_text("half")
    (tmp_path / ".old-report.999").mkdir()
    (out / ".tmp-metrics_summary.json.999-0.json").write_text("{")
    capsys.readouterr()
    assert main(_report_args(data, out, "--overwrite")) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report"]
    assert sorted(p.name for p in out.iterdir()) == [
        "metrics_details.json",
        "metrics_summary.json",
        "plots",
        "report.md",
    ]

"""What a newcomer meets on the command line: help without `<bool>` noise and with choices spelled out, the table
folder found without --version, -v kept as a warned old spelling, preview's --json / --quiet, `next:` hints, and a
refused rerun that prints its one line and nothing else."""

from __future__ import annotations

import json
import shutil

import pytest

from pointglip_data.convert import ConvertConfig, convert_dataset


def test_help_shows_choices_and_no_bool_metavar(cli, monkeypatch):
    monkeypatch.setenv("COLUMNS", "200")  # the widest choice list fits on one line
    r = cli("convert", "--help")
    assert r.code == 0
    assert "<bool>" not in r.out and "[png|sparse|both]" in r.out and "[weighted|zbuffer]" in r.out
    assert "-V" in r.out  # the table folder's short name
    r = cli("evaluate", "--help")
    assert r.code == 0 and "<bool>" not in r.out and "--prompted-only" in r.out
    # options whose values the library checks itself (its messages name them) show their choices too
    for command, choices in [
        (("train",), "[builtin|hf-grounding-dino]"),
        (("detect",), "[builtin|hf-grounding-dino|hf-owlv2|random-boxes|depth-blob]"),
        (("fewshot",), "[instances|images]"),
        (("lift",), "[cluster|baseline]"),
        (("pose", "estimate"), "[iou|centre|largest]"),
    ]:
        r = cli(*command, "--help")
        assert r.code == 0 and choices in r.out, (command, r.out[-400:])


def test_info_and_convert_find_the_only_table_folder(cli, tiny_synth, tmp_path):
    r = cli("info", tiny_synth, "-q")
    assert r.code == 0, r.err
    r = cli("info", tiny_synth, "--json")
    assert r.code == 0 and json.loads(r.out)["version"] == "v1.0-synth"
    r = cli("info", tiny_synth)
    assert "next: pointglip convert" in r.out and "--version v1.0-synth" in r.out
    r = cli("info", tiny_synth, "-v", "v1.0-synth", "-q")
    assert r.code == 0 and "-v for the table folder is deprecated" in r.err
    two = tmp_path / "two"
    shutil.copytree(tiny_synth / "v1.0-synth", two / "v1.0-synth")
    shutil.copytree(tiny_synth / "v1.0-synth", two / "v1.0-other")
    r = cli("info", two, "-q")
    assert r.code == 2 and "several table folders (v1.0-other, v1.0-synth)" in r.err


def test_a_refused_rerun_prints_one_line(cli, tiny_synth, tmp_path):
    out = tmp_path / "conv"
    convert_dataset(tiny_synth, "v1.0-synth", out, ConvertConfig(scale=0.25))
    r = cli("convert", tiny_synth, "--out", out, "--scale", "0.5")
    assert r.code == 5
    assert r.err.splitlines() == [r.err.strip()] and r.err.startswith("error: ") and "0/?" not in r.err
    assert r.out == ""


def test_preview_json_quiet_and_next_hint(cli, converted, tmp_path):
    out, manifest = converted
    r = cli("preview", out, "--out", tmp_path / "p.png", "--json")
    assert r.code == 0, r.err
    info = json.loads(r.out)
    assert info["sample_token"] == next(iter(manifest["keyframes"])) and len(info["cameras"]) == 6
    assert info["boxes"] >= 1 and (tmp_path / "p.png").is_file()
    r = cli("preview", out, "--out", tmp_path / "q.png", "-q")
    assert r.code == 0 and r.out == "" and r.err == ""
    r = cli("preview", out, "--out", tmp_path / "q.png", "--image-mode", "nope")
    assert r.code == 2


@pytest.mark.parametrize("mode", ["inverse", "turbo"])
def test_preview_picture_has_a_title_a_colour_bar_and_boxes_on_camera_images(converted, tmp_path, mode):
    import numpy as np

    from pointglip_data.convert.preview import preview_image

    out, manifest = converted
    token = next(iter(manifest["keyframes"]))
    with_cam, info = preview_image(out, token, image_mode=mode, with_camera=True)
    without, _ = preview_image(out, token, image_mode=mode, with_camera=False)
    assert with_cam.shape[1] == 2 * without.shape[1]  # a camera tile beside each depth tile
    assert info[0] == token and len(info[2]) == 6
    header, footer = with_cam[:40], with_cam[-58:]
    assert (header > 200).any()  # the title text
    bar = footer[10:30, 260:1160]
    assert np.ptp(bar.astype(int)) > 100  # the gradient spans the rendering


def test_bad_option_values_exit_2_without_a_traceback(cli, tiny_synth, tmp_path):
    for args in (
        ["convert", tiny_synth, "--out", tmp_path / "o", "--workers", "abc"],
        ["convert", tiny_synth, "--out", tmp_path / "o", "--format", "nope"],
        ["convert", tiny_synth, "--bogus"],
        ["convert"],
    ):
        r = cli(*args)
        assert r.code == 2 and "Traceback" not in r.err and "Error:" in r.err, args


def test_a_missing_camera_image_is_our_one_line_not_opencvs(tiny_synth, tmp_path, capfd):
    from pointglip_data.cli.main import main

    capfd.readouterr()
    code = main(["convert", str(tiny_synth), "--out", str(tmp_path / "o"), "--camera-images", "--scale", "0.25", "-q"])
    err = capfd.readouterr().err  # file-descriptor level: OpenCV logs from C++, past sys.stderr
    assert code == 3 and "camera image is missing or unreadable" in err
    assert "WARN" not in err and "imread_" not in err


def test_help_paragraphs_are_reflowed_for_rich_to_wrap():
    # typer keeps the source's line breaks (written at ~115 columns), which rich then wraps again: ragged at 80
    from pointglip_data.cli.console import reflow_help
    from pointglip_data.cli.main import build_app

    text = "First line\nstill first.\n\nA paragraph\nwritten on\nthree lines.\nExample: pointglip x\n\n\b\n  --a  kept\n  --b  as is"
    assert reflow_help(text) == (
        "First line still first.\n\nA paragraph written on three lines.\n\nExample: pointglip x\n\n\b\n  --a  kept\n  --b  as is"
    )
    app = build_app()
    infos = list(app.registered_commands)
    for group in app.registered_groups:
        infos += group.typer_instance.registered_commands
    assert len(infos) > 12
    for info in infos:
        for para in (info.help or "").split("\n\n"):
            if not para.startswith("\b"):
                assert "\n" not in para, (info.name, para)

"""One name per concept across commands: the shared options (cli/options.py) have the same flags, short names and
kinds in every command that takes them, and old spellings stay hidden aliases."""

from __future__ import annotations

import typer

from pointglip_data.cli.main import build_app

# The canonical spelling of each shared concept: its flags (long first) and whether it is an on/off flag.
SHARED = {
    "--json": (["--json"], True),
    "--quiet": (["--quiet", "-q"], True),
    "--overwrite": (["--overwrite"], True),
    "--workers": (["--workers", "-j"], False),
    "--seed": (["--seed"], False),
    "--score-threshold": (["--score-threshold"], False),
}
# Spellings that must not be shown (a hidden alias is fine).
OLD = {"--score-thr", "--json-out", "--workers-count", "--thr"}


def commands(group, prefix: str = "pointglip"):
    if hasattr(group, "commands"):
        for name, cmd in group.commands.items():
            yield from commands(cmd, f"{prefix} {name}")
    else:
        yield prefix, group


def test_shared_options_are_spelled_the_same_everywhere():
    app = typer.main.get_command(build_app())
    seen = {flag: 0 for flag in SHARED}
    for name, cmd in commands(app):
        for param in cmd.params:
            if getattr(param, "param_type_name", "") != "option":
                continue
            long = param.opts[0]
            if long in SHARED:
                flags, is_flag = SHARED[long]
                assert sorted(param.opts + param.secondary_opts) == sorted(flags), (name, param.opts)
                assert param.is_flag == is_flag, (name, long)
                seen[long] += 1
            if not param.hidden:
                assert not set(param.opts) & OLD, f"{name}: shows the old spelling {param.opts}"
    # The check looked at real commands: every shared option is used by at least one of them.
    assert all(seen.values()), seen
    assert seen["--json"] >= 5 and seen["--quiet"] >= 5


def test_detect_keeps_score_thr_as_a_hidden_alias():
    app = typer.main.get_command(build_app())
    detect = app.commands["detect"]
    by_flag = {p.opts[0]: p for p in detect.params if getattr(p, "param_type_name", "") == "option"}
    assert "--score-threshold" in by_flag and not by_flag["--score-threshold"].hidden
    assert by_flag["--score-thr"].hidden

"""Every command's ``--help`` reads the same way: flags show no value type, fixed choices are
listed, an option that several commands share has the same name, short flag, type and default
everywhere, and no command requires what the others default (``--scenario``)."""

from __future__ import annotations

from collections import defaultdict

import pytest
import typer
from typer._click.core import Context      # typer carries its own click
from typer.core import TyperGroup, TyperOption
from typer.testing import CliRunner

from dwqc_cli.cli import app
from dwqc_cli.cli.options import DEFAULT_SCENARIO

runner = CliRunner()
ROOT_CMD = typer.main.get_command(app)


def _commands(cmd=ROOT_CMD, path=()):
    """(path, click command) of the root and every command and subcommand."""
    yield path, cmd
    if isinstance(cmd, TyperGroup):
        for name, sub in sorted(cmd.commands.items()):
            yield from _commands(sub, (*path, name))


COMMANDS = list(_commands())
SHARED_HELP = {"--scenario", "--quiet", "--report"}     # the same words wherever they appear


def _help(path) -> str:
    r = runner.invoke(app, [*path, "--help"], env={"COLUMNS": "200"})
    assert r.exit_code == 0, r.output
    return r.output


def test_every_command_is_covered():
    names = {" ".join(p) for p, _ in COMMANDS}
    assert {"validate", "schema", "partition", "identify", "simulate", "batch", "report",
            "scenario new"} <= names
    # the choices of scenario new are listed as choices (not a free <str>)
    new = dict(COMMANDS)[("scenario", "new")]
    assert {p.opts[0] for p in new.params if isinstance(p, TyperOption)
            and p.type_descriptor.is_choice} >= {"--controller", "--mode", "--booster-type"}


@pytest.mark.parametrize("path, cmd", COMMANDS, ids=[" ".join(p) or "dwqc" for p, _ in COMMANDS])
def test_help_shows_no_type_for_flags_and_lists_choices(path, cmd):
    text = _help(path)
    assert "<bool>" not in text, text
    ctx = Context(cmd)
    for p in cmd.get_params(ctx):
        if not isinstance(p, TyperOption) or p.hidden:
            continue
        assert p.help, f"{' '.join(path)} {p.opts[0]}: no help"
        if p.is_flag:
            assert p.display_type_rich(ctx) is None, (path, p.opts)
        else:
            assert p.display_type_rich(ctx), (path, p.opts)      # what kind of value it takes
        if p.type_descriptor.is_choice:
            listed = "<" + "|".join(str(c) for c in p.type_descriptor.choices) + ">"
            assert listed in text, (path, p.opts, listed)


def test_shared_options_read_the_same_in_every_command():
    seen = defaultdict(list)
    for path, cmd in COMMANDS:
        ctx = Context(cmd)
        for p in cmd.get_params(ctx):
            if isinstance(p, TyperOption) and not p.hidden and p.opts[0] != "--help":
                seen[p.opts[0]].append((" ".join(path), p, ctx))
    shared = {name: uses for name, uses in seen.items() if len(uses) > 1}
    assert {"--scenario", "--out", "--workers", "--quiet", "--report"} <= set(shared)
    for name, uses in shared.items():
        first_cmd, first, first_ctx = uses[0]
        for where, p, ctx in uses[1:]:
            assert (p.opts, p.secondary_opts) == (first.opts, first.secondary_opts), (name, where)
            assert p.is_flag == first.is_flag, (name, where)
            assert p.display_type_rich(ctx) == first.display_type_rich(first_ctx), (name, where)
            if name != "--out":     # where each command writes is its own
                assert p.default == first.default, (name, where, first_cmd)
            if name in SHARED_HELP:
                assert p.help == first.help, (name, where, first_cmd)
    # the same parameter never goes by two option names
    by_dest = defaultdict(set)
    for uses in seen.values():
        for _, p, _ in uses:
            by_dest[p.name].add(tuple(p.opts))
    assert all(len(v) == 1 for v in by_dest.values()), {k: v for k, v in by_dest.items()
                                                         if len(v) > 1}


def test_scenario_defaults_alike_and_a_missing_default_is_one_line(tmp_path, monkeypatch):
    for path, cmd in COMMANDS:
        for p in cmd.params:
            if isinstance(p, TyperOption) and p.opts[0] == "--scenario":
                assert not p.required and p.default == DEFAULT_SCENARIO, path
    monkeypatch.chdir(tmp_path)         # no scenarios/ here
    for command in ("identify", "partition", "simulate"):
        r = runner.invoke(app, [command])
        assert r.exit_code == 2, (command, r.output)
        assert "no --scenario given" in r.output and "Traceback" not in r.output, r.output


def test_scenario_new_duration_needs_a_unit(tmp_path):
    from conftest import INP
    r = runner.invoke(app, ["scenario", "new", "--inp", str(INP), "-k", "2", "-m", "3",
                            "-o", str(tmp_path / "s.yaml"), "--duration", "24"])
    assert r.exit_code == 2 and "--duration" in r.output and "has no unit" in r.output, r.output
    assert not (tmp_path / "s.yaml").exists()
    r = runner.invoke(app, ["scenario", "new", "--inp", str(INP), "-k", "2", "-m", "3",
                            "-o", str(tmp_path / "s.yaml"), "--controller", "mpc"])
    assert r.exit_code == 2 and "rfmpc" in r.output, r.output


def test_scenario_new_missing_inp_points_at_the_option(tmp_path):
    r = runner.invoke(app, ["scenario", "new", "--inp", str(tmp_path / "nosuch.inp"), "-k", "2",
                            "-m", "3", "-o", str(tmp_path / "s.yaml")])
    lines = [ln for ln in r.output.strip().splitlines() if ln.strip()]
    assert r.exit_code == 2 and len(lines) == 1, r.output
    assert "nosuch.inp" in r.output and "--inp" in r.output and "'network:'" not in r.output
    assert not (tmp_path / "s.yaml").exists()


def test_a_negative_time_says_so(tmp_path):
    from conftest import INP
    r = runner.invoke(app, ["scenario", "new", "--inp", str(INP), "-k", "2", "-m", "3",
                            "-o", str(tmp_path / "s.yaml"), "--duration", "-6h"])
    assert r.exit_code == 2 and "negative" in r.output and "positive" in r.output, r.output
    from dwqc_cli.config.units import parse_seconds
    with pytest.raises(ValueError, match="negative"):
        parse_seconds("-6h")

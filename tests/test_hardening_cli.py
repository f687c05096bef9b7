"""The command line's shared helpers: plain-text messages, a public helper module, no cycles."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

from typer.testing import CliRunner

from omniform.cli import EXIT_BAD_INPUT, app

runner = CliRunner()
SRC = Path(__file__).resolve().parents[1] / "src" / "omniform"


def test_error_message_with_markup_characters_is_printed_as_text(tmp_path):
    bad = tmp_path / "[/x]" / "[bold]run"
    res = runner.invoke(app, ["plot", str(bad)])
    assert res.exit_code == EXIT_BAD_INPUT, res.output
    assert "[/x]" in res.output and "[bold]run" in res.output
    assert "Traceback" not in res.output


def test_scenario_name_with_markup_is_printed_as_text(tmp_path):
    res = runner.invoke(app, ["scenario", "check", str(tmp_path / "[red]missing[/].yaml")])
    assert res.exit_code == EXIT_BAD_INPUT
    assert "[red]missing[/].yaml" in res.output


def test_command_modules_import_only_the_public_helpers():
    """No command module reaches into omniform.cli for private names or into another command
    module: from the CLI each imports only public names of omniform.cli.common."""
    modules = sorted(p for p in (SRC / "cli").glob("*.py") if p.name not in ("__init__.py", "__main__.py", "common.py"))
    assert len(modules) >= 7, modules
    for path in modules:
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.level == 1:
                assert node.module == "common", (path.name, node.module)
                assert all(not a.name.startswith("_") for a in node.names), (path.name, [a.name for a in node.names])
            if isinstance(node, ast.ImportFrom) and node.level == 2:
                assert node.module != "cli" and not (node.module or "").startswith("cli."), (path.name, node.module)
                assert node.module is not None or all(a.name != "cli" for a in node.names), path.name


def test_command_module_imported_first_still_registers_everything():
    code = ("import omniform.cli.io, omniform.cli.campaign, omniform.cli.observability\n"
            "from omniform.cli import app\n"
            "import typer.main\n"
            "print(sorted(typer.main.get_command(app).commands))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    for name in ("simulate", "campaign", "log", "estimate", "observability", "scenario"):
        assert f"'{name}'" in out


def test_python_dash_m_entry_point():
    res = subprocess.run([sys.executable, "-m", "omniform.cli", "--help"], capture_output=True, text=True)
    assert res.returncode == 0 and "campaign" in res.stdout

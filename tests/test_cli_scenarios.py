"""The user's path through the README: list, copy, edit, check and run a scenario; field-level errors."""

import json

import yaml
from typer.testing import CliRunner

from omniform.cli import EXIT_BAD_INPUT, app
from omniform.cli.common import parse_trials
from omniform.scenarios import builtin_scenarios, load_scenario

runner = CliRunner()


def test_scenarios_lists_builtins():
    r = runner.invoke(app, ["scenarios", "--json"])
    assert r.exit_code == 0, r.output
    names = [row["name"] for row in json.loads(r.stdout)]
    assert names == sorted(builtin_scenarios()) and "paper-sim" in names
    r = runner.invoke(app, ["scenarios"])
    assert r.exit_code == 0 and "paper-sim" in r.stdout


def test_show_copy_edit_run(tmp_path):
    r = runner.invoke(app, ["scenario", "show", "paper-sim"])
    assert r.exit_code == 0, r.output
    assert r.stdout.startswith("# The simulation of Sec. V-A") and "3*pi/4" in r.stdout  # the file itself
    mine = tmp_path / "mine.yaml"
    mine.write_text(r.stdout.replace("duration: 40.0", "duration: 2.0").replace("name: paper-sim", "name: mine"))
    r = runner.invoke(app, ["scenario", "check", str(mine)])
    assert r.exit_code == 0 and "valid" in r.stdout
    out = tmp_path / "run"
    r = runner.invoke(app, ["simulate", "--scenario", str(mine), "-n", "1", "-o", str(out), "-q", "--no-figures"])
    assert r.exit_code == 0, r.output
    saved = yaml.safe_load((out / "scenario.yaml").read_text())
    assert saved["name"] == "mine" and saved["duration"] == 2.0 and (out / "log.mcap").is_file()


def test_show_resolved_reloads_to_the_same_scenario(tmp_path):
    r = runner.invoke(app, ["scenario", "show", "paper-sim", "--set", "controller.k=[[2, 3]]"])
    assert r.exit_code == 0, r.output
    path = tmp_path / "r.yaml"
    path.write_text(r.stdout)
    assert load_scenario(str(path)) == load_scenario("paper-sim", ["controller.k=[[2, 3]]"])


def _bad_file(tmp_path, old, new):
    text = (builtin_scenarios()["paper-sim"]).read_text()
    assert old in text
    path = tmp_path / "bad.yaml"
    path.write_text(text.replace(old, new))
    return str(path)


def test_field_level_errors_through_the_cli(tmp_path):
    cases = [
        # wrong type
        (["--set", "trials=many"], ["trials", "integer"]),
        (_bad_file(tmp_path, "process_noise: false", "process_noise: perhaps"), ["truth.process_noise", "bool"]),
        # out of range
        (["--set", "followers.d=[-0.1]"], ["followers.d.0", "greater than 0"]),
        (["--set", "estimator.process_noise_convention=sometimes"], ["process_noise_convention", "per-step", "of-z"]),
        # unknown key
        (["--set", "estimator.gain=3"], ["estimator.gain", "unknown key"]),
    ]
    for args, words in cases:
        for command in (["scenario", "check"], ["simulate", "-o", str(tmp_path / "never")]):
            if isinstance(args, str):
                full = command + [args] if command[0] == "scenario" else command + ["--scenario", args]
            else:
                full = command + (["paper-sim"] if command[0] == "scenario" else []) + args
            r = runner.invoke(app, full)
            assert r.exit_code == EXIT_BAD_INPUT, (full, r.output)
            assert all(w in r.output for w in words), (full, r.output)
            assert "Traceback" not in r.output
    unknown = _bad_file(tmp_path, "seed: 0", "seed: 0\nsede: 1")
    r = runner.invoke(app, ["scenario", "check", unknown])
    assert r.exit_code == EXIT_BAD_INPUT and "sede: unknown key" in r.output
    assert not (tmp_path / "never").exists()


def test_unknown_scenario_name_lists_builtins():
    r = runner.invoke(app, ["scenario", "show", "no-such"])
    assert r.exit_code == EXIT_BAD_INPUT and "paper-sim" in r.output


def test_parse_trials():
    assert parse_trials(None) == [0]
    assert parse_trials("0,3, 2-4") == [0, 3, 2, 4]
    for bad in ("a", "3-1", "-2"):
        try:
            parse_trials(bad)
        except ValueError:
            continue
        raise AssertionError(bad)


def test_log_refuses_trial_not_in_run(tmp_path):
    out = tmp_path / "run"
    assert runner.invoke(app, ["simulate", "-n", "1", "-o", str(out), "--set", "duration=0.2", "-q",
                               "--no-figures", "--no-log"]).exit_code == 0
    r = runner.invoke(app, ["log", str(out), "--trials", "4"])
    assert r.exit_code == EXIT_BAD_INPUT and "trial 4" in r.output
    r = runner.invoke(app, ["log", str(out), "--json"])
    assert r.exit_code == 0 and json.loads(r.stdout)["logs"][0].endswith("log.mcap")

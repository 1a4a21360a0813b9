"""``sg-stereo``: the dispatcher lists every sub-command, each one's ``--help`` works (in this process) and a bad
argument is one ``error:`` line with exit status 2 (subprocesses, no traceback); ``scripts/*.py`` run the same functions;
``sg-stereo env`` reports versions, threads, the CPU's bf16 support and CUDA.

Every sub-command is one module of ``sg_stereo/commands/``; no other module of the package parses arguments.
"""

from __future__ import annotations

import os
import runpy
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from helpers import run_main
from sg_stereo.commands import COMMANDS, command_main
from sg_stereo.commands import main as cli_main
from sg_stereo.commands.env import environment, format_environment

REPO = Path(__file__).resolve().parents[1]


def sg_stereo_command() -> list[str]:
    """The installed console script, else the module (a checkout that was not pip-installed)."""
    script = Path(sys.executable).parent / "sg-stereo"
    if script.is_file():
        return [str(script)]
    found = shutil.which("sg-stereo")
    return [found] if found else [sys.executable, "-m", "sg_stereo.cli"]


def run(*args: str, script: Path | None = None, cwd: Path | None = None) -> subprocess.CompletedProcess:
    pythonpath = os.pathsep.join(p for p in (str(REPO), os.environ.get("PYTHONPATH")) if p)
    env = dict(os.environ, PYTHONPATH=pythonpath, HF_HUB_OFFLINE="1", OMP_NUM_THREADS="1")
    cmd = [sys.executable, str(script)] if script else sg_stereo_command()
    return subprocess.run([*cmd, *args], capture_output=True, text=True, env=env, timeout=300, check=False,
                          cwd=cwd)


def assert_one_error_line(proc: subprocess.CompletedProcess, fragment: str = "") -> str:
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    assert "Traceback" not in proc.stderr, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("error: "), lines[0]
    assert fragment in lines[0], lines[0]
    return lines[0]


#: sub-command -> (a bad command line, a fragment of its error line)
BAD_ARGUMENTS = {
    "train": (["--lr", "abc"], "--lr"),
    "predict": (["--no-such-flag"], "the following arguments are required: left, right"),
    "evaluate": (["--model", "m", "--dataset", "nope", "--data-root", "x"], "--dataset"),
    "export": (["--no-such-flag"], "the following arguments are required: model, output"),
    "export-checkpoint": (["no-such-run", "out", "--step", "600"], "no-such-run: no such folder"),
    "convert": (["missing.ckpt", "out", "--backbone", "msnet2d"], "missing.ckpt"),
    "make-synthetic": (["out", "--num", "0"], "--num"),
    "env": (["--no-such-flag"], "unrecognized arguments"),
}


#: the sub-commands whose bad argument also runs as a real process (one per way of parsing: HfArgumentParser,
#: argparse with required positionals, the dispatcher's own); the rest run ``sg-stereo``'s ``main`` in this process
SUBPROCESS_CASES = ("train", "predict", "env")


def test_every_command_has_a_bad_argument_case():
    assert set(BAD_ARGUMENTS) == set(COMMANDS) == {"train", "predict", "evaluate", "export", "export-checkpoint", "convert",
                                                         "make-synthetic", "env"}


def test_every_command_is_one_module_of_the_command_layer():
    """One file per sub-command in sg_stereo/commands/, and argument parsing nowhere else in the package."""
    package = REPO / "sg_stereo"
    for name, (target, _) in COMMANDS.items():
        module = target.partition(":")[0]
        assert module == f"sg_stereo.commands.{name.replace('-', '_')}", (name, target)
        assert (package / "commands" / f"{name.replace('-', '_')}.py").is_file(), name
    outside = [str(p.relative_to(REPO)) for p in package.rglob("*.py")
               if "argparse" in p.read_text() and p.parent.name != "commands"]
    assert outside == [], f"argparse outside sg_stereo/commands/: {outside}"
    from sg_stereo import cli

    assert cli.main is cli_main  # the console script (sg_stereo.cli:main) is the dispatcher


def test_top_level_help_lists_every_command(capsys):
    code = run_main(cli_main, ["--help"])
    stdout = capsys.readouterr().out
    assert code == 0
    for name, (_, description) in COMMANDS.items():
        assert any(line.split()[:1] == [name] and description in line for line in stdout.splitlines()), name
    assert run_main(cli_main, ["no-such-command"]) == 2
    errors = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(errors) == 1 and errors[0].startswith("error: unknown command 'no-such-command'"), errors


@pytest.mark.parametrize("command", list(COMMANDS))
def test_command_help_and_bad_argument(command, tmp_path, capsys):
    # --help in this process (the dispatcher's own code path), the bad argument as a real process
    code = run_main(cli_main, [command, "--help"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "usage:" in captured.out and "Traceback" not in captured.err
    args, fragment = BAD_ARGUMENTS[command]
    if command in SUBPROCESS_CASES:  # the installed command as a real process: exit status, no traceback
        assert_one_error_line(run(command, *args, cwd=tmp_path), fragment)  # relative paths stay in tmp_path
        return
    with pytest.MonkeyPatch.context() as patch:  # the same dispatcher in this process
        patch.chdir(tmp_path)
        code = run_main(cli_main, [command, *args])
    captured = capsys.readouterr()
    assert code == 2, (code, captured.err)
    assert "Traceback" not in captured.err
    errors = [line for line in captured.err.splitlines() if line.strip()]
    assert len(errors) == 1 and errors[0].startswith("error: ") and fragment in errors[0], captured.err


SCRIPTS = {"train": "train.py", "evaluate": "evaluate.py", "convert": "convert_official.py",
           "make-synthetic": "make_synthetic.py", "export-checkpoint": "export_checkpoint.py"}


@pytest.mark.parametrize("command", list(SCRIPTS))
def test_scripts_are_thin_wrappers_of_the_same_function(command):
    namespace = runpy.run_path(str(REPO / "scripts" / SCRIPTS[command]), run_name="not_main")
    assert namespace["main"] is command_main(command)


def test_script_and_command_report_the_same_error(tmp_path, capsys):
    """The script as a real process, the sub-command through the dispatcher in this process."""
    args = [str(tmp_path / "out"), "--num", "2", "--test-fraction", "2"]
    script_line = assert_one_error_line(run(*args, script=REPO / "scripts" / "make_synthetic.py"), "--test-fraction")
    assert run_main(cli_main, ["make-synthetic", *args]) == 2
    assert [line for line in capsys.readouterr().err.splitlines() if line.strip()] == [script_line]


def test_make_synthetic_in_process(tmp_path, capsys):
    assert cli_main(["make-synthetic", str(tmp_path / "s"), "--num", "3", "--height", "32", "--width", "64", "--no-progress"]) == 0
    assert "wrote 2 train + 1 test pairs" in capsys.readouterr().out
    assert cli_main(["make-synthetic", str(tmp_path / "s"), "--num", "3"]) == 2  # not empty, no --overwrite
    assert capsys.readouterr().err.startswith("error: ")


def test_env(capsys):
    env = environment()
    for key in ("sg_stereo", "torch", "transformers", "accelerate", "datasets", "numpy", "opencv"):
        assert env["versions"][key], key
    assert env["torch_threads"] >= 1
    assert isinstance(env["fast_bf16_cpu"], bool) and isinstance(env["cuda_available"], bool)
    assert env["cpu"]
    text = format_environment(env)
    for fragment in ("torch threads", "bf16 on cpu", "cuda", "cpu capability"):
        assert fragment in text
    assert cli_main(["env", "--json"]) == 0
    import json

    assert json.loads(capsys.readouterr().out)["versions"]["torch"] == env["versions"]["torch"]

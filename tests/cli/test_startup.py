"""The command line's structure keeps start-up light: ``--help``/``--version`` of every (sub)command load
no heavy library, ``evaluate-results`` never loads torch, and every subcommand's help shows an example.
Timings live in benchmarks/cli_startup.py, not here."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

import monodiff9d
from monodiff9d.cli.main import SUBCOMMANDS, build_parser, main

HEAVY = ("torch", "torchvision", "numpy", "scipy", "matplotlib", "diffusers", "transformers", "timm", "PIL")


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    actions = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(actions[0].choices) if actions else {}


def _commands() -> list[list[str]]:
    """Every command line that has its own parser: each subcommand, and each action of one that has them."""
    commands = []
    for name, p in _subparsers(build_parser()).items():
        commands.append([name])
        commands += [[name, action] for action in _subparsers(p)]
    return commands


def _run_fresh(code: str) -> subprocess.CompletedProcess[str]:
    """Run ``code`` in a fresh interpreter that imports this checkout's monodiff9d."""
    src = str(Path(monodiff9d.__file__).resolve().parents[1])
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([src, *filter(None, [os.environ.get("PYTHONPATH")])])}
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True, env=env)


def test_every_subcommand_module_registers_one_command():
    names = list(_subparsers(build_parser()))
    assert len(names) == len(SUBCOMMANDS) == len(set(names))
    assert [n.replace("-", "_") for n in names] == list(SUBCOMMANDS)


def test_help_and_version_import_no_heavy_library():
    r = _run_fresh(
        f"""
        import argparse, contextlib, io, json, sys
        from monodiff9d.cli.main import build_parser

        def subparsers(p):
            acts = [a for a in p._actions if isinstance(a, argparse._SubParsersAction)]
            return dict(acts[0].choices) if acts else {{}}

        parser = build_parser()
        argvs = [["--help"], ["--version"]]
        for name, p in subparsers(parser).items():
            argvs.append([name, "--help"])
            argvs += [[name, action, "--help"] for action in subparsers(p)]
        codes = []
        for argv in argvs:
            with contextlib.redirect_stdout(io.StringIO()):
                try:
                    parser.parse_args(argv)
                    codes.append(None)
                except SystemExit as e:
                    codes.append(e.code)
        heavy = sorted({{m.split(".")[0] for m in sys.modules}} & set({HEAVY!r}))
        print(json.dumps({{"argvs": argvs, "codes": codes, "heavy": heavy}}))
        """
    )
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert len(out["argvs"]) > len(SUBCOMMANDS)  # every subcommand and its actions were parsed
    assert set(out["codes"]) == {0}
    assert out["heavy"] == []


def test_evaluate_results_process_does_not_import_torch(tmp_path):
    r = _run_fresh(
        f"""
        import contextlib, io, sys
        import numpy as np
        from monodiff9d.cli.main import main
        from monodiff9d.evaluation.results import save_results_dir
        from monodiff9d.evaluation.simulate import simulate_results

        save_results_dir({str(tmp_path / "res")!r}, simulate_results(4, np.random.default_rng(0)))
        with contextlib.redirect_stdout(io.StringIO()):
            rc = main(["evaluate-results", {str(tmp_path / "res")!r}, "--out", {str(tmp_path / "rep")!r}])
        print(rc, sorted({{m.split(".")[0] for m in sys.modules}} & {{"torch", "torchvision", "scipy"}}))
        """
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["0", "[]"]
    assert (tmp_path / "rep" / "ap_curves.png").is_file()


@pytest.mark.parametrize("argv", _commands(), ids=" ".join)
def test_every_subcommand_help_shows_an_example(argv, capsys):
    with pytest.raises(SystemExit) as e:
        main([*argv, "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: monodiff9d {' '.join(argv)}")
    lines = out.splitlines()
    k = next(i for i, line in enumerate(lines) if line in ("example:", "examples:"))
    assert lines[k + 1].lstrip().startswith(("monodiff9d ", "torchrun "))


def test_main_maps_interrupts_and_library_errors_to_exit_codes(monkeypatch, capsys):
    import monodiff9d.cli.env as env_cli

    def interrupted(args):
        raise KeyboardInterrupt

    monkeypatch.setattr(env_cli, "run", interrupted)
    assert main(["env"]) == 130
    assert capsys.readouterr().err.strip() == "monodiff9d env: interrupted by SIGINT; nothing half-written is left"

    def terminated(args):
        import signal

        from monodiff9d.training.interrupt import Interrupted

        raise Interrupted(signal.SIGTERM)  # what a SIGTERM raises in every command (main runs it under the handler)

    monkeypatch.setattr(env_cli, "run", terminated)
    assert main(["env"]) == 143
    assert capsys.readouterr().err.strip() == "monodiff9d env: interrupted by SIGTERM; nothing half-written is left"

    def bad(args):
        raise FileNotFoundError("weights/x.pt: no such file")

    monkeypatch.setattr(env_cli, "run", bad)
    assert main(["env"]) == 2
    assert capsys.readouterr().err == "monodiff9d env: error: weights/x.pt: no such file\n"


def test_light_constants_have_one_definition():
    from monodiff9d import constants
    from monodiff9d.data import frames
    from monodiff9d.geometry import boxes, camera

    assert boxes.IOU_VARIANTS is constants.IOU_VARIANTS == ("legacy", "aabb", "obb")
    assert frames.DATA_ENV is constants.DATA_ENV
    assert camera.Intrinsics(*constants.CAMERA25_INTRINSICS) == camera.CAMERA25
    assert camera.Intrinsics(*constants.REAL275_INTRINSICS) == camera.REAL275

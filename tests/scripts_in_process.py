"""Runs a script of ``scripts/`` in the test's own process, as ``python scripts/NAME ARGS``
would run it, without a new interpreter, by calling the package's ``main(argv)`` that the
script calls (a study's script: its own ``main``): importing torch and Drake again costs 2-3 s a
script on the fastest CPU and twice that on the slowest. What a real process alone can show
(signals, ``kill -9``, resource limits, torchrun) stays in a subprocess in its test."""

import ast
import contextlib
import dataclasses
import importlib
import importlib.util
import io
import os
import sys
import traceback

import torch

from sepn_drake.config import REPO_ROOT


@dataclasses.dataclass
class ScriptResult:
    """What ``subprocess.run(..., capture_output=True, text=True)`` gives a test."""

    returncode: int
    stdout: str
    stderr: str


def script_main(path):
    """The ``main`` a script runs: the one it imports from the package (``from
    sepn_drake.X import main``), or a study script's own."""
    tree = ast.parse(path.read_text())
    for node in tree.body:
        if isinstance(node, ast.ImportFrom) and node.module.startswith("sepn_drake") \
                and any(a.name == "main" for a in node.names):
            return importlib.import_module(node.module).main
    spec = importlib.util.spec_from_file_location(f"study_script_{path.stem}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    if not callable(getattr(module, "main", None)):
        raise AssertionError(f"{path} neither imports a package main nor defines main(argv)")
    return module.main


def run_script(name: str, *args, cwd=REPO_ROOT, env: dict | None = None,
               check: bool = False) -> ScriptResult:
    """``scripts/<name>`` (or a path from the repository root, for a study's script) with
    ``args``: its exit status, stdout and stderr. An exception that escapes the script is
    printed as the interpreter prints it, with status 1, so a test can assert that none
    did ("Traceback" not in stderr)."""
    path = REPO_ROOT / name if "/" in name else REPO_ROOT / "scripts" / name
    out, err = io.StringIO(), io.StringIO()
    saved = sys.argv, os.getcwd(), dict(os.environ), torch.get_num_threads()
    sys.argv = [str(path), *map(str, args)]
    os.environ.update(env or {})
    os.chdir(cwd)
    code = 0
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = script_main(path)(list(map(str, args))) or 0
            except SystemExit as e:  # as the interpreter reads sys.exit's argument
                if e.code is None or isinstance(e.code, int):
                    code = e.code or 0
                else:
                    print(e.code, file=sys.stderr)
                    code = 1
            except Exception:  # noqa: BLE001 - reported as a real process would
                traceback.print_exc()
                code = 1
    finally:
        sys.argv = saved[0]
        os.chdir(saved[1])
        os.environ.clear()
        os.environ.update(saved[2])
        torch.set_num_threads(saved[3])
    result = ScriptResult(code, out.getvalue(), err.getvalue())
    if check and code != 0:
        raise AssertionError(f"scripts/{name} exited with {code}:\n{result.stderr[-3000:]}")
    return result

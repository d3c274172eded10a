"""The library raises its own errors (advjax.errors); the command-line tools map them to exit codes."""

import ast
import glob
import os

import pytest

from advjax.io import checkpoint
from advjax.run import cli
from advjax.io import runs
from advjax.errors import DataError, InputError
from tests.helpers import ROOT

TOOLS = {"advjax/run/cli.py", "advjax/deploy/__main__.py"}  # the command-line layer: parsers and exit codes


def test_no_library_module_raises_the_command_line_error_or_imports_the_cli_for_it():
    offenders = []
    for path in glob.glob(os.path.join(ROOT, "advjax", "**", "*.py"), recursive=True):
        rel = os.path.relpath(path, ROOT)
        if rel in TOOLS:
            continue
        tree = ast.parse(open(path).read())
        for node in ast.walk(tree):
            if isinstance(node, ast.Name) and node.id == "UsageError":
                offenders.append(f"{rel}:{node.lineno}")
            if isinstance(node, ast.ImportFrom) and node.module == "advjax.run.cli" and any(
                    a.name == "UsageError" for a in node.names):
                offenders.append(f"{rel}:{node.lineno}")
    assert not offenders, offenders


@pytest.mark.parametrize("error, status", [(InputError("bad flag"), 2), (cli.UsageError("bad flag"), 2),
                                           (DataError("corrupt"), 1), (ValueError("corrupt"), 1),
                                           (FloatingPointError("nan"), 1)])
def test_the_tools_map_the_library_errors_to_exit_codes(error, status, capsys):
    def body():
        raise error

    assert cli.exit_status(body) == status
    err = capsys.readouterr().err
    assert err == f"error: {error}\n"


def test_the_library_raises_input_and_data_errors(tmp_path):
    with pytest.raises(InputError, match="not a run directory"):
        checkpoint.read_config(str(tmp_path))
    (tmp_path / "config.json").write_text("{not json")
    with pytest.raises(DataError, match="corrupt or from another version"):
        checkpoint.read_config(str(tmp_path))
    with pytest.raises(InputError, match="does not exist"):
        runs.load(str(tmp_path / "policy_protagonist.npz"))
    (tmp_path / "policy_protagonist.npz").write_bytes(b"not a zip")
    with pytest.raises(DataError, match="not a readable advjax policy export"):
        runs.load(str(tmp_path / "policy_protagonist.npz"))

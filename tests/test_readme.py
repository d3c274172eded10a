"""The README is a short user's guide whose commands, flags and links work; docs/ links resolve.

Fast: reads text files and builds train.py's and evaluate.py's argument parsers (imports, no MJX compile).
"""

from __future__ import annotations

import glob
import os
import re
import tomllib

import pytest

from tests.helpers import ROOT

README = os.path.join(ROOT, "README.md")
MAX_LINES = 150
MAIN_COMMAND = "python train.py --task DClawTurnFixed --algo adv-sac --alpha 0.6"
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")  # [text](target) and ![alt](target)
IMAGE = re.compile(r"!\[[^\]]*\]\(([^)\s]+)\)")
FLAG = re.compile(r"(?<![\w-])--[a-z][a-z0-9]*(?:-[a-z0-9]+)*")


def read(path: str) -> str:
    with open(path, encoding="utf-8") as f:
        return f.read()


def markdown_files() -> list[str]:
    return [README] + sorted(glob.glob(os.path.join(ROOT, "docs", "*.md")))


def code_lines(text: str) -> list[str]:
    """The lines inside fenced code blocks, comments after `#` dropped, stripped."""
    lines, inside = [], False
    for line in text.splitlines():
        if line.lstrip().startswith("```"):
            inside = not inside
            continue
        if inside:
            lines.append(line.split(" #")[0].strip())
    return lines


def slug(heading: str) -> str:
    """GitHub's anchor for a heading: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"[`*_]", "", heading.strip().lower())
    return re.sub(r"[^\w\- ]", "", text).replace(" ", "-")


def anchors(path: str) -> set[str]:
    text = re.sub(r"```.*?```", "", read(path), flags=re.S)
    return {slug(m.group(1)) for m in re.finditer(r"^#+\s+(.+)$", text, flags=re.M)}


def relative_links(path: str) -> list[str]:
    text = re.sub(r"```.*?```", "", read(path), flags=re.S)
    return [t for t in LINK.findall(text) if not re.match(r"[a-z][a-z0-9+.-]*:", t) and not t.startswith("#")]


def test_readme_is_short():
    n = len(read(README).splitlines())
    assert n <= MAX_LINES, f"README.md has {n} lines; at most {MAX_LINES} (reference goes to docs/, numbers to benchmarks/RESULTS.md)"


def test_readme_names_the_main_command():
    assert MAIN_COMMAND in code_lines(read(README))


def test_readme_names_both_test_commands():
    lines = code_lines(read(README))
    assert 'python -m pytest -m "not slow"' in lines, "the quick tier's command"
    assert "python -m pytest" in lines, "the full suite's command"


def test_readme_names_both_set_up_commands_with_real_extras():
    installs = [line for line in code_lines(read(README)) if line.startswith("pip install -e ")]
    extras_of = [set(re.findall(r"\[([^\]]*)\]", line)[0].split(",")) if "[" in line else set() for line in installs]
    assert any("cuda" not in e for e in extras_of), "the CPU install (no cuda extra)"
    assert any("cuda" in e for e in extras_of), "the GPU install (the cuda extra)"
    with open(os.path.join(ROOT, "pyproject.toml"), "rb") as f:
        declared = set(tomllib.load(f)["project"]["optional-dependencies"])
    for extras in extras_of:
        assert extras <= declared, f"extras {sorted(extras - declared)} are not in pyproject.toml ({sorted(declared)})"


def test_readme_has_no_separate_fetch_step():
    assert "python -m envs.robel" not in code_lines(read(README)), "ROBEL's model is fetched on first use"


def test_readme_links_the_results_and_an_image_of_the_project():
    links = {os.path.normpath(t.split("#")[0]) for t in relative_links(README)}
    assert "benchmarks/RESULTS.md" in links
    assert os.path.join("results", "README.md") in links
    images = [t for t in IMAGE.findall(read(README)) if not re.match(r"[a-z]+:", t)]
    assert images, "README.md shows no picture"
    for image in images:
        assert os.path.isfile(os.path.join(ROOT, image)), f"README.md's image {image} is not in the repository"


@pytest.mark.parametrize("path", markdown_files(), ids=lambda p: os.path.relpath(p, ROOT))
def test_relative_links_point_at_files_that_exist(path):
    broken = []
    for target in relative_links(path):
        file, _, anchor = target.partition("#")
        full = os.path.normpath(os.path.join(os.path.dirname(path), file))
        if not os.path.exists(full):
            broken.append(target)
        elif anchor and full.endswith(".md") and anchor not in anchors(full):
            broken.append(f"{target} (no such heading)")
    assert not broken, f"{os.path.relpath(path, ROOT)}: broken links {broken}"


@pytest.fixture(scope="module")
def cli_flags() -> set[str]:
    import evaluate
    import train

    return set(train.make_parser()._option_string_actions) | set(evaluate.build_parser()._option_string_actions)


def test_every_flag_in_the_readme_is_a_flag_of_train_or_evaluate(cli_flags):
    named = set(FLAG.findall(read(README)))
    assert MAIN_COMMAND.split()[2] in named  # the pattern sees flags at all
    unknown = sorted(named - cli_flags)
    assert not unknown, f"README.md names flags that neither train.py nor evaluate.py accepts: {unknown}"


RESULTS_INDEX = os.path.join(ROOT, "results", "README.md")
# A command: a backticked span that runs python or bash (after env settings, taskset, `P=...;` and the like).
INDEX_COMMAND = re.compile(r"(?<![\w./-])(?:python3?|bash)\s")
INDEX_COMMIT = re.compile(r"\b[Cc]ommits? `?[0-9a-f]{7,40}\b")
INDEX_SCRIPT = re.compile(r"(?<![\w.-])(?:(?:benchmarks|advjax|envs|docs|tests|results)/[\w./-]+\.(?:py|sh)|train\.py|evaluate\.py)\b")


def index_rows() -> list[str]:
    """The index's rows: each folder's line under "## Folders" and every body row of its tables."""
    rows, section = [], ""
    for line in read(RESULTS_INDEX).splitlines():
        if line.startswith("## "):
            section = line[3:].strip()
        elif section == "Folders" and line.startswith("- `"):
            rows.append(line)
        elif line.startswith("|") and not re.match(r"\|\s*(?:Date\s*\||-)", line):
            rows.append(line)
    return rows


def test_results_index_names_every_results_folder():
    index = read(RESULTS_INDEX)
    folders = sorted(d for d in os.listdir(os.path.join(ROOT, "results"))
                     if os.path.isdir(os.path.join(ROOT, "results", d)))
    missing = [d for d in folders if f"{d}/" not in index]
    assert not missing, f"results/README.md does not index {missing}"
    listed = {m.group(1) for row in index_rows() for m in [re.match(r"- `([^`/]+)/`", row)] if m}
    unlisted = [d for d in folders if d not in listed]
    assert not unlisted, f"results/README.md's Folders list has no line for {unlisted}"


def has_command(row: str) -> bool:
    """Whether one of the row's backticked spans (paired left to right) runs python or bash."""
    return any(INDEX_COMMAND.search(span) for span in re.findall(r"`([^`]*)`", row))


def test_results_index_says_how_every_row_was_made():
    rows = index_rows()
    assert len(rows) > 40, f"found only {len(rows)} rows in results/README.md"  # the parser sees the rows at all
    unrecorded = [row[:100] for row in rows if "not recorded" in row.lower()]
    assert not unrecorded, f"results/README.md rows that say 'not recorded': {unrecorded}"
    assert "not recorded" not in read(RESULTS_INDEX).lower(), "results/README.md says 'not recorded'"
    bare = [row[:100] for row in rows
            if not has_command(row) and not (INDEX_COMMIT.search(row) and INDEX_SCRIPT.search(row))]
    assert not bare, f"results/README.md rows with neither a python/bash command nor a commit and script: {bare}"


def test_results_index_row_checks_tell_a_command_from_none():
    assert has_command("| x | `taskset -c 0 python evaluate.py RUN --episodes 100` |")
    assert has_command("| x | `ALGOS=sac bash benchmarks/run_dclaw_gpu.sh pop` |")
    assert not has_command("| x | `benchmarks/sac_updates.py --batch-sizes 256` |")
    assert not has_command("| x | `sac_updates.py` run with python `--updates 20` |")  # python outside the spans
    assert INDEX_COMMIT.search("commit 3a9b1a8, script") and not INDEX_COMMIT.search("commit message")
    assert INDEX_SCRIPT.search("script `benchmarks/env_throughput.py`")
    assert not INDEX_SCRIPT.search("`results/perf_gpu/sac_updates.json`")

"""The documentation: the site builds strictly, and every racer command in it is a valid Hydra command line of an
existing config (its overrides compose, no key outside the schema)."""

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

import racer.explain.__main__  # noqa: F401  (stores explain_schema)
from racer.conf import register, unknown_keys

ROOT = Path(__file__).resolve().parents[1]
PAGES = sorted((ROOT / "docs").rglob("*.md")) + [ROOT / "README.md"]
ENTRY = re.compile(r"(?:\.venv/bin/)?python -m racer\.(train|evaluate|tune|explain|league)\b(.*)")
CONFIGS = {"train": "train", "evaluate": "evaluate", "tune": "tune", "explain": "explain", "league": "league"}


def commands() -> list[tuple[str, str, list[str]]]:
    """(where, entry point, overrides) of every racer Hydra command in a code block or inline code of the docs."""
    found = []
    for page in PAGES:
        text = page.read_text().replace("\\\n", " ")  # a command continued over lines
        for line_no, line in enumerate(text.splitlines(), 1):
            for chunk in re.findall(r"`([^`]+)`", line) or [line]:
                match = ENTRY.search(chunk)
                if not match:
                    continue
                rest = match.group(2).split(" #")[0].split("&&")[0].split("|")[0]
                try:
                    words = shlex.split(rest)
                except ValueError:
                    continue  # a sentence quoting part of a command
                overrides = [w for w in words if "=" in w and not w.startswith("-")]
                found.append((f"{page.relative_to(ROOT)}:{line_no}", match.group(1), overrides))
    return found


def test_the_docs_hold_commands_to_check():
    assert len(commands()) > 50


@pytest.mark.parametrize("where, entry, overrides", commands(), ids=lambda v: v if isinstance(v, str) else None)
def test_each_documented_command_composes(where, entry, overrides):
    register()
    sweeps = [o for o in overrides if re.search(r"=[^\[\]]*,", o) and not o.startswith("'")]
    given = [o for o in overrides if o not in sweeps and not o.startswith("hydra.")]
    given += [o.split("=", 1)[0] + "=" + o.split("=", 1)[1].split(",")[0] for o in sweeps]  # a sweep's first value
    # a value to fill in (RUN, <run>), or an Optuna sweeper's search space (interval(a, b), tag(log, ...))
    placeholders = [o for o in given if re.search(r"=(RUN|DIR|FILE|PATH|X|N|P|M|T|CAR|NAME|HOST:PORT)\b|<|\w\(", o)]
    given = [o for o in given if o not in placeholders]
    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        cfg = compose(CONFIGS[entry], overrides=given)
    assert unknown_keys(cfg) == [], f"{where}: {unknown_keys(cfg)}"


def test_the_site_builds_strictly(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
                          cwd=ROOT, capture_output=True, text=True, timeout=300,
                          env={**os.environ, "NO_MKDOCS_2_WARNING": "1"})  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]


def test_published_tables_are_included_as_the_experiments_wrote_them():
    """docs/results/NAME/TABLE.md are experiments' --publish output: each names the command that wrote it, and
    one place of one page includes it (``--8<-- "results/NAME/TABLE.md"``: a republish rewrites the file, so a
    second, older results entry would show the newer figures under its own text); every include names a file
    that exists."""
    published = sorted((ROOT / "docs" / "results").rglob("*.md"))
    assert published
    includes = [name for page in PAGES for name in re.findall(r'^--8<-- "([^"]+)"$', page.read_text(), flags=re.M)]
    included = set(includes)
    assert included and all((ROOT / "docs" / name).is_file() for name in included), included
    assert len(includes) == len(included), sorted({name for name in includes if includes.count(name) > 1})
    for table in published:
        assert table.read_text().split("\n")[2].startswith("Written by `python experiments/"), table
        assert str(table.relative_to(ROOT / "docs")) in included, f"{table} is published but no page includes it"

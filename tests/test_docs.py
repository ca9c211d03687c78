"""The docs a newcomer reads: every relative link and anchor resolves, no placeholder, machine path or dumped
table is left in the text, and every ``python -m src.*`` command they show composes (as ``--cfg job`` would)."""

from __future__ import annotations

import re
import shlex
from collections.abc import Iterator
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.errors import ConfigCompositionException, MissingConfigException

import src.config.schema  # noqa: F401  (the typed config in Hydra's ConfigStore)

ROOT = Path(__file__).resolve().parents[1]
PAGES = sorted([ROOT / "README.md", ROOT / "CONTRIBUTING.md", *(ROOT / "docs").glob("*.md")])
LINK = re.compile(r"(?<!!)\[[^\]]*\]\(([^)\s]+)\)|!\[[^\]]*\]\(([^)\s]+)\)")


def anchors(page: Path) -> set[str]:
    """GitHub's anchors of a page's headings: lower case, punctuation dropped but hyphens, spaces as hyphens."""
    found: set[str] = set()
    in_code = False
    for line in page.read_text().splitlines():
        if line.startswith("```"):
            in_code = not in_code
        if in_code or not line.startswith("#"):
            continue
        text = line.lstrip("#").strip().lower()
        slug = re.sub(r"[^\w\- ]", "", text).replace(" ", "-")
        found.add(slug)
    return found


def _prose(page: Path) -> str:
    """The page without its code blocks and inline code."""
    text = re.sub(r"```.*?```", "", page.read_text(), flags=re.S)
    return re.sub(r"`[^`]*`", "", text)


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_relative_link_and_anchor_resolves(page):
    for match in LINK.finditer(_prose(page)):
        target = match.group(1) or match.group(2)
        if re.match(r"[a-z]+:", target):  # http:, https:, mailto:
            continue
        path, _, anchor = target.partition("#")
        file = (page.parent / path).resolve() if path else page
        assert file.exists(), f"{page.name}: {target} does not exist"
        if anchor and file.suffix == ".md":
            assert anchor in anchors(file), f"{page.name}: no heading #{anchor} in {file.name}"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_no_placeholder_machine_path_or_dumped_table(page):
    text = page.read_text()
    assert not re.search(r"\bthe X\b|\bTODO\b|\bTBD\b|XXX", text), page.name
    assert not re.search(r"/work/|/root/|/home/\w+|/tmp/pytest", text), page.name  # a path of one machine
    assert not re.search(r"\[\d+ rows x \d+ columns\]", text), page.name  # a pandas DataFrame printed


COMMAND = re.compile(r"python -m src\.(train|report|evaluate|reproduce|beyond|seeds)\b([^`|\n]*)")


def commands(page: Path) -> Iterator[tuple[str, str]]:
    """(config name, arguments) of each ``python -m src.<command>`` the page shows, in code or in prose."""
    for line in page.read_text().replace("\\\n", " ").splitlines():
        for match in COMMAND.finditer(line):
            yield match.group(1), match.group(2)


def overrides(arguments: str) -> list[str]:
    """A command's overrides as one job of it: a shell comment, ``-m``, optional ``[key=value]`` parts and
    ``...`` dropped, ``<placeholder>``s made a word, an ``N`` or ``ID`` value 0, each sweep at its first value."""
    words = shlex.split(re.sub(r"<[^>]*>", "X", arguments), comments=True)
    words = [re.sub(r"=(N|ID)$", "=0", w) for w in words if w != "-m" and not w.startswith("[") and "..." not in w]
    parsed = OverridesParser.create().parse_overrides(words)
    return [f"{o.get_key_element()}={next(o.sweep_string_iterator())}" if o.is_sweep_override() else o.input_line
            for o in parsed]  # fmt: skip


SHOWN = [(page, name, arguments) for page in PAGES for name, arguments in commands(page)]


def test_the_docs_show_every_command():
    assert {name for _, name, _ in SHOWN} == {"train", "report", "evaluate", "reproduce", "beyond", "seeds"}


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_command_the_docs_show_composes(page):
    """Each command's config composes with its overrides: every key exists, every value has its key's type, and
    every config group option is there. A study's best-params file is left out: a study writes it."""
    shown = [(name, arguments) for p, name, arguments in SHOWN if p == page and "<sweep dir>" not in arguments]
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        for name, arguments in shown:
            try:
                compose(name, overrides(arguments), return_hydra_config=True)
            except Exception as error:
                pytest.fail(f"{page.name}: python -m src.{name}{arguments.rstrip()}: {error}")


@pytest.mark.parametrize(
    "arguments", ["agent.lrr=0.1", "seed=three", "env=nowhere", "-m 'replay.capacity=range(50,100,50)' agent.lr=x"]
)
def test_a_command_that_would_fail_fails_the_check(arguments):
    refused = (ConfigCompositionException, MissingConfigException)
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"), pytest.raises(refused):
        compose("train", overrides(arguments), return_hydra_config=True)


def test_a_shown_command_becomes_one_job():
    arguments = " -m 'replay.capacity=range(50,1000,50)' agent.batch_size=10,50 [out=DIR] seed=N  # a comment"
    assert overrides(arguments) == ["replay.capacity=50", "agent.batch_size=10", "seed=0"]

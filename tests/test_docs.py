"""The documentation is reference: every relative link resolves, and the README and the engine
page stay within their size budgets (issue 30; dated measurements go to benchmarks/results/)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = sorted(
    [ROOT / "README.md", ROOT / "CHANGES.md", *ROOT.glob("docs/**/*.md"), *ROOT.glob("benchmarks/*/*.md")]
)
# [text](target) and ![alt](target); the target ends at the first space or closing parenthesis.
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
FENCE = re.compile(r"^```.*?^```", re.M | re.S)


def _links(text: str) -> list[str]:
    text = FENCE.sub("", text)  # code blocks hold shell and Python, not links
    text = re.sub(r"`[^`\n]*`", "", text)  # nor does inline code
    return LINK.findall(text)


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_resolves(page: Path) -> None:
    broken = []
    for target in _links(page.read_text(encoding="utf-8")):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target) or target.startswith("#"):
            continue  # a URL scheme or an anchor on the same page
        path = target.split("#", 1)[0]
        if not (page.parent / path).exists():
            broken.append(target)
    assert not broken, f"{page.relative_to(ROOT)}: links that do not resolve: {broken}"


@pytest.mark.parametrize(("page", "limit"), [("README.md", 15_000), ("docs/engine.md", 25_000)])
def test_reference_pages_stay_within_their_budget(page: str, limit: int) -> None:
    size = len((ROOT / page).read_text(encoding="utf-8"))
    assert size <= limit, (
        f"{page} has {size:,} characters (budget {limit:,}): move dated measurements to "
        "benchmarks/results/<benchmark>.md or CHANGES.md and keep the page a reference"
    )


def test_each_results_file_is_named_after_a_benchmark_or_tool() -> None:
    names = {p.stem for p in [*ROOT.glob("benchmarks/*.py"), *ROOT.glob("tools/*.py")]}
    names.add("tests")  # the test suite's own durations
    strays = [p.name for p in (ROOT / "benchmarks" / "results").glob("*.md") if p.stem not in names]
    assert not strays, f"benchmarks/results/ files not named after a benchmark: {strays}"

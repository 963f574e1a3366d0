"""tools/mutation.py: the scratch copy keeps every source file, the groups file is valid, and a
sample of mutants is a seeded uniform draw."""

from __future__ import annotations

import importlib.util
import random
import shutil
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("dcgame_mutation_tool", ROOT / "tools" / "mutation.py")
tool = importlib.util.module_from_spec(spec)
spec.loader.exec_module(tool)


def test_the_scratch_copy_keeps_every_source_file_and_drops_top_level_results(tmp_path: Path) -> None:
    # "results*" once dropped src/dcgame/engine/results.py too, so no test could import dcgame
    src = ROOT / "src" / "dcgame"
    copied = tmp_path / "copy"
    shutil.copytree(src, copied, ignore=tool.IGNORE)
    want = {p.relative_to(src) for p in src.rglob("*.py") if "__pycache__" not in p.parts}
    assert Path("engine/results.py") in want
    assert {p.relative_to(copied) for p in copied.rglob("*.py")} == want
    assert tool.IGNORE(str(tool.ROOT), ["results-motor", "src", ".git"]) == {"results-motor", ".git"}


def test_every_group_names_existing_modules_and_tests() -> None:
    groups = tool.load_groups()
    assert {"linalg", "observers", "runner", "preflight"} <= set(groups)
    for spec_ in groups.values():
        for module in spec_["modules"]:
            assert (ROOT / module).is_file(), module
        for test in spec_["tests"]:
            if test.startswith("tests/"):
                assert (ROOT / test.split("::")[0]).is_file(), test


def test_a_sample_is_a_seeded_uniform_draw_from_the_sorted_names() -> None:
    names = [f"dcgame.m.x_f__mutmut_{i}" for i in range(50)]
    shuffled = random.Random(3).sample(names, len(names))
    sample = tool.sample_names(shuffled, 10, seed=14)
    assert sample == sorted(random.Random(14).sample(sorted(names), 10))  # order of input irrelevant
    assert len(set(sample)) == 10 and set(sample) <= set(names)
    assert tool.sample_names(names, 80, seed=1) == sorted(names)  # fewer than asked: all of them

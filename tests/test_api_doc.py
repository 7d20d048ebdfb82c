"""docs/api.md's examples, run in order from the repository's root, as a reader would."""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOC = ROOT / "docs" / "api.md"


def _blocks() -> list[str]:
    return re.findall(r"^```python\n(.*?)^```$", DOC.read_text(), flags=re.M | re.S)


def test_the_doc_has_examples() -> None:
    assert len(_blocks()) >= 6


@pytest.mark.timeout(240)
def test_api_doc_examples_run(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # The examples use paths relative to the root; their outputs go to a temporary copy of
    # the folders they read, so the work tree is left as it was.
    (tmp_path / "scenarios").symlink_to(ROOT / "scenarios")
    monkeypatch.chdir(tmp_path)
    namespace: dict[str, object] = {}
    for i, block in enumerate(_blocks()):
        code = compile(block, f"{DOC.name}[block {i}]", "exec")
        exec(code, namespace)
    assert (tmp_path / "out" / "api-case2" / "summary.json").is_file()
    assert (tmp_path / "out" / "api-case2-dist" / "session.mcap").is_file()
    assert os.getcwd() == str(tmp_path)

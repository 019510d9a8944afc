"""docs/ARCHITECTURE.md agrees with the code: the values it quotes are the code's
(docs/architecture_facts.py writes them), it names every shared module, and its stage
protocol lists every member of ``pipeline.stage.Stage``."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "ARCHITECTURE.md"


def _facts_module():
    spec = importlib.util.spec_from_file_location("architecture_facts",
                                                  ROOT / "docs" / "architecture_facts.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_quoted_values_are_the_codes() -> None:
    facts = _facts_module()
    text = DOC.read_text()
    assert len(facts.named(text)) >= 10
    assert facts.render(text) == text, \
        "docs/ARCHITECTURE.md is stale: run `python docs/architecture_facts.py`"
    from stages.common.ceiling import CeilingFrameSpec

    assert f"<!-- fact:pitch_m -->{CeilingFrameSpec().pitch_m:.3f}<!-- /fact -->" in text


def test_every_shared_module_is_named() -> None:
    text = DOC.read_text()
    missing = [f"{p.parent.name}/{p.name}" for d in ("stages/common", "pipeline")
               for p in sorted((ROOT / d).glob("*.py"))
               if p.name not in ("__init__.py", "__main__.py")
               and not re.search(rf"\b{re.escape(p.name)}\b", text)]
    assert missing == [], f"docs/ARCHITECTURE.md does not name {missing}"


def test_the_stage_protocol_lists_every_member_of_stage() -> None:
    from pipeline.stage import Stage

    block = DOC.read_text().split("class Stage:", 1)[1].split("```", 1)[0]
    members = [n for n in vars(Stage) if not n.startswith("_")]
    assert len(members) >= 8
    missing = [n for n in members if not re.search(rf"\b{n}\b", block)]
    assert missing == [], f"the Stage block of docs/ARCHITECTURE.md omits {missing}"

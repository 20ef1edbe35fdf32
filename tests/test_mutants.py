"""The mutation list of scripts/mutants.py stays applicable: every mutant's original text occurs
exactly once in its module (a refactor that moves it shows here, not as an 'invalid' row of the
next mutation run), and every mutant changes something."""

import importlib.util
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("mutants_script", ROOT / "scripts" / "mutants.py")
mutants = importlib.util.module_from_spec(spec)
sys.modules["mutants_script"] = mutants  # dataclasses look their module up there
spec.loader.exec_module(mutants)


def test_every_listed_mutant_applies_once():
    for m in mutants.MUTANTS:
        source = (ROOT / m.module).read_text()
        assert source.count(m.original) == 1, (m.module, m.why)
        assert m.mutant != m.original, m.why
        for path in m.tests.split():
            if path.startswith("tests/"):
                assert (ROOT / path).is_file(), (m.why, path)


def test_unknown_module_is_one_clear_error():
    import pytest

    with pytest.raises(SystemExit, match="has no listed mutants"):
        mutants.main(["--module", "nowhere.py"])

"""The mutation list (scripts/mutants.toml, read by scripts/mutants.py) stays applicable: every mutant's original text occurs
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


def test_a_damaged_list_is_one_clear_error(tmp_path):
    import pytest

    listed = tmp_path / "mutants.toml"
    listed.write_text('[selections]\nquick = "tests/test_env.py"\n\n[[mutant]]\nmodule = "a.py"\n'
                      'original = "x"\nmutant = "y"\ntests = "quick"\nwhy = "z"\n')
    assert mutants.load_mutants(listed)[0].tests == "tests/test_env.py"  # a selection's name resolves
    listed.write_text('[[mutant]]\nmodule = "a.py"\noriginal = "x"\nmutant = "y"\ntests = "tests/t.py"\n')
    with pytest.raises(SystemExit, match="mutant 1 needs module, original, mutant, tests and why.*why"):
        mutants.load_mutants(listed)

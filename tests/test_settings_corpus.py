"""A corpus of malformed settings files, each rejected with the expected field named (CLI exit 2)."""
from pathlib import Path

import pytest

from lbdnn.cli import main
from lbdnn.experiments import load_toml
from lbdnn.errors import SettingsError

CORPUS = sorted((Path(__file__).parent / "settings_corpus").glob("*.toml"))


def expected_field(path):
    first = path.read_text().splitlines()[0]
    assert first.startswith("# expect-field: ")
    return first.split(": ", 1)[1].strip()


def test_corpus_is_large():
    assert len(CORPUS) >= 40


@pytest.mark.parametrize("path", CORPUS, ids=lambda p: p.stem)
def test_rejected_with_field_named(path):
    field = expected_field(path)
    with pytest.raises(SettingsError) as info:
        load_toml(path)
    assert info.value.field == field, str(info.value)
    assert str(info.value).startswith(field)


@pytest.mark.parametrize("path", CORPUS[::5], ids=lambda p: p.stem)
def test_cli_exits_2_and_names_field(path, capsys):
    assert main(["run", str(path), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert expected_field(path) in err and "Traceback" not in err

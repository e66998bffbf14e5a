"""laserkit bench: every registered benchmark is importable with the entry points the command calls."""

import importlib
import inspect

import pytest

from laserkit.cli.cmd_bench import BENCHES
from laserkit.cli.main import main


@pytest.mark.parametrize("name", sorted(BENCHES))
def test_every_benchmark_has_run_and_markdown(name):
    mod = importlib.import_module(BENCHES[name])
    assert "quick" in inspect.signature(mod.run).parameters
    assert callable(mod.markdown)


def test_unknown_benchmark_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["bench", "nonesuch"])
    assert exc.value.code == 2
    assert "invalid choice" in capsys.readouterr().err

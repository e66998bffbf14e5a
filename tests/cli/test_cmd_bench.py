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


def test_figures_are_drawn_from_the_result_into_the_directory(tmp_path, monkeypatch, capsys):
    """--figures hands the benchmark's own result to its plot and reports the files on stderr."""
    mod = importlib.import_module(BENCHES["markers"])
    result = {"experiments": {}, "summary": [], "quick": True}
    seen = {}

    def plot(res, out_dir):
        seen["args"] = (res, out_dir)
        path = tmp_path / "figs" / "markers_x.png"
        path.write_bytes(b"png")
        return [str(path)]

    monkeypatch.setattr(mod, "run", lambda quick=False, progress=None: result)
    monkeypatch.setattr(mod, "markdown", lambda res: "| table |")
    monkeypatch.setattr(mod, "plot", plot)
    assert main(["bench", "markers", "--quick", "--figures", str(tmp_path / "figs")]) == 0
    out = capsys.readouterr()
    assert seen["args"] == (result, str(tmp_path / "figs"))
    assert "| table |" in out.out and "figure: " + str(tmp_path / "figs" / "markers_x.png") in out.err


def test_figures_for_a_benchmark_without_any_is_an_input_error(tmp_path, capsys):
    assert main(["bench", "stripes", "--quick", "--figures", str(tmp_path)]) == 2
    assert "draws no figures" in capsys.readouterr().err


def test_an_unwritable_figures_directory_fails_before_the_run(tmp_path, monkeypatch, capsys):
    mod = importlib.import_module(BENCHES["markers"])
    ran = []
    monkeypatch.setattr(mod, "run", lambda quick=False, progress=None: ran.append(1) or {})
    (tmp_path / "file").write_text("not a directory")
    assert main(["bench", "markers", "--quick", "--figures", str(tmp_path / "file" / "figs")]) == 2
    assert "--figures" in capsys.readouterr().err and not ran

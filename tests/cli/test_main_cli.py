import pytest

from gs3lam import __version__
from gs3lam.cli.main import main


def test_version(capsys):
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"gs3lam {__version__}"


def test_unknown_tool_names_the_tools(capsys):
    assert main(["nope"]) == 2
    err = capsys.readouterr().err
    assert "unknown tool 'nope'" in err and "run" in err


def test_dispatches_to_run():
    with pytest.raises(SystemExit):  # argparse: --config or --resume is required
        main(["run"])

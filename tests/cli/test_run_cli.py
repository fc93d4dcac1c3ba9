"""gs3lam-run's handling of bad input: exit status 2, one clear message on stderr that names
the key, file or folder at fault, and no work done (nothing written, no sequence opened)."""

from __future__ import annotations

import pytest

import gs3lam.cli.run as cli


@pytest.fixture(autouse=True)
def no_work(monkeypatch, tmp_path):
    """Run in an empty folder, and fail the test if a run gets as far as opening its data."""
    monkeypatch.chdir(tmp_path)

    def forbidden(*args, **kwargs):
        raise AssertionError("the run started working despite the bad input")

    monkeypatch.setattr(cli, "open_sequence", forbidden)
    monkeypatch.setattr(cli, "Slam", forbidden)


def fails(capsys, argv: list[str]) -> str:
    """Runs main(argv), checks the exit status 2 and returns the one-line stderr message."""
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("gs3lam-run: error: "), err
    assert len(err.splitlines()) == 1, err  # a message, not a traceback
    return err


def nothing_written(tmp_path) -> bool:
    return not any(tmp_path.iterdir())


def test_bad_value_names_the_key(capsys, tmp_path):
    err = fails(capsys, ["--config", "demo", "tracking.iterations=-1"])
    assert "tracking.iterations" in err and ">= 0" in err and "-1" in err
    assert nothing_written(tmp_path)  # not even the default outputs/demo folder


def test_wrong_type_names_the_key_and_the_expected_type(capsys):
    err = fails(capsys, ["--config", "demo", "tracking.iterations=abc"])
    assert "tracking.iterations" in err and "integer" in err and "'abc'" in err


def test_unknown_section_suggests_the_closest(capsys, tmp_path):
    err = fails(capsys, ["--config", "demo", "trackng.iterations=3"])
    assert "trackng" in err and "did you mean tracking" in err
    assert nothing_written(tmp_path)


def test_unknown_key_suggests_the_closest(capsys):
    err = fails(capsys, ["--config", "demo", "tracking.iteration=3"])
    assert "'tracking.iteration'" in err and "tracking.iterations" in err


def test_malformed_override(capsys):
    err = fails(capsys, ["--config", "demo", "tracking.iterations"])
    assert "tracking.iterations" in err and "key.sub=value" in err


def test_missing_config_file_is_named(capsys, tmp_path):
    missing = tmp_path / "nowhere" / "my_run.yaml"
    err = fails(capsys, ["--config", str(missing)])
    assert str(missing) in err and "not found" in err


def test_misspelt_packaged_config_suggests_the_name(capsys):
    err = fails(capsys, ["--config", "dmeo"])
    assert "'dmeo'" in err and "did you mean demo" in err


def test_bad_key_in_a_config_file_names_file_and_key(capsys, tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("inherit_from: demo\nmapping:\n  iteratons: 3\n", encoding="utf-8")
    err = fails(capsys, ["--config", str(path)])
    assert str(path) in err and "mapping.iteratons" in err and "mapping.iterations" in err


def test_unwritable_output_folder_is_reported_before_any_work(capsys, tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    target = blocker / "run"  # cannot be created, even by root
    err = fails(capsys, ["--config", "demo", "--output", str(target)])
    assert str(target) in err and "not writable" in err


def test_nearly_full_disk_is_reported_before_any_work(capsys, tmp_path, monkeypatch):
    class Usage:
        total, used, free = 10 * 2**30, 10 * 2**30 - 2**20, 2**20

    monkeypatch.setattr(cli.shutil, "disk_usage", lambda path: Usage())
    err = fails(capsys, ["--config", "demo", "--output", str(tmp_path / "run")])
    assert "MiB free" in err and str(tmp_path / "run") in err


def test_resume_of_a_folder_without_a_run(capsys, tmp_path):
    err = fails(capsys, ["--resume", str(tmp_path / "no_such_run")])
    assert str(tmp_path / "no_such_run" / "config.yaml") in err


def test_config_and_resume_are_exclusive_and_one_is_required(capsys):
    for argv in ([], ["--config", "demo", "--resume", "x"]):
        with pytest.raises(SystemExit) as exc:
            cli.main(argv)
        assert exc.value.code == 2
    assert "--config" in capsys.readouterr().err

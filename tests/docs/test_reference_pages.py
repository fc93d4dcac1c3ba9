"""The generated reference pages match the code, and the generator covers what it claims."""

from __future__ import annotations

import inspect
from pathlib import Path

import pytest

import gs3lam
from gs3lam.config import Config, iter_schema
from gs3lam.docs.__main__ import main as docs_main
from gs3lam.docs.__main__ import pages
from gs3lam.docs.api_reference import native_constants
from gs3lam.docs.docstring import docstring_markdown, section_entries
from gs3lam.rasterizer import reference

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("name", ["api.md", "config.md"])
def test_committed_page_matches_generated(name):
    path = ROOT / "docs" / name
    generated = pages(ROOT)[path]
    committed = path.read_text() if path.is_file() else ""
    assert committed == generated, (
        f"docs/{name} is out of date with the code: run `python -m gs3lam.docs` and commit it"
    )


def test_check_mode_reports_a_stale_page(tmp_path, capsys):
    (tmp_path / "csrc" / "core").mkdir(parents=True)
    (tmp_path / "csrc" / "core" / "common.h").write_text(
        (ROOT / "csrc" / "core" / "common.h").read_text()
    )
    assert docs_main(["--root", str(tmp_path), "--check"]) == 1
    assert "out of date" in capsys.readouterr().err
    assert docs_main(["--root", str(tmp_path)]) == 0
    assert docs_main(["--root", str(tmp_path), "--check"]) == 0
    (tmp_path / "docs" / "config.md").write_text("hand edit\n")
    assert docs_main(["--root", str(tmp_path), "--check"]) == 1


def test_every_rasterize_argument_is_documented():
    documented = [name for name, _ in section_entries(gs3lam.rasterize, "Args")]
    assert documented == list(inspect.signature(gs3lam.rasterize).parameters)
    fields = [name for name, _ in section_entries(gs3lam.RasterOutput, "Attributes")]
    assert fields == list(gs3lam.RasterOutput.__dataclass_fields__)


def test_rasterize_docstring_has_every_section():
    text = docstring_markdown(gs3lam.rasterize)
    for title in ("Args", "Returns", "Gradients", "Numerics", "Backends", "Performance",
                  "Raises", "Example"):  # fmt: skip
        assert f"#### {title}" in text


def test_native_constants_match_the_reference_renderer():
    """csrc/core/common.h and reference.py carry the same numbers (DESIGN §3)."""
    checked = 0
    for c in native_constants(ROOT):
        if hasattr(reference, c.python_name):
            value = eval(c.expression.replace("f", ""), {})  # "1.0f / 255.0f" -> 1/255
            assert getattr(reference, c.python_name) == pytest.approx(value, rel=1e-7), c
            checked += 1
    assert checked >= 5


def test_config_page_lists_every_key_with_its_default():
    text = pages(ROOT)[ROOT / "docs" / "config.md"]
    for f in iter_schema(Config):
        if not f.is_section:
            assert f"| `{f.key}` |" in text, f.key
    assert "| `tracking.iterations` | an integer | `40` |" in text
    assert "`mapping.keyframe_strategy=lckm`" in text


def test_docstring_table_escapes_pipes_and_rejects_orphan_lines():
    def good():
        """Summary.

        Args:
            x: a | b, continued
                here.
        """

    assert "| `x` | a &#124; b, continued here. |" in docstring_markdown(good)

    def no_name():
        """Summary.

        Args:
            just text
        """

    def orphan():
        """Summary.

        Args:
                continued before any entry
            x: text
        """

    with pytest.raises(ValueError, match="without 'name:'"):
        docstring_markdown(no_name)
    with pytest.raises(ValueError, match="before any entry"):
        docstring_markdown(orphan)


def test_rasterize_docstring_example_runs():
    import doctest

    import gs3lam.rasterizer.api as api

    runner = doctest.DocTestRunner(optionflags=doctest.NORMALIZE_WHITESPACE)
    for test in doctest.DocTestFinder().find(api.rasterize, "rasterize", globs={}):
        runner.run(test)
    result = runner.summarize(verbose=False)
    assert result.attempted >= 8 and result.failed == 0


def test_generator_outside_a_checkout_says_where_to_run_it(tmp_path):
    with pytest.raises(FileNotFoundError, match="from a gs3lam checkout"):
        docs_main(["--root", str(tmp_path), "--check"])

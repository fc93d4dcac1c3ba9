"""benchmarks/cuda_ab.sh: its order of work and what it writes, with `python`, `ncu` and
`nvidia-smi` replaced by scripts that log their calls (no build, no GPU)."""

import os
import shutil
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
SCRIPT = REPO / "benchmarks" / "cuda_ab.sh"

# Logs each call with the build it sees; the bench prints a table row naming that build.
FAKE_PYTHON = """#!/usr/bin/env bash
echo "$(basename "$PYTHONPATH") $*" >> "$CALLS"
case "$*" in
  *"import gs3lam"*) [ -z "$SHADOWED" ] || { echo "gs3lam imports from elsewhere" >&2; exit 1; };;
  *gs3lam.cli.bench*) echo "gs3lam           1,000   1200x680      0.5 $(basename "$PYTHONPATH")";;
  *pytest*) echo "3 passed";;
esac
"""

# Logs its call as python does, and prints a report's lines for the build it profiles.
FAKE_NCU = """#!/usr/bin/env bash
site=$(basename "$PYTHONPATH")
echo "$site ncu $*" >> "$CALLS"
echo "    Duration                         us       7$(echo "${site#site}" | tr AB 12)0.00"
echo "    Branch Efficiency                   %        79.19"
"""

pytestmark = pytest.mark.skipif(shutil.which("bash") is None, reason="needs bash")


def fake_path(tmp_path: Path) -> dict:
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    fakes = (
        ("python", FAKE_PYTHON),
        ("ncu", FAKE_NCU),
        ("nvidia-smi", "#!/bin/sh\necho fake GPU\n"),
    )
    for name, text in fakes:
        (bin_dir / name).write_text(text)
        (bin_dir / name).chmod(0o755)
    env = dict(os.environ, PATH=f"{bin_dir}:{os.environ['PATH']}", CALLS=str(tmp_path / "calls"))
    env.update(OUT=str(tmp_path / "out"), AB_WORK=str(tmp_path / "work"), ROUNDS="2", N="1000")
    return env


def source_tree(path: Path) -> Path:
    path.mkdir()
    (path / "pyproject.toml").write_text("")
    return path


def test_usage_error_names_the_argument(tmp_path):
    r = subprocess.run(["bash", str(SCRIPT), str(tmp_path)], capture_output=True, text=True)
    assert r.returncode == 2
    assert "BASELINE_SOURCE_DIR" in r.stderr


@pytest.mark.parametrize("test_a, tested", [("0", ["siteB"]), ("1", ["siteB", "siteA"])])
def test_builds_both_then_interleaves_rounds_and_tests(tmp_path, test_a, tested):
    base = tmp_path / "base"
    (base / "tests").mkdir(parents=True)
    (base / "configs").mkdir()
    (base / "pyproject.toml").write_text("")
    env = dict(fake_path(tmp_path), TEST_A=test_a)
    r = subprocess.run(["bash", str(SCRIPT), str(base)], env=env, capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    calls = (tmp_path / "calls").read_text().splitlines()
    builds = [c for c in calls if " -m pip install " in c]
    assert sorted(c.split()[-1] for c in builds) == sorted([str(base), str(REPO)])
    benches = [c.split()[0] for c in calls if "gs3lam.cli.bench" in c]
    assert benches == ["siteA", "siteB", "siteA", "siteB"]
    assert all("--n 1000" in c for c in calls if "gs3lam.cli.bench" in c)
    assert [c.split()[0] for c in calls if " -m pytest " in c] == tested
    assert [c.split()[0] for c in calls if "profile_stages.py" in c] == ["siteA", "siteB"]
    out = tmp_path / "out"
    # The device returns at most 8 files: the script keeps to five.
    assert sorted(p.name for p in out.iterdir()) == [
        "bench.log", "build.log", "profile.log", "summary.txt", "tests.log",
    ]  # fmt: skip
    summary = (out / "summary.txt").read_text()
    rows = [line.split()[0] for line in summary.splitlines() if "1200x680" in line]
    assert rows == ["A1", "B1", "A2", "B2"]  # each round's table row, once
    assert "3 passed" in summary


def test_further_trees_are_built_timed_profiled_and_tested_like_b(tmp_path):
    base, other = source_tree(tmp_path / "base"), source_tree(tmp_path / "other")
    env = dict(fake_path(tmp_path), ROUNDS="1")
    r = subprocess.run(
        ["bash", str(SCRIPT), str(base), str(other)], env=env, capture_output=True, text=True
    )
    assert r.returncode == 0, r.stdout + r.stderr
    calls = (tmp_path / "calls").read_text().splitlines()
    builds = sorted(c.split()[-1] for c in calls if " -m pip install " in c)
    assert builds == sorted([str(base), str(REPO), str(other)])
    assert [c.split()[0] for c in calls if "gs3lam.cli.bench" in c] == ["siteA", "siteB", "siteC"]
    assert [c.split()[0] for c in calls if " -m pytest " in c] == ["siteB", "siteC"]
    assert [c.split()[0] for c in calls if "profile_stages.py" in c] == ["siteA", "siteB", "siteC"]
    # Tests come last, after every measurement: a run cut short still has the profiles.
    steps = [c for c in calls if "profile_stages.py" in c or " -m pytest " in c]
    assert [" -m pytest " in c for c in steps] == [False, False, False, True, True]
    summary = (tmp_path / "out" / "summary.txt").read_text()
    assert [line.split()[0] for line in summary.splitlines() if "1200x680" in line] == [
        "A1", "B1", "C1",
    ]  # fmt: skip


def test_a_tree_without_pyproject_is_refused_by_name(tmp_path):
    base = source_tree(tmp_path / "base")
    r = subprocess.run(
        ["bash", str(SCRIPT), str(base), str(tmp_path / "missing")], capture_output=True, text=True
    )
    assert r.returncode == 2
    assert "missing has no pyproject.toml" in r.stderr


def test_ncu_profiles_the_forward_blend_of_each_build_and_tests_can_be_skipped(tmp_path):
    base = source_tree(tmp_path / "base")
    env = dict(fake_path(tmp_path), NCU="1", TEST_B="0", PROFILE_N="")
    r = subprocess.run(["bash", str(SCRIPT), str(base)], env=env, capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    calls = (tmp_path / "calls").read_text().splitlines()
    assert not [c for c in calls if " -m pytest " in c or "profile_stages.py" in c]
    ncu = [c for c in calls if " ncu " in c]
    assert [c.split()[0] for c in ncu] == ["siteA", "siteB"]
    assert all("regex:blend_forward" in c and "--n 3000000" in c for c in ncu)
    out = tmp_path / "out"
    assert sorted(p.name for p in out.iterdir()) == ["bench.log", "build.log", "ncu.log",
                                                     "summary.txt"]  # fmt: skip
    summary = (out / "summary.txt").read_text().splitlines()
    # Each build's own report line, once, and none of the lines it does not keep.
    assert [line.split()[:2] + line.split()[-1:] for line in summary if "Duration" in line] == [
        ["A", "Duration", "710.00"], ["B", "Duration", "720.00"],
    ]  # fmt: skip
    assert not [line for line in summary if "Branch" in line]


def test_stops_when_a_build_is_not_what_imports(tmp_path):
    base = source_tree(tmp_path / "base")
    env = dict(fake_path(tmp_path), SHADOWED="1")
    r = subprocess.run(["bash", str(SCRIPT), str(base)], env=env, capture_output=True, text=True)
    assert r.returncode == 1
    assert "gs3lam imports from elsewhere" in (tmp_path / "out" / "summary.txt").read_text()
    assert "gs3lam.cli.bench" not in (tmp_path / "calls").read_text()


def test_no_rounds_builds_and_profiles_only(tmp_path):
    base = source_tree(tmp_path / "base")
    env = dict(fake_path(tmp_path), ROUNDS="0", TEST_B="0")
    r = subprocess.run(["bash", str(SCRIPT), str(base)], env=env, capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    calls = (tmp_path / "calls").read_text()
    assert "gs3lam.cli.bench" not in calls and " -m pytest " not in calls
    assert calls.count("profile_stages.py") == 2

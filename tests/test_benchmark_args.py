"""The benchmarks refuse a bad argument with one usage line naming it, before any work starts and without touching
``docs/benchmarks.md`` (an empty median or a dead worker was a traceback before; ``accuracy.py --report`` on an
empty work folder replaced the docs' accuracy tables with empty ones)."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

CASES = [
    ("model_speed.py", ["--repeats", "0"], "--repeats 0: expected at least 1"),
    ("model_speed.py", ["--min-seconds", "nan"], "--min-seconds nan: expected a finite number"),
    ("model_speed.py", ["--batch", "0"], "--batch 0: expected at least 1 object"),
    ("model_speed.py", ["--threads", "-1"], "--threads -1: expected 0"),
    ("model_speed.py", ["--presets", "paper,bogus"], "unknown 'bogus'; expected some of ['compact', 'paper']"),
    ("end_to_end.py", ["--repeats", "0"], "--repeats 0: expected at least 1 frame"),
    ("end_to_end.py", ["--threads", "-1"], "--threads -1: expected 0"),
    ("end_to_end.py", ["--baseline-src", "no/such/dir"], "no monodiff9d package there"),
    ("accuracy.py", ["--budget-minutes", "nan"], "--budget-minutes nan: expected a finite number"),
    ("accuracy.py", ["--steps", "0"], "--steps 0: expected at least 1 training step"),
    ("accuracy.py", ["--report"], "no finished runs in"),
    ("mask_noise.py", ["--draws", "0"], "--draws 0: expected at least 1"),
    ("mask_noise.py", ["--segmenter", "no/such.pt"], "--segmenter no/such.pt: no such file"),
]


@pytest.mark.parametrize(("script", "args", "message"), CASES, ids=[f"{s}:{a[0]}" for s, a, _ in CASES])
def test_bad_argument_is_one_usage_line(script, args, message, tmp_path):
    docs = ROOT / "docs" / "benchmarks.md"
    before = docs.read_bytes()
    # accuracy.py has no --no-write; its work folder is a temporary, empty one, so a regression cannot train in
    # the repo, and --report finds no finished runs there
    extra = ["--work", str(tmp_path / "work")] if script == "accuracy.py" else ["--no-write"]
    res = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / script), *args, *extra],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 2, res.stderr
    assert message in res.stderr
    assert "Traceback" not in res.stderr
    assert docs.read_bytes() == before
    assert not (tmp_path / "work").exists()

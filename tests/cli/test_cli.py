"""The command line: evaluate-results and the demo end to end, and clear errors on bad input."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from monodiff9d.cli.main import main
from monodiff9d.evaluation.results import ImageResult, save_results_dir
from monodiff9d.outputs import MARKER
from monodiff9d.release import weights_dir


@pytest.fixture(scope="module")
def golden_results_dir(golden_dir, tmp_path_factory):
    cases = json.loads((golden_dir / "eval_cases.json").read_text())
    out = tmp_path_factory.mktemp("golden_results")
    save_results_dir(
        out, [ImageResult.from_dict({**im, "image_id": f"{i:04d}"}) for i, im in enumerate(cases["images"])]
    )
    return out


def test_evaluate_results_legacy_reproduces_published_table(golden_results_dir, tmp_path, capsys):
    rc = main(["evaluate-results", str(golden_results_dir), "--iou", "legacy", "--out", str(tmp_path / "rep")])
    assert rc == 0
    out = capsys.readouterr().out
    assert "IoU variant: legacy" in out
    # Mean row of the published evaluator on these cases: 72.5 52.3 26.5 17.9 25.7 20.6 35.2 49.7.
    mean_row = next(line for line in out.splitlines() if line.startswith("| mean"))
    assert [c.strip() for c in mean_row.split("|")[2:10]] == [
        "72.5",
        "52.3",
        "26.5",
        "17.9",
        "25.7",
        "20.6",
        "35.2",
        "49.7",
    ]
    assert {p.name for p in (tmp_path / "rep").iterdir()} == {"report.md", "metrics.json", "ap_curves.png", MARKER}
    metrics = json.loads((tmp_path / "rep" / "metrics.json").read_text())
    assert metrics["variant"] == "legacy"
    assert metrics["headline"]["mean"]["IoU25"] == pytest.approx(0.7252376673397364, abs=1e-9)


def test_evaluate_results_errors_name_the_input(tmp_path, capsys):
    assert main(["evaluate-results", str(tmp_path / "missing")]) == 2
    assert "missing: not a folder" in capsys.readouterr().err
    (tmp_path / "results_0.pkl").write_bytes(b"garbage")
    assert main(["evaluate-results", str(tmp_path)]) == 2
    assert "results_0.pkl" in capsys.readouterr().err


def test_bad_iou_variant_is_rejected(tmp_path):
    with pytest.raises(SystemExit) as e:
        main(["evaluate-results", str(tmp_path), "--iou", "exact"])
    assert e.value.code == 2


@pytest.mark.skipif(not (weights_dir() / "segmenter.pt").is_file(), reason="release weights not built")
def test_demo_runs_end_to_end_and_reuses_unchanged_steps(tmp_path, capsys):
    """The real demo, shrunk (1 + 1 scenes, 3 training steps): every step runs, the report has both tables and the
    real photo; a rerun with the same inputs reuses the training and the evaluations."""
    args = ["demo", "--out", str(tmp_path), "--steps", "3", "--train-scenes", "1", "--val-scenes", "1"]
    assert main(args) == 0, capsys.readouterr().err
    report = (tmp_path / "report.md").read_text()
    assert report.count("| aabb |") == 2 and report.count("| legacy |") == 2 and "real photo" in report
    assert (tmp_path / "pose" / "model.pt").is_file() and list((tmp_path / "real").glob("*_poses.png"))
    for name in ("sensor", "rgb"):
        assert len(list((tmp_path / f"eval_{name}" / "results").glob("results_*.pkl"))) == 5
    capsys.readouterr()
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "train: inputs unchanged" in out and "evaluate rgb: inputs unchanged" in out
    args[args.index("--steps") + 1] = "2"
    assert main(args) == 0  # another input: the model is trained again
    assert "train: inputs unchanged" not in capsys.readouterr().out


def test_console_script_entry_point():
    r = subprocess.run([sys.executable, "-m", "monodiff9d.cli.main", "--help"], capture_output=True, text=True)
    assert r.returncode == 0 and "evaluate-results" in r.stdout and "demo" in r.stdout

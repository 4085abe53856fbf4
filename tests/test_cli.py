import json
import subprocess
import sys

import numpy as np
import pytest

from conftest import REPO

SAMPLE = REPO / "sample_slices"


def run(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "workbench.cli", *map(str, args)], capture_output=True, text=True, cwd=cwd)


def assert_one_line_error(result, *needles):
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("workbench: error:"), result.stderr
    assert "Traceback" not in result.stderr
    for needle in needles:
        assert needle in lines[0]


@pytest.fixture(scope="module")
def small_init(tmp_path_factory):
    """The sample's rough polygons on three slices."""
    document = json.loads((SAMPLE / "rough_ct.json").read_text())
    document["contours"] = [c for c in document["contours"] if c["slice"] in (6, 7, 8)]
    path = tmp_path_factory.mktemp("init") / "init.json"
    path.write_text(json.dumps(document))
    return path


def test_segment_writes_fitted_document_with_fit_info(tmp_path, small_init):
    out = tmp_path / "fitted.json"
    result = run("segment", SAMPLE / "ct.nii.gz", "--contours", small_init, "--out", out)
    assert result.returncode == 0, result.stderr
    fitted = json.loads(out.read_text())
    init = json.loads(small_init.read_text())
    assert fitted["format"] == "workbench.contours/1" and len(fitted["contours"]) == len(init["contours"])
    assert fitted["spacing"] == [2.5, 0.5, 0.5]
    for contour in fitted["contours"]:
        assert {"iterations", "converged", "final_energy"} <= set(contour["fit"])
    accuracy = run("evaluate", out, "--truth", SAMPLE / "truth_ct.json", "--json", tmp_path / "acc.json")
    assert accuracy.returncode == 0, accuracy.stderr
    table = json.loads((tmp_path / "acc.json").read_text())
    assert table["radius"]["median"] < 0.4 and table["skin"]["median"] < 0.4


def test_slice_directory_takes_spacing_from_document_and_override(tmp_path):
    document = json.loads((SAMPLE / "rough_cryo.json").read_text())
    document["contours"] = [c for c in document["contours"] if c["slice"] == 5 and c["label"] == "radius"]
    init = tmp_path / "init.json"
    init.write_text(json.dumps(document))
    result = run("segment", SAMPLE / "cryo", "--contours", init, "--out", tmp_path / "a.json", "--no-neighbours")
    assert result.returncode == 0, result.stderr
    assert json.loads((tmp_path / "a.json").read_text())["spacing"] == document["spacing"]
    result = run("segment", SAMPLE / "cryo", "--contours", init, "--out", tmp_path / "b.json", "--spacing", "1", "0.3", "0.3")
    assert result.returncode == 0, result.stderr
    assert json.loads((tmp_path / "b.json").read_text())["spacing"] == [1.0, 0.3, 0.3]


def write(tmp_path, name, document):
    path = tmp_path / name
    path.write_text(json.dumps(document) if not isinstance(document, str) else document)
    return path


def contour_doc(points, **extra):
    return {"format": "workbench.contours/1", "axis": "axial", "contours": [{"label": "x", "slice": 3, "points": points, **extra}]}


SQUARE = [[60, 60], [60, 120], [120, 120], [120, 60]]


@pytest.mark.parametrize(
    "document,needles",
    [
        (contour_doc([[1, 1], [2, 2]]), ["init.json", "at least 3"]),
        (contour_doc([[60, 60], [60, 120], [120, 60], [120, 120]]), ["init.json", "crosses itself"]),
        (contour_doc([[60, 60], [60, 900], [120, 60]]), ["init.json", "outside"]),
        (contour_doc(SQUARE, preset="cartilage"), ["unknown preset", "cartilage"]),
        ({"format": "something/else", "contours": []}, ["init.json", "not a contour document"]),
        ("{ not json", ["init.json", "not valid JSON"]),
        ({"format": "workbench.contours/1", "contours": [{"label": "x", "slice": 99, "points": SQUARE}]}, ["slice 99"]),
    ],
)
def test_bad_contour_files(tmp_path, document, needles):
    init = write(tmp_path, "init.json", document)
    out = tmp_path / "out.json"
    result = run("segment", SAMPLE / "ct.nii.gz", "--contours", init, "--out", out)
    assert_one_line_error(result, *needles)
    assert not out.exists() and [p.name for p in tmp_path.iterdir()] == ["init.json"]


def test_bad_images_and_debug_traceback(tmp_path):
    init = write(tmp_path, "init.json", contour_doc(SQUARE))
    (tmp_path / "empty").mkdir()
    assert_one_line_error(run("segment", tmp_path / "empty", "--contours", init, "--out", tmp_path / "o.json"), "empty", "no slice images")
    (tmp_path / "bad.nii.gz").write_bytes(b"\x00garbage")
    assert_one_line_error(run("segment", tmp_path / "bad.nii.gz", "--contours", init, "--out", tmp_path / "o.json"), "bad.nii.gz")
    debug = run("--debug", "segment", tmp_path / "bad.nii.gz", "--contours", init, "--out", tmp_path / "o.json")
    assert debug.returncode != 0 and "Traceback" in debug.stderr
    assert not (tmp_path / "o.json").exists()


def test_presets_and_headless_imports():
    listing = run("presets")
    assert listing.returncode == 0 and all(name in listing.stdout for name in ("skin", "bone", "muscle", "fascia"))
    probe = subprocess.run(
        [sys.executable, "-c", "import sys, workbench.cli, workbench.segment, workbench.phantom, workbench.io;"
         "bad=[m for m in sys.modules if m.split('.')[0] in ('napari','PyQt5','PyQt6','PySide2','PySide6','qtpy')]; print(bad)"],
        capture_output=True, text=True,
    )
    assert probe.stdout.strip() == "[]", probe.stdout + probe.stderr

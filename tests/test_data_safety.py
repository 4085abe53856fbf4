"""Nothing lost (issue 18, items 1-4): confined paths, folders the workbench did not write are
never replaced, verified writes on a full disk, inputs parsed before they enter a run.

Every refusal is checked the same way: exit 2, one line naming the entity, no traceback,
nothing written, and every file that was there before still there with the same bytes.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

from conftest import REPO
from workbench.errors import WorkbenchError
from workbench.io import MANIFEST_NAME, atomic_folder, first_foreign_entry, read_manifest, read_volume, write_volume
from workbench.volume import Volume

SAMPLE = REPO / "sample_slices"


def cli(*args, cwd=None):
    # UTF-8 whatever locale a native library left this process in (an ASCII one failed on "Elle ä")
    return subprocess.run([sys.executable, "-m", "workbench.cli", *map(str, args)], capture_output=True, encoding="utf-8", cwd=cwd)


def snapshot(folder: Path) -> dict[str, str]:
    """Relative name -> SHA-256 of every file under ``folder`` (``/`` for folders)."""
    return {
        p.relative_to(folder).as_posix(): (hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "/")
        for p in sorted(folder.rglob("*"))
    }


def assert_refused(result, *needles):
    assert result.returncode == 2, (result.returncode, result.stdout, result.stderr)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("workbench: error:"), result.stderr
    assert "Traceback" not in result.stderr
    for needle in needles:
        assert needle in lines[0], lines[0]


def user_folder(path: Path) -> dict[str, str]:
    """A folder holding a user's own work."""
    (path / "data").mkdir(parents=True)
    (path / "thesis.tex").write_text("\\chapter{Results}\n")
    (path / "data" / "scan.raw").write_bytes(bytes(range(256)))
    return snapshot(path)


# ----------------------------------------------------------------------------------------------
# 1. recipe step names are folder names of the run, never paths
# ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["VICTIM", "../victim", ".", "..", "a/b", "metrics.json", "provenance.json", MANIFEST_NAME, ".hidden", ""])
def test_a_step_name_that_is_a_path_is_refused_before_anything_runs(tmp_path, name):
    victim = tmp_path / "victim"
    before = user_folder(victim)
    name = str(victim) if name == "VICTIM" else name
    recipe = tmp_path / "r.toml"
    recipe.write_text(f'[[steps]]\nid = "phantom"\nname = {json.dumps(name)}\n')
    result = cli("run", recipe, "--out", tmp_path / "run", "--quiet")
    assert_refused(result, "name")
    assert snapshot(victim) == before
    assert not (tmp_path / "run").exists()


# ----------------------------------------------------------------------------------------------
# 2. folder outputs never replace a folder the workbench did not write
# ----------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def bones(tmp_path_factory):
    """Truth contours of the radius on three slices, and a folder of two meshes."""
    folder = tmp_path_factory.mktemp("inputs")
    document = json.loads((SAMPLE / "truth_ct.json").read_text())
    document["contours"] = [c for c in document["contours"] if c["label"] == "radius" and 4 <= c["slice"] <= 7]
    (folder / "radius.json").write_text(json.dumps(document))
    (folder / "meshes").mkdir()
    trimesh.creation.icosphere(radius=5.0).export(folder / "meshes" / "radius.ply")
    return folder


def _commands(bones: Path, out: Path) -> dict[str, list]:
    return {
        "reconstruct": ["reconstruct", bones / "radius.json", "--out", out, "--edge-length", "0"],
        "assemble": ["assemble", "--out", out, "--mesh", f"ct:{bones / 'meshes'}"],
        "phantom": ["phantom", out],
        "model template": ["model", "template", "upper-limb", "--out", out],
    }


@pytest.mark.parametrize("command", ["reconstruct", "assemble", "phantom", "model template"])
def test_a_users_folder_is_never_replaced(tmp_path, bones, command):
    out = tmp_path / "project"
    before = user_folder(out)
    result = cli(*_commands(bones, out)[command])
    assert_refused(result, str(out), "'data/'", "--force")  # the first foreign entry, sorted
    assert snapshot(out) == before
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")], "scratch left behind"


@pytest.mark.parametrize("command", ["reconstruct", "assemble", "model template"])
def test_a_folder_the_workbench_wrote_is_replaced_but_not_once_a_user_adds_to_it(tmp_path, bones, command):
    out = tmp_path / "out"
    arguments = _commands(bones, out)[command]
    first = cli(*arguments)
    assert first.returncode == 0, first.stderr
    assert first_foreign_entry(out) is None and read_manifest(out)
    again = cli(*arguments)
    assert again.returncode == 0, again.stderr  # its own output: replaced
    (out / "notes.txt").write_text("my notes")
    before = snapshot(out)
    assert_refused(cli(*arguments), "'notes.txt'")
    assert snapshot(out) == before
    forced = cli(*arguments, "--force")
    assert forced.returncode == 0, forced.stderr
    assert not (out / "notes.txt").exists() and first_foreign_entry(out) is None


def test_phantom_into_a_study_folder_keeps_the_users_scan(tmp_path):
    study = tmp_path / "study"
    (study / "cryo").mkdir(parents=True)
    (study / "cryo" / "scan_001.png").write_bytes(b"\x89PNG user scan")
    before = snapshot(study)
    assert_refused(cli("phantom", study), "'cryo/'")
    assert snapshot(study) == before


def test_outputs_onto_the_wrong_kind_of_path_are_refused_before_the_work(tmp_path, bones):
    a_file = tmp_path / "file.txt"
    a_file.write_text("keep")
    assert_refused(cli("reconstruct", bones / "radius.json", "--out", a_file, "--edge-length", "0"), "not a folder")
    (tmp_path / "folder.ply").mkdir()
    assert_refused(cli("reconstruct", bones / "radius.json", "--out", tmp_path / "folder.ply", "--edge-length", "0"), "is a folder")
    assert_refused(cli("run", REPO / "pipeline" / "phantom_arm.toml", "--out", a_file, "--quiet"), "not a folder")
    assert a_file.read_text() == "keep" and not any((tmp_path / "folder.ply").iterdir())


def test_a_run_never_writes_into_a_users_folder_and_names_what_it_found(tmp_path):
    out = tmp_path / "mywork"
    before = user_folder(out)
    recipe = tmp_path / "r.toml"
    recipe.write_text('[[steps]]\nid = "phantom"\n')
    assert_refused(cli("run", recipe, "--out", out, "--quiet"), "'data'", "--force")
    assert snapshot(out) == before


def test_a_second_run_into_a_locked_run_folder_is_refused(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    recipe = tmp_path / "r.toml"
    recipe.write_text('[[steps]]\nid = "phantom"\n')
    with open(out / ".workbench-run.lock", "a+") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)  # another run holds the folder
        assert_refused(cli("run", recipe, "--out", out, "--quiet"), "another workbench run")
    assert not (out / "phantom").exists()


def test_scratch_folders_of_a_killed_run_are_swept_on_the_next_run(tmp_path):
    out = tmp_path / "run"
    recipe = tmp_path / "r.toml"
    recipe.write_text('[[steps]]\nid = "phantom"\n')
    assert cli("run", recipe, "--out", out, "--quiet").returncode == 0
    stale = out / ".phantom.abc123.tmp"
    (stale / "out").mkdir(parents=True)
    (stale / "out" / "half.nii.gz").write_bytes(b"\x1f\x8b")
    again = cli("run", recipe, "--out", out, "--quiet")
    assert again.returncode == 0, again.stderr
    assert not stale.exists()


def test_atomic_folder_swaps_whole_folders_and_leaves_no_scratch(tmp_path):
    target = tmp_path / "out"
    with atomic_folder(target) as folder:
        (folder / "a.txt").write_text("one")
        (folder / "sub").mkdir()
        (folder / "sub" / "b.txt").write_text("two")
    assert read_manifest(target) == ["a.txt", "sub/b.txt"]
    with atomic_folder(target) as folder:
        (folder / "c.txt").write_text("three")
    assert sorted(p.name for p in target.iterdir()) == ["c.txt", MANIFEST_NAME]
    with pytest.raises(RuntimeError):
        with atomic_folder(target) as folder:
            (folder / "d.txt").write_text("half")
            raise RuntimeError("the work failed")
    assert sorted(p.name for p in target.iterdir()) == ["c.txt", MANIFEST_NAME]  # untouched
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


# ----------------------------------------------------------------------------------------------
# 3. verified writes: a short write is never committed
# ----------------------------------------------------------------------------------------------
def test_a_short_write_by_simpleitk_is_caught_and_nothing_is_kept(tmp_path, monkeypatch):
    import SimpleITK as sitk

    real_write = sitk.WriteImage

    def truncating_write(image, name, *args, **kwargs):  # what ITK does on a full disk: no error
        real_write(image, name, *args, **kwargs)
        size = os.path.getsize(name)
        with open(name, "r+b") as handle:
            handle.truncate(size // 3)

    monkeypatch.setattr(sitk, "WriteImage", truncating_write)
    volume = Volume(np.arange(20 * 30 * 40, dtype=np.int16).reshape(20, 30, 40), spacing=(2.0, 0.5, 0.5))
    target = tmp_path / "v.nii.gz"
    target.write_bytes(b"previous version")
    with pytest.raises(WorkbenchError, match="v.nii.gz"):
        write_volume(volume, target)
    assert target.read_bytes() == b"previous version"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["v.nii.gz"]


def test_a_short_write_by_openimageio_is_caught(tmp_path, monkeypatch):
    import workbench.io as io

    real_read = io.read_image
    monkeypatch.setattr(io, "read_image", lambda path: real_read(path)[: 3])  # the slice came back cut
    volume = Volume(np.full((2, 8, 9), 7, np.uint8))
    with pytest.raises(WorkbenchError, match="read back"):
        write_volume(volume, tmp_path / "slices")
    assert not (tmp_path / "slices").exists()


@pytest.fixture()
def full_disk(tmp_path):
    """A 256 kB file system (tmpfs): writes beyond it fail with ENOSPC, as on a full disk."""
    mount = tmp_path / "small"
    mount.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(mount)], capture_output=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here ({done.stderr.decode().strip()})")
    yield mount
    subprocess.run(["umount", "-l", str(mount)], capture_output=True)


def test_on_a_full_disk_phantom_and_apply_fail_in_one_line_and_leave_nothing(tmp_path, full_disk):
    assert_refused(cli("phantom", full_disk / "ph"), "no space left")
    assert list(full_disk.iterdir()) == []
    transform = tmp_path / "t.json"
    transform.write_text(json.dumps({"format": "workbench.transform/1", "matrix": np.eye(4).tolist()}))
    (full_disk / "keep.txt").write_text("x" * 1000)
    assert_refused(cli("apply", transform, SAMPLE / "ct.nii.gz", "--out", full_disk / "moved.nii.gz"), "moved.nii.gz")
    assert [p.name for p in full_disk.iterdir()] == ["keep.txt"]


def test_an_uncompressed_volume_too_large_for_the_disk_is_refused_up_front(full_disk):
    volume = Volume(np.zeros((8, 128, 128), np.float32))  # 512 kB raw, the disk has 256 kB
    with pytest.raises(WorkbenchError, match="not enough free disk space"):
        write_volume(volume, full_disk / "big.nii")
    assert list(full_disk.iterdir()) == []


# ----------------------------------------------------------------------------------------------
# 4. nothing enters a run, a model folder or an assembly from outside it
# ----------------------------------------------------------------------------------------------
def _load_recipe(folder: Path, **paths) -> Path:
    lines = ['[[steps]]', 'id = "load"', '[steps.parameters]', 'modality = "ct"']
    lines += [f"{key} = {json.dumps(str(value))}" for key, value in paths.items()]
    recipe = folder / "r.toml"
    recipe.write_text("\n".join(lines) + "\n")
    return recipe


def test_a_recipe_cannot_read_files_outside_its_folder(tmp_path):
    secret = tmp_path / "secret"
    secret.mkdir()
    (secret / "shadow").write_text("root:x:0:0")
    project = tmp_path / "project"
    project.mkdir()
    (project / "ct.nii.gz").write_bytes((SAMPLE / "ct.nii.gz").read_bytes())
    for value in (secret / "shadow", "../secret/shadow"):
        recipe = _load_recipe(project, image="ct.nii.gz", contours=value)
        assert_refused(cli("run", recipe, "--out", project / "run", "--quiet"), "step 'load': contours", "outside the recipe's folder", "--allow-outside")
        assert not (project / "run").exists()


def test_allowed_outside_input_is_still_parsed_before_it_is_copied(tmp_path):
    secret = tmp_path / "secret"
    secret.mkdir()
    (secret / "shadow").write_text("root:x:0:0\n")
    project = tmp_path / "project"
    project.mkdir()
    recipe = _load_recipe(project, image=SAMPLE / "ct.nii.gz", contours=secret / "shadow")
    result = cli("run", recipe, "--out", project / "run", "--quiet", "--allow-outside", SAMPLE, "--allow-outside", secret)
    assert_refused(result, "shadow")
    leaked = [p for p in (project / "run").rglob("*") if p.is_file() and b"root:x" in p.read_bytes()] if (project / "run").exists() else []
    assert leaked == []


def test_loaded_landmarks_are_parsed_and_stored_as_csv(tmp_path):
    (tmp_path / "points.mrk.json").write_text(json.dumps({
        "markups": [{"type": "Fiducial", "coordinateSystem": "RAS", "controlPoints": [
            {"label": "a", "position": [1.0, 2.0, 3.0]}, {"label": "b", "position": [-4.0, 5.0, 6.5]}]}]
    }))
    recipe = _load_recipe(tmp_path, image=SAMPLE / "ct.nii.gz", landmarks="points.mrk.json")
    result = cli("run", recipe, "--out", tmp_path / "run", "--quiet", "--allow-outside", SAMPLE)
    assert result.returncode == 0, result.stderr
    rows = (tmp_path / "run" / "load" / "ct_landmarks.csv").read_text().splitlines()
    assert rows[0] == "label,x,y,z"
    assert [float(v) for v in rows[1].split(",")[1:]] == [-1.0, -2.0, 3.0]  # RAS -> LPS


def test_assembly_files_stay_inside_the_model_folder_whatever_the_names(tmp_path, bones):
    out = tmp_path / "model"
    result = cli("assemble", "--out", out, "--mesh", f"../../escape:{bones / 'meshes' / 'radius.ply'}", "--space", "../../escape")
    assert result.returncode == 0, result.stderr
    manifest = json.loads((out / "assembly.json").read_text())
    (entry,) = manifest["components"]
    assert (out / entry["file"]).resolve().is_relative_to(out.resolve()) and (out / entry["file"]).is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model"]


def test_model_mesh_paths_outside_the_model_folder_are_refused(tmp_path):
    template = tmp_path / "arm"
    assert cli("model", "template", "upper-limb", "--out", template).returncode == 0
    document = json.loads((template / "model.json").read_text())
    for bad in ("../outside.ply", "/etc/passwd", "meshes/../../x.ply"):
        document["bones"][0]["mesh"] = bad
        (template / "model.json").write_text(json.dumps(document))
        assert_refused(cli("model", "check", template / "model.json"), "inside the model folder")


def test_labels_with_spaces_and_accents_round_trip_through_a_surfaces_folder(tmp_path):
    document = json.loads((SAMPLE / "truth_ct.json").read_text())
    kept = [c for c in document["contours"] if c["label"] in ("radius", "ulna") and 4 <= c["slice"] <= 6]
    for contour in kept:
        contour["label"] = {"radius": "left radius", "ulna": "Elle ä/../x"}[contour["label"]]
    document["contours"] = kept
    (tmp_path / "c.json").write_text(json.dumps(document))
    result = cli("reconstruct", tmp_path / "c.json", "--out", tmp_path / "surfaces", "--edge-length", "0")
    assert result.returncode == 0, result.stderr
    report = json.loads((tmp_path / "surfaces" / "report.json").read_text())
    assert set(report["labels"]) == {"left radius", "Elle ä/../x"}
    for entry in report["labels"].values():
        assert (tmp_path / "surfaces" / entry["file"]).is_file() and "/" not in entry["file"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.json", "surfaces"]


# ----------------------------------------------------------------------------------------------
# 5 (part). verified reads: what ITK's NIfTI reader passes over silently
# ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("keep", [200, 0.5])
def test_a_truncated_nifti_is_refused_not_zero_filled(tmp_path, keep):
    data = (SAMPLE / "ct.nii.gz").read_bytes()
    cut = tmp_path / "cut.nii.gz"
    cut.write_bytes(data[: keep if isinstance(keep, int) else int(len(data) * keep)])
    result = cli("segment", cut, "--contours", SAMPLE / "rough_ct.json", "--out", tmp_path / "fitted.json")
    assert_refused(result, "cut.nii.gz", "truncated")
    assert not (tmp_path / "fitted.json").exists()


def test_an_uncompressed_nifti_shorter_than_its_header_says_is_refused(tmp_path):
    import SimpleITK as sitk

    sitk.WriteImage(sitk.GetImageFromArray(np.ones((4, 5, 6), np.int16)), str(tmp_path / "v.nii"))
    data = (tmp_path / "v.nii").read_bytes()
    (tmp_path / "v.nii").write_bytes(data[:-7])
    with pytest.raises(WorkbenchError, match="truncated volume: .* promises"):
        read_volume(tmp_path / "v.nii")


def test_non_finite_voxels_in_a_nifti_are_found_although_itk_reads_them_as_zero(tmp_path):
    import SimpleITK as sitk

    array = np.ones((4, 5, 6), np.float32)
    array[1, 2, 3], array[2, 0, 0] = np.nan, np.inf
    sitk.WriteImage(sitk.GetImageFromArray(array), str(tmp_path / "v.nii.gz"))
    assert np.isfinite(sitk.GetArrayFromImage(sitk.ReadImage(str(tmp_path / "v.nii.gz")))).all()  # what ITK alone gives
    with pytest.raises(WorkbenchError, match="2 non-finite voxel"):
        read_volume(tmp_path / "v.nii.gz")
    with pytest.raises(WorkbenchError, match="do not survive NIfTI"):
        write_volume(Volume(array), tmp_path / "again.nii.gz")
    assert not (tmp_path / "again.nii.gz").exists()


# ----------------------------------------------------------------------------------------------
# 6 (part). a contour drawn twice is refused everywhere documents are read
# ----------------------------------------------------------------------------------------------
def test_a_duplicated_contour_is_refused_with_its_label_and_slice(tmp_path):
    document = json.loads((SAMPLE / "truth_ct.json").read_text())
    radius = [c for c in document["contours"] if c["label"] == "radius" and c["slice"] in (4, 5, 6)]
    document["contours"] = radius + [dict(radius[1])]
    (tmp_path / "twice.json").write_text(json.dumps(document))
    result = cli("reconstruct", tmp_path / "twice.json", "--out", tmp_path / "surfaces", "--edge-length", "0")
    assert_refused(result, "twice.json", "label 'radius', slice 5", "repeats contours[1]")
    assert not (tmp_path / "surfaces").exists()


# ----------------------------------------------------------------------------------------------
# 7 / 11 (part). nonsense and oversized reconstruction options refused up front, with the estimate
# ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("option, value, needle", [
    ("--edge-length", "1e9", "--edge-length must be a number of mm in [0, 10000], got 1e+09"),
    ("--edge-length", "5000", "more than half the structure's smallest extent"),
    ("--edge-length", "nan", "--edge-length"),
    ("--edge-length", "0.0001", "triangles"),
    ("--resolution", "0", "--resolution"),
    ("--resolution", "0.001", "GB"),
    ("--smooth", "-5", "--smooth"),
])
def test_nonsense_reconstruction_options_are_refused(tmp_path, bones, option, value, needle):
    result = cli("reconstruct", bones / "radius.json", "--out", tmp_path / "surfaces", option, value)
    assert_refused(result, needle)
    assert not (tmp_path / "surfaces").exists()


# ----------------------------------------------------------------------------------------------
# tracebacks and silent results that became one line (issue 18, "tracebacks instead of one line")
# ----------------------------------------------------------------------------------------------
def _identity_transform(folder: Path, scale: float = 1.0) -> Path:
    path = folder / "t.json"
    path.write_text(json.dumps({"format": "workbench.transform/1", "matrix": np.diag([scale, scale, scale, 1.0]).tolist()}))
    return path


def _write_sitk(array, path: Path) -> Path:
    import SimpleITK as sitk

    sitk.WriteImage(sitk.GetImageFromArray(array), str(path))
    return path


def test_segment_onto_a_folder_is_refused_before_the_fit(tmp_path, monkeypatch, capsys):
    import workbench.segmentation.segment as segment
    from workbench.cli.main import main

    monkeypatch.setattr(segment, "segment_document", lambda *a, **k: pytest.fail("the fit ran before --out was checked"))
    (tmp_path / "fitted").mkdir()
    code = main(["segment", str(SAMPLE / "ct.nii.gz"), "--contours", str(SAMPLE / "rough_ct.json"), "--out", str(tmp_path / "fitted")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "fitted: is a folder" in err
    assert list((tmp_path / "fitted").iterdir()) == []


def test_apply_writes_all_inputs_or_none(tmp_path):
    meshes = tmp_path / "in"
    meshes.mkdir()
    for name, radius in (("a.ply", 5.0), ("b.ply", 3.0)):
        trimesh.creation.icosphere(radius=radius).export(meshes / name)
    (tmp_path / "out" / "b.ply").mkdir(parents=True)  # the second target is a folder
    result = cli("apply", _identity_transform(tmp_path), meshes / "a.ply", meshes / "b.ply", "--out", tmp_path / "out")
    assert_refused(result, "b.ply: is a folder", "nothing was written")
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["b.ply"] and not any((tmp_path / "out" / "b.ply").iterdir())


def test_apply_with_a_huge_scale_states_the_memory_it_would_need(tmp_path):
    result = cli("apply", _identity_transform(tmp_path, 1e12), SAMPLE / "ct.nii.gz", "--out", tmp_path / "moved.nii.gz")
    assert_refused(result, "ct.nii.gz", "the transformed volume would be", "GB", "memory available")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.json"]


def _recipe(folder: Path, operation: str) -> Path:
    (folder / "ct.nii.gz").write_bytes((SAMPLE / "ct.nii.gz").read_bytes())
    recipe = folder / "r.toml"
    recipe.write_text('[[steps]]\nid = "load"\n[steps.parameters]\nmodality = "ct"\nimage = "ct.nii.gz"\n'
                      f'[[steps]]\nid = "preprocess"\n[steps.parameters]\nmodality = "ct"\noperations = [{operation}]\n')
    return recipe


@pytest.mark.parametrize("operation, needle", [
    ('{op = "median", radius = 100000}', "operations.0.radius: must be a number of pixels in [1, 50], got 100000"),
    ('{op = "median", radius = true}', "radius: must be a number of pixels in [1, 50], got true"),
    ('{op = "gaussian", sigma_mm = -1}', "sigma_mm: must be a number of mm in [0, 1000], got -1"),
    ('{op = "window_level", window = nan}', "window: must be a window width"),
    ('{op = "downsample", factors = [1, 2, 0]}', "factors.2: must be a factor in [1, 1000], got 0"),
])
def test_nonsense_preprocessing_is_refused_before_the_run(tmp_path, operation, needle):
    result = cli("run", _recipe(tmp_path, operation), "--out", tmp_path / "run", "--quiet")
    assert_refused(result, "step 'preprocess'", needle)
    assert not (tmp_path / "run").exists()


def test_downsampling_past_the_volume_is_refused(tmp_path):
    result = cli("run", _recipe(tmp_path, '{op = "downsample", factors = [1000, 1000, 1000]}'), "--out", tmp_path / "run", "--quiet")
    assert_refused(result, "step 'preprocess'", "downsampling factor 1000", "fewer than 2 voxels")
    assert not (tmp_path / "run" / "preprocess").exists()  # the load step that finished is kept


def test_a_failing_first_step_leaves_no_run_folder(tmp_path):
    (tmp_path / "empty.nii.gz").write_bytes(b"")
    recipe = tmp_path / "r.toml"
    recipe.write_text('[[steps]]\nid = "load"\n[steps.parameters]\nmodality = "ct"\nimage = "empty.nii.gz"\n')
    assert_refused(cli("run", recipe, "--out", tmp_path / "run", "--quiet"), "step 'load'", "empty.nii.gz: empty file (0 bytes)")
    assert not (tmp_path / "run").exists()
    (tmp_path / "mine").mkdir()  # a folder that was there before stays
    assert_refused(cli("run", recipe, "--out", tmp_path / "mine", "--quiet"), "empty file")
    assert (tmp_path / "mine").is_dir()


def test_a_constant_image_is_refused_for_fitting_and_for_refinement(tmp_path):
    constant = _write_sitk(np.full((16, 160, 160), 100, np.int16), tmp_path / "constant.mha")
    result = cli("segment", constant, "--contours", SAMPLE / "rough_ct.json", "--out", tmp_path / "fitted.json")
    assert_refused(result, "constant.mha: the image is constant", "is 100", "a snake needs edges")
    result = cli("match", "--fixed", SAMPLE / "landmarks_ct.csv", "--moving", SAMPLE / "landmarks_cryo.csv", "--out", tmp_path / "t.json",
                 "--fixed-image", SAMPLE / "ct.nii.gz", "--moving-image", constant)
    assert_refused(result, "constant.mha: the image is constant", "mutual information needs contrast")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["constant.mha"]


def _nan_origin_nifti(path: Path) -> Path:
    import struct

    data = bytearray(_write_sitk(np.ones((4, 5, 6), np.int16), path).read_bytes())
    struct.pack_into("<f", data, 268, float("nan"))  # qoffset_x; ITK takes the sform and says nothing
    path.write_bytes(bytes(data))
    return path


def _nan_origin_mha(path: Path) -> Path:
    data = _write_sitk(np.ones((4, 5, 6), np.int16), path).read_bytes()
    path.write_bytes(data.replace(b"Offset = 0 0 0", b"Offset = nan 0 0"))  # ITK reads the NaN as 0
    return path


@pytest.mark.parametrize("make, needle", [(_nan_origin_nifti, "non-finite qform in the header"), (_nan_origin_mha, "header field Offset = 'nan 0 0'")])
def test_a_nan_origin_in_a_volume_header_is_refused(tmp_path, make, needle):
    volume = make(tmp_path / ("v.nii" if make is _nan_origin_nifti else "v.mha"))
    result = cli("apply", _identity_transform(tmp_path), volume, "--out", tmp_path / "moved.mha")
    assert_refused(result, volume.name, needle)
    assert not (tmp_path / "moved.mha").exists()


def test_empty_and_oversized_volume_files_are_named_plainly(tmp_path):
    (tmp_path / "empty.mha").write_bytes(b"")
    huge = _write_sitk(np.ones((4, 5, 6), np.int16), tmp_path / "huge.mha")
    huge.write_bytes(huge.read_bytes().replace(b"DimSize = 6 5 4", b"DimSize = 100000 100000 100000"))
    transform = _identity_transform(tmp_path)
    assert_refused(cli("apply", transform, tmp_path / "empty.mha", "--out", tmp_path / "a.mha"), "empty.mha: empty file (0 bytes)")
    assert_refused(cli("apply", transform, huge, "--out", tmp_path / "b.mha"),
                   "huge.mha: the header promises 100000x100000x100000 voxels", "GB", "memory available")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty.mha", "huge.mha", "t.json"]


def test_messages_print_numbers_plainly():
    with pytest.raises(WorkbenchError) as error:
        Volume(np.zeros((2, 2, 2)), origin=np.array([np.nan, 0.0, 1.5]))
    assert str(error.value) == "origin must be three finite numbers, got (nan, 0, 1.5)"
    with pytest.raises(WorkbenchError) as error:
        Volume(np.zeros((2, 2, 2)), spacing=(np.float64(0.0), 1, 1))
    assert "np." not in str(error.value) and "(0, 1, 1)" in str(error.value)
    from workbench.errors import plain

    assert plain(np.float64(0.0)) == "0" and plain(np.bool_(True)) == "true" and plain(None) == "null" and plain("a") == "'a'"
    assert plain(np.arange(20.0)) == "(0, 1, 2, 3, 4, 5, 6, 7, ...)" and plain(10**400) == "a huge integer" and plain(10**20) == "1e+20"


# ----------------------------------------------------------------------------------------------
# 5. every numeric option checked in one place: one line naming the option, the range in --help
# ----------------------------------------------------------------------------------------------
NUMERIC_OPTIONS = [  # command, the arguments it needs, the option, a bad value
    (["phantom", "OUT/p"], "--seed", "-1"),
    (["phantom", "OUT/p"], "--seed", "2.5"),
    (["phantom", "OUT/p"], "--seed", "ten"),
    (["segment", SAMPLE / "ct.nii.gz", "--contours", SAMPLE / "rough_ct.json", "--out", "OUT/f.json"], "--spacing", ["nan", "1", "1"]),
    (["segment", SAMPLE / "ct.nii.gz", "--contours", SAMPLE / "rough_ct.json", "--out", "OUT/f.json"], "--spacing", ["1", "0", "1"]),
    (["segment", SAMPLE / "ct.nii.gz", "--contours", SAMPLE / "rough_ct.json", "--out", "OUT/f.json"], "--spacing", ["1", "1", "1e12"]),
    (["reconstruct", SAMPLE / "truth_ct.json", "--out", "OUT/s"], "--edge-length", "inf"),
    (["reconstruct", SAMPLE / "truth_ct.json", "--out", "OUT/s"], "--edge-length", "-1"),
    (["reconstruct", SAMPLE / "truth_ct.json", "--out", "OUT/s"], "--resolution", "-0.5"),
    (["reconstruct", SAMPLE / "truth_ct.json", "--out", "OUT/s"], "--smooth", "100000"),
    (["match", "--fixed", SAMPLE / "landmarks_ct.csv", "--moving", SAMPLE / "landmarks_cryo.csv", "--out", "OUT/t.json"], "--ransac-threshold", "0"),
    (["match", "--fixed", SAMPLE / "landmarks_ct.csv", "--moving", SAMPLE / "landmarks_cryo.csv", "--out", "OUT/t.json"], "--ransac-threshold", "nan"),
    (["match", "--fixed", SAMPLE / "landmarks_ct.csv", "--moving", SAMPLE / "landmarks_cryo.csv", "--out", "OUT/t.json"], "--holdout", "inf"),
    (["match", "--fixed", SAMPLE / "landmarks_ct.csv", "--moving", SAMPLE / "landmarks_cryo.csv", "--out", "OUT/t.json"], "--seed", "-3"),
    (["model", "template", "upper-limb", "--out", "OUT/arm"], "--patch-radius", "-5"),
    (["model", "template", "upper-limb", "--out", "OUT/arm"], "--patch-radius", "nan"),
]


@pytest.mark.parametrize("arguments, option, value", NUMERIC_OPTIONS, ids=[f"{a[0]} {o} {v}" for a, o, v in NUMERIC_OPTIONS])
def test_every_numeric_option_refuses_nonsense_in_one_line(tmp_path, capsys, arguments, option, value):
    from workbench.cli.main import main

    values = value if isinstance(value, list) else [value]
    argv = [str(a).replace("OUT", str(tmp_path / "out")) for a in arguments] + [option, *values]
    code = main(argv)
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and lines[0].startswith(f"workbench: error: {option} must be "), err
    assert " in [" in lines[0] or " in (" in lines[0]  # the allowed range
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("command, option, shown", [
    (["reconstruct"], "--smooth", "a number of iterations in [0, 1000]"),
    (["match"], "--holdout", "a fraction of the inlier landmarks in [0, 1)"),
    (["model", "template"], "--patch-radius", "a number of mm in (0, 10000]"),
    (["phantom"], "--seed", "an integer seed in [0, 4294967295]"),
])
def test_help_shows_the_allowed_range(capsys, command, option, shown):
    from workbench.cli.main import main

    assert main([*command, "--help"]) == 0
    text = " ".join(capsys.readouterr().out.replace("│", " ").split())
    assert option in text and shown in text


def test_a_range_refuses_what_is_not_a_number_and_says_so():
    from workbench.ranges import SMOOTH_ITERATIONS, VOXEL_MM

    assert SMOOTH_ITERATIONS.check(np.int64(7), name="--smooth") == 7 and VOXEL_MM.check(0.5, name="spacing") == 0.5
    for bad in (True, "3", None, [1], 2.5, -1, 1001, float("nan")):
        with pytest.raises(WorkbenchError, match=r"^--smooth must be a number of iterations in \[0, 1000\], got "):
            SMOOTH_ITERATIONS.check(bad, name="--smooth")


# ----------------------------------------------------------------------------------------------
# 7. faults: a distributed run exits cleanly; a scheduler address that is none is refused at once
# ----------------------------------------------------------------------------------------------
CLUSTER = """
import sys
from distributed import LocalCluster
with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
    print(cluster.scheduler_address, flush=True)
    sys.stdin.read()  # until the test closes it
"""


@pytest.fixture()
def local_cluster():
    """The address of a two-worker LocalCluster running in its own process."""
    pytest.importorskip("distributed")
    process = subprocess.Popen([sys.executable, "-c", CLUSTER], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        yield process.stdout.readline().strip()
    finally:
        process.stdin.close()
        process.wait(timeout=60)


def _small_surfaces_recipe(folder: Path) -> Path:
    """Load the sample CT with the radius' true contours on four slices, reconstruct and remesh them
    (MeshLab on a worker; MeshLab's distances in the main process)."""
    document = json.loads((SAMPLE / "truth_ct.json").read_text())
    document["contours"] = [c for c in document["contours"] if c["label"] == "radius" and 4 <= c["slice"] <= 7]
    (folder / "radius.json").write_text(json.dumps(document))
    (folder / "ct.nii.gz").write_bytes((SAMPLE / "ct.nii.gz").read_bytes())
    recipe = folder / "r.toml"
    recipe.write_text('[[steps]]\nid = "load"\n[steps.parameters]\nmodality = "ct"\nimage = "ct.nii.gz"\ncontours = "radius.json"\n'
                      '[[steps]]\nid = "reconstruct"\n[steps.parameters]\nmodality = "ct"\nsource = "rough"\nedge_length = 1.0\n')
    return recipe


def test_a_distributed_run_exits_cleanly_with_the_bytes_of_a_local_run(tmp_path, local_cluster):
    from conftest import run_files

    recipe = _small_surfaces_recipe(tmp_path)
    remote = cli("run", recipe, "--out", tmp_path / "remote", "--scheduler", local_cluster, "--quiet")
    assert remote.returncode == 0, remote.stderr  # 134 (malloc_consolidate at exit) before the fix
    assert "malloc" not in remote.stderr
    local = cli("run", recipe, "--out", tmp_path / "local", "--quiet")
    assert local.returncode == 0, local.stderr
    assert run_files(tmp_path / "remote") == run_files(tmp_path / "local")


@pytest.mark.parametrize("address", ["garbage", "127.0.0.1:8786", "tcp://127.0.0.1:99999", "tcp://host:port"])
def test_a_scheduler_address_that_is_none_is_refused_at_once(tmp_path, address):
    import time

    recipe = tmp_path / "r.toml"
    recipe.write_text('[[steps]]\nid = "phantom"\n')
    started = time.perf_counter()
    result = cli("run", recipe, "--out", tmp_path / "run", "--scheduler", address, "--quiet")
    assert_refused(result, f"--scheduler {address!r} is not a dask scheduler address", "tcp://127.0.0.1:8786")
    assert time.perf_counter() - started < 10  # dask itself waited 20 s closing a client that never connected
    assert "Exception ignored" not in result.stderr and not (tmp_path / "run").exists()


def test_a_self_intersecting_contour_is_named_as_such_not_as_no_usable_contours(tmp_path):
    document = json.loads((SAMPLE / "truth_ct.json").read_text())
    bow_tie = [[60.0, 60.0], [100.0, 100.0], [100.0, 60.0], [60.0, 100.0]]  # its two lobes cancel
    document["contours"] = [{"label": "radius", "slice": k, "points": bow_tie} for k in (4, 5, 6)]
    (tmp_path / "bow.json").write_text(json.dumps(document))
    result = cli("reconstruct", tmp_path / "bow.json", "--out", tmp_path / "surfaces", "--edge-length", "0")
    assert_refused(result, "bow.json: label 'radius'", "slice 4: contours[0] crosses itself (edges 0 and 2)", "2 more dropped")
    assert not (tmp_path / "surfaces").exists()


def test_out_of_memory_names_the_command_its_files_and_the_size(tmp_path, monkeypatch, capsys):
    import workbench.contours as contours
    from workbench.cli.main import main

    def exhausted(path):
        raise MemoryError("Unable to allocate 37.3 GiB for an array with shape (100000, 50000) and data type float64")

    monkeypatch.setattr(contours, "load_document", exhausted)
    code = main(["reconstruct", str(SAMPLE / "truth_ct.json"), "--out", str(tmp_path / "surfaces")])
    lines = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(lines) == 1, lines
    assert lines[0].startswith(f"workbench: error: reconstruct {SAMPLE / 'truth_ct.json'}: out of memory (Unable to allocate 37.3 GiB")
    assert lines[0].endswith("GB available") and not (tmp_path / "surfaces").exists()


@pytest.mark.parametrize("name, content, needle", [
    ("junk.mha", b"hello world" * 50, "cannot read volume (Unable to determine ImageIO reader)"),
    ("nan.nrrd", None, "cannot read volume (existance of all space vector coefficients must be consistent"),
])
def test_itk_read_errors_say_what_is_wrong_not_where_in_itk(tmp_path, name, content, needle):
    path = tmp_path / name
    if content is None:  # a NRRD with a NaN origin: ITK's NRRD reader refuses it itself
        data = _write_sitk(np.ones((4, 5, 6), np.int16), path).read_bytes()
        content = data.replace(b"space origin: (0,0,0)", b"space origin: (nan,0,0)")
    path.write_bytes(content)
    result = cli("apply", _identity_transform(tmp_path), path, "--out", tmp_path / "moved.mha")
    assert_refused(result, f"{name}: {needle}")
    assert ".cxx" not in result.stderr and ".hxx" not in result.stderr and not (tmp_path / "moved.mha").exists()


@pytest.mark.parametrize("field, value", [("origin", [float("nan"), 0.0, 0.0]), ("slice_positions", [0.0, float("inf")]),
                                          ("direction", [[1, 0, 0], [0, 1, 0], [0, 0, float("nan")]])])
def test_a_contour_document_placed_nowhere_is_refused(tmp_path, field, value):
    document = json.loads((SAMPLE / "truth_ct.json").read_text())
    document["contours"] = [c for c in document["contours"] if c["label"] == "radius" and 4 <= c["slice"] <= 6]
    document[field] = value
    (tmp_path / "c.json").write_text(json.dumps(document))  # Python writes NaN and Infinity, as JSON readers take them
    result = cli("reconstruct", tmp_path / "c.json", "--out", tmp_path / "surfaces", "--edge-length", "0")
    assert_refused(result, "c.json", f"{field} must be finite numbers, got (")
    assert not (tmp_path / "surfaces").exists()

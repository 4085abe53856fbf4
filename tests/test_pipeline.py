"""Pipeline runs: recipes, determinism, skip-by-hash, provenance, metrics, distributed runs."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import REPO, run_files
from workbench.errors import WorkbenchError
from workbench.pipeline.run import content_hash, load_recipe, plan, run_recipe

SMALL = """
format = "workbench.recipe/1"
name = "small"

[[steps]]
id = "phantom"
[steps.parameters]
seed = {seed}

[[steps]]
id = "reconstruct"
name = "bones_ct"
[steps.parameters]
modality = "ct"
source = "truth"
labels = ["radius", "ulna"]
edge_length = {edge}

[[steps]]
id = "reconstruct"
name = "bones_cryo"
[steps.parameters]
modality = "cryo"
source = "truth"
labels = ["radius", "ulna"]

[[steps]]
id = "match"

[[steps]]
id = "assemble"
[steps.parameters]
components = {{ ulna = "cryo" }}

[[steps]]
id = "evaluate"
[steps.parameters]
samples = 2000
"""


def _recipe(tmp_path, *, seed=1, edge=1.0, name="small.toml") -> Path:
    path = tmp_path / name
    path.write_text(SMALL.format(seed=seed, edge=edge))
    return path


@pytest.fixture(scope="module")
def first_run(tmp_path_factory):
    base = tmp_path_factory.mktemp("run")
    recipe = _recipe(base)
    return recipe, run_recipe(recipe, base / "out")


def test_run_writes_outputs_metrics_and_provenance(first_run):
    recipe, result = first_run
    out = result.out_dir
    assert [s.name for s in result.steps] == ["phantom", "bones_ct", "bones_cryo", "match", "assemble", "evaluate"]
    assembly = json.loads((out / "assemble" / "model" / "assembly.json").read_text())
    components = {c["name"]: c for c in assembly["components"]}
    assert assembly["space"] == "ct" and set(components) == {"radius", "ulna"}
    assert components["radius"]["modality"] == "ct" and components["radius"]["transform"] is None
    assert components["ulna"]["modality"] == "cryo" and components["ulna"]["transform"]["file"] == "../match/cryo_to_ct.json"
    assert (out / "assemble" / components["ulna"]["source"]).resolve() == (out / "bones_cryo" / "surfaces_cryo" / "ulna.ply").resolve()
    metrics = json.loads((out / "metrics.json").read_text())
    # matched cryosection bones lie within 1 mm of their CT counterparts; the landmark fit's
    # error at the surfaces stays near the 0.5 mm picking error
    for label in ("radius", "ulna"):
        assert metrics["assembly_mm"]["cryo_to_ct"][label]["mean"] < 1.0
    assert metrics["matching_mm"]["cryo_to_ct"]["tre_at_surface_vertices"]["mean"] < 0.6
    provenance = json.loads((out / "provenance.json").read_text())
    assert provenance["recipe"]["sha256"] == content_hash(recipe)
    assert {"numpy", "SimpleITK", "pymeshlab"} <= set(provenance["packages"])
    step = provenance["steps"][1]
    assert step["parameters"]["labels"] == ["radius", "ulna"] and step["inputs"] and step["outputs"]
    assert step["outputs"]["surfaces/ct"] == content_hash(out / "bones_ct" / "surfaces_ct")


def test_same_recipe_gives_byte_identical_outputs(first_run, tmp_path):
    recipe, result = first_run
    again = run_recipe(recipe, tmp_path / "again")
    assert run_files(again.out_dir) == run_files(result.out_dir)


def test_unchanged_steps_are_skipped_and_changes_rerun_their_dependents(first_run, tmp_path):
    recipe, result = first_run
    rerun = run_recipe(recipe, result.out_dir)
    assert all(s.skipped for s in rerun.steps)
    changed = run_recipe(_recipe(tmp_path, edge=1.5), result.out_dir)
    ran = {s.name for s in changed.steps if not s.skipped}
    assert ran == {"bones_ct", "assemble", "evaluate"}  # bones_cryo and match do not read bones_ct


def test_tampered_output_is_recomputed(first_run):
    _, result = first_run
    target = result.out_dir / "bones_cryo" / "surfaces_cryo" / "ulna.ply"
    original = target.read_bytes()
    target.write_bytes(original[:-10])
    rerun = run_recipe(first_run[0], result.out_dir)
    assert not next(s for s in rerun.steps if s.name == "bones_cryo").skipped
    assert target.read_bytes() == original


def test_distributed_run_gives_the_same_outputs(first_run, tmp_path):
    distributed = pytest.importorskip("distributed")
    recipe, result = first_run
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        remote = run_recipe(recipe, tmp_path / "remote", scheduler=cluster.scheduler_address)
    assert run_files(remote.out_dir) == run_files(result.out_dir)


def test_segment_and_load_steps_from_files(tmp_path):
    sample = REPO / "sample_slices"
    rough = json.loads((sample / "rough_ct.json").read_text())
    rough["contours"] = [c for c in rough["contours"] if c["slice"] in (6, 7, 8) and c["label"] in ("radius", "skin")]
    (tmp_path / "rough.json").write_text(json.dumps(rough))
    (tmp_path / "r.yaml").write_text(
        f"""
name: from-files
steps:
  - id: load
    parameters: {{modality: ct, image: {sample / 'ct.nii.gz'}, contours: rough.json}}
  - id: preprocess
    parameters: {{modality: ct, operations: [{{op: median, radius: 1}}]}}
  - id: segment
    parameters: {{modality: ct}}
"""
    )
    result = run_recipe(tmp_path / "r.yaml", tmp_path / "out", allow_outside=[sample])
    fitted = json.loads((tmp_path / "out" / "segment" / "fitted_ct.json").read_text())
    assert [(c["label"], c["slice"]) for c in fitted["contours"]] == [(c["label"], c["slice"]) for c in rough["contours"]]
    from workbench.contours import load_document
    from workbench.segmentation.metrics import accuracy_table, match_contours

    table = accuracy_table(match_contours(load_document(tmp_path / "out" / "segment" / "fitted_ct.json"), load_document(sample / "truth_ct.json")))
    assert table["radius"]["median"] < 0.4 and table["skin"]["median"] < 0.4
    assert len(result.steps) == 3


def test_a_zarr_volume_loads_lazily_and_segments_like_the_nifti(tmp_path):
    from workbench.io import read_volume, write_volume

    sample = REPO / "sample_slices"
    write_volume(read_volume(sample / "ct.nii.gz"), tmp_path / "ct.zarr")
    rough = json.loads((sample / "rough_ct.json").read_text())
    rough["contours"] = [c for c in rough["contours"] if c["slice"] in (6, 7) and c["label"] in ("radius", "flexors")]
    (tmp_path / "rough.json").write_text(json.dumps(rough))
    fitted = {}
    for name, image in (("nifti", sample / "ct.nii.gz"), ("zarr", tmp_path / "ct.zarr")):
        (tmp_path / f"{name}.yaml").write_text(
            f"""
name: {name}
steps:
  - id: load
    parameters: {{modality: ct, image: {image}, contours: rough.json}}
  - id: segment
    parameters: {{modality: ct}}
"""
        )
        run_recipe(tmp_path / f"{name}.yaml", tmp_path / name, allow_outside=[sample])
        fitted[name] = json.loads((tmp_path / name / "segment" / "fitted_ct.json").read_text())
    assert (tmp_path / "zarr" / "load" / "ct.zarr" / "zarr.json").is_file()  # stays a chunked store
    assert fitted["zarr"] == fitted["nifti"]


# -- bad input ---------------------------------------------------------------------------------
def _cli(*args):
    return subprocess.run([sys.executable, "-m", "workbench.cli", *map(str, args)], capture_output=True, text=True)


@pytest.mark.parametrize(
    "text, needle",
    [
        ('[[steps]]\nid = "teleport"\n', "unknown step 'teleport'"),
        ('[[steps]]\nid = "segment"\n[steps.parameters]\nmodality = "ct"\n', "reads volume/ct, contours/rough/ct, which no earlier step writes"),
        ('[[steps]]\nid = "phantom"\n[steps.parameters]\nseeed = 3\n', "step 'phantom': seeed: Extra inputs are not permitted"),
        ('[[steps]]\nid = "phantom"\n[[steps]]\nid = "phantom"\n', "two steps are named 'phantom'"),
        ("[[steps]\n", "not valid TOML"),
        ('[[steps]]\nid = "workbench.pipeline.steps:_phantom"\n', "unknown step 'workbench.pipeline.steps:_phantom'"),
    ],
)
def test_bad_recipes_fail_before_anything_is_written(tmp_path, text, needle):
    recipe = tmp_path / "bad.toml"
    recipe.write_text(text)
    result = _cli("run", recipe, "--out", tmp_path / "run", "--quiet")
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in result.stderr, result.stderr
    assert not (tmp_path / "run").exists()


def test_missing_input_file_names_the_step_and_file(tmp_path):
    recipe = tmp_path / "r.toml"
    recipe.write_text('[[steps]]\nid = "load"\n[steps.parameters]\nmodality = "ct"\nimage = "nowhere.nii.gz"\n')
    result = _cli("run", recipe, "--out", tmp_path / "run", "--quiet")
    assert result.returncode == 2 and "step 'load'" in result.stderr and "nowhere.nii.gz" in result.stderr
    assert not (tmp_path / "run" / "load").exists()


def test_shipped_recipe_plans():
    recipe, _ = load_recipe(REPO / "pipeline" / "phantom_arm.toml")
    planned = plan(recipe)
    assert [p.spec.label for p in planned][-1] == "evaluate"
    with pytest.raises(WorkbenchError, match="not a recipe"):
        bad = REPO / "pipeline" / "phantom_arm.toml"
        from workbench.pipeline.run import _parse_recipe_text  # noqa: F401

        path = Path(bad)
        text = path.read_text().replace('format = "workbench.recipe/1"', 'format = "other/2"')
        tmp = path.parent / ".tmp_other.toml"
        try:
            tmp.write_text(text)
            load_recipe(tmp)
        finally:
            tmp.unlink()


def test_unreachable_scheduler_fails_before_any_step(tmp_path):
    pytest.importorskip("distributed")
    result = _cli("run", _recipe(tmp_path), "--out", tmp_path / "run", "--scheduler", "tcp://127.0.0.1:9", "--quiet")
    assert result.returncode == 2 and "cannot reach the dask scheduler at tcp://127.0.0.1:9" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and not (tmp_path / "run").exists()

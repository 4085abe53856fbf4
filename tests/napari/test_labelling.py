"""Labelling actions on the phantom, without Qt: fit, propagate, fit a range, label volume."""

import numpy as np
import pytest
from support import distance_to_truth, phantom_contour

from workbench.errors import WorkbenchError
from workbench.napari.labelling import (
    Labeller,
    apply_outcomes,
    data_to_slice,
    dims_order,
    fit_range,
    import_document,
    label_volume,
    propagate_jobs,
    refit_jobs,
    run_job,
    slice_to_data,
    weak_stretches,
)
from workbench.napari.session import Session
from workbench.segmentation.preprocess import reorient


@pytest.fixture(scope="module")
def labeller(phantom):
    return Labeller(phantom.ct)


def _session_with_rough(phantom, label="radius", preset="bone", slice_index=8):
    session = Session()
    session.add_structure(label, preset=preset)
    uid = session.add_contour(label, axis="axial", slice=slice_index, points=phantom_contour(phantom, "rough", label, slice_index))
    return session, uid


@pytest.mark.parametrize("axis", ["axial", "coronal", "sagittal"])
def test_slice_and_data_coordinates_agree_with_reorient(phantom, axis):
    volume = phantom.ct
    oriented = reorient(volume, axis).array
    points = np.array([[3.0, 5.0], [4.0, 9.0], [2.0, 1.0]])
    data = slice_to_data(axis, 6, points)
    for (row, col), (z, y, x) in zip(points.astype(int), data.astype(int)):
        assert oriented[6, row, col] == volume.array[z, y, x]
    assert np.transpose(volume.array, dims_order(axis)).shape == oriented.shape
    slice_index, back = data_to_slice(axis, data)
    assert slice_index == 6 and np.allclose(back, points)


@pytest.mark.parametrize("label, preset", [("radius", "bone"), ("skin", "skin"), ("flexors", "muscle")])
def test_fit_matches_ground_truth(phantom, labeller, label, preset):
    session, uid = _session_with_rough(phantom, label, preset)
    rough_median, _ = distance_to_truth(phantom, session.contour(uid).points, label, 8)
    apply_outcomes(session, [run_job(labeller, job) for job in refit_jobs(session, [uid])], description="fit")
    record = session.contour(uid)
    median, p90 = distance_to_truth(phantom, record.points, label, 8)
    limit = {"bone": 0.15, "skin": 0.15, "muscle": 1.0}[preset]
    assert median < limit < rough_median, (median, rough_median)
    assert record.fit["converged"] or preset == "muscle"  # muscle snakes may stop at max_iterations
    assert np.allclose(record.rough, phantom_contour(phantom, "rough", label, 8))
    assert record.weak is not None and len(record.weak) == len(record.points)
    session.undo()
    assert session.contour(uid).fit is None  # undo restores the rough polygon


def test_propagate_to_next_and_previous_slice(phantom, labeller):
    session, uid = _session_with_rough(phantom)
    apply_outcomes(session, [run_job(labeller, job) for job in refit_jobs(session, [uid])], description="fit")
    for step in (1, -1):
        jobs = propagate_jobs(session, labeller, "radius", axis="axial", slice_index=8, step=step)
        assert len(jobs) == 1 and len(jobs[0].neighbours) == 1
        (new,) = apply_outcomes(session, [run_job(labeller, j) for j in jobs], description="propagate")
        record = session.contour(new)
        assert record.slice == 8 + step
        median, _ = distance_to_truth(phantom, record.points, "radius", 8 + step)
        assert median < 0.15
    # propagating again replaces the target slice's contour instead of stacking a second one
    jobs = propagate_jobs(session, labeller, "radius", axis="axial", slice_index=8, step=1)
    apply_outcomes(session, [run_job(labeller, j) for j in jobs], description="propagate")
    assert len(session.contours(slice=9)) == 1
    with pytest.raises(WorkbenchError, match="outside the 16 axial slices"):
        propagate_jobs(session, labeller, "radius", axis="axial", slice_index=8, step=8)
    with pytest.raises(WorkbenchError, match="no radius contour on axial slice 3"):
        propagate_jobs(session, labeller, "radius", axis="axial", slice_index=3, step=1)


def test_fit_range_propagates_and_refits(phantom, labeller):
    session, _ = _session_with_rough(phantom, "ulna", "bone", 4)
    session.add_contour("ulna", axis="axial", slice=6, points=phantom_contour(phantom, "rough", "ulna", 6))
    progress = []
    for done, total, outcomes in fit_range(session, labeller, "ulna", axis="axial", start=4, stop=9):
        progress.append((done, total))
        apply_outcomes(session, outcomes, description="range", merge_key="r")
    assert progress == [(k, 6) for k in range(1, 7)]
    assert sorted(c.slice for c in session.contours()) == [4, 5, 6, 7, 8, 9]
    for record in session.contours():
        median, p90 = distance_to_truth(phantom, record.points, "ulna", record.slice)
        assert median < 0.15 and p90 < 0.5, (record.slice, median, p90)
    session.undo()  # one step for the whole range
    assert sorted(c.slice for c in session.contours()) == [4, 6] and all(c.fit is None for c in session.contours())
    with pytest.raises(WorkbenchError, match="to start the range from"):
        next(fit_range(session, labeller, "ulna", axis="axial", start=0, stop=3))


def test_cryosection_colour_preset_fit(phantom):
    labeller = Labeller(phantom.cryo)
    session = Session()
    session.add_structure("skin", preset="skin")
    uid = session.add_contour("skin", axis="axial", slice=5, points=phantom_contour(phantom, "rough", "skin", 5, modality="cryo"))
    apply_outcomes(session, [run_job(labeller, job) for job in refit_jobs(session, [uid])], description="fit")
    median, _ = distance_to_truth(phantom, session.contour(uid).points, "skin", 5, modality="cryo")
    assert median < 0.2
    preview = labeller.snake_input("axial", session.state.structure("skin").parameters(), 5)
    assert preview.shape == phantom.cryo.shape[1:] and preview.dtype == np.float32


def test_bad_polygon_becomes_a_message_not_a_crash(phantom, labeller):
    session = Session()
    session.add_structure("radius")
    bowtie = np.array([[10.0, 10.0], [30.0, 30.0], [10.0, 30.0], [30.0, 10.0]])
    uid = session.add_contour("radius", axis="axial", slice=2, points=bowtie)
    (outcome,) = [run_job(labeller, job) for job in refit_jobs(session, [uid])]
    assert outcome.result is None and "crosses itself" in outcome.error and "slice 2" in outcome.error


def test_label_volume_matches_phantom_labels(phantom):
    session = Session()
    session.add_structure("radius")
    for k in range(phantom.ct.shape[0]):
        session.add_contour("radius", axis="axial", slice=k, points=phantom_contour(phantom, "truth", "radius", k))
    labels = label_volume(session, phantom.ct.shape)
    truth = np.isin(phantom.ct_labels.array, [6, 7])
    ours = labels == 1
    iou = (ours & truth).sum() / (ours | truth).sum()
    assert iou > 0.95 and labels.dtype == np.uint16


def test_label_volume_of_a_coronal_contour_lands_on_its_plane():
    session = Session()
    session.add_structure("box")
    session.add_contour("box", axis="coronal", slice=3, points=[[1, 2], [1, 6], [4, 6], [4, 2]])
    labels = label_volume(session, (6, 8, 10))
    assert labels[:, 3].sum() == labels.sum() > 0
    assert labels[2, 3, 4] == 1 and labels[2, 2, 4] == 0


def test_weak_stretches_wrap_around():
    points = np.column_stack([np.arange(10.0), np.zeros(10)])
    weak = np.array([1, 1, 0, 0, 1, 0, 0, 1, 1, 1], dtype=bool)
    runs = weak_stretches(points, weak, min_points=2)
    assert [r[:, 0].tolist() for r in runs] == [[7, 8, 9, 0, 1]]
    assert weak_stretches(points, None) == [] and len(weak_stretches(points, np.ones(10, bool))) == 1


def test_importing_the_same_contours_twice_adds_them_once(phantom, tmp_path):
    from workbench.contours import parse_document

    document = parse_document(phantom.truth["ct"])
    session = Session()
    first = import_document(session, document)
    assert len(session.contours()) == len(document.contours) == len(set(first))
    # reopening the same file (e.g. on a session restored from its autosave) changes nothing
    assert import_document(session, document) == first
    assert len(session.contours()) == len(document.contours)
    # a contour that differs is new
    moved = document.contours[0].model_copy(update={"points": (document.contours[0].array() + 0.5).tolist()})
    (extra,) = import_document(session, document.model_copy(update={"contours": [moved]}))
    assert extra not in first and len(session.contours()) == len(document.contours) + 1

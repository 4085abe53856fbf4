"""The labelling session model: structures, contours, undo/redo, autosave sidecar (no Qt)."""

import json

import numpy as np
import pytest

from workbench.errors import WorkbenchError
from workbench.napari.session import Session, sidecar_for

SQUARE = np.array([[10.0, 10.0], [10.0, 30.0], [30.0, 30.0], [30.0, 10.0]])


def test_structures_add_rename_delete_with_contours():
    session = Session()
    session.add_structure("radius", preset="bone")
    session.add_structure("skin", preset="skin", colour="#FF0000")
    uid = session.add_contour("radius", axis="axial", slice=3, points=SQUARE)
    assert [s.name for s in session.state.structures] == ["radius", "skin"]
    assert session.state.structure("skin").colour == "#ff0000"
    with pytest.raises(WorkbenchError, match="already exists"):
        session.add_structure("skin")
    with pytest.raises(WorkbenchError, match="unknown preset"):
        session.add_structure("x", preset="nonsense")
    session.rename_structure("radius", "Radius  bone")
    assert session.contour(uid).structure == "Radius bone"
    session.remove_structure("Radius bone")
    assert session.contours() == [] and [s.name for s in session.state.structures] == ["skin"]


def test_parameters_override_validate_and_reset():
    session = Session()
    session.add_structure("ulna", preset="bone")
    session.set_parameter("ulna", "elasticity", 0.2)
    assert session.state.structure("ulna").parameters().elasticity == 0.2
    with pytest.raises(WorkbenchError, match="unknown parameter"):
        session.set_parameter("ulna", "stiffness", 1.0)
    with pytest.raises(WorkbenchError, match="capture_range must be > 0"):
        session.set_parameter("ulna", "capture_range", 0)
    session.update_structure("ulna", preset="muscle")  # a new preset drops the overrides
    assert session.state.structure("ulna").parameters().elasticity == 0.1
    session.set_parameter("ulna", "elasticity", 0.3)
    session.reset_parameters("ulna")
    assert session.state.structure("ulna").overrides == ()


def test_undo_redo_and_grouped_changes():
    session = Session()
    seen = []
    session.subscribe(seen.append)
    session.add_structure("skin", preset="skin")
    with session.change("two contours"):
        session.add_contour("skin", axis="axial", slice=0, points=SQUARE)
        session.add_contour("skin", axis="axial", slice=1, points=SQUARE + 1)
    assert len(session.contours()) == 2 and seen[-1] == "two contours"
    assert session.undo() == "two contours" and session.contours() == []
    assert session.redo() == "two contours" and len(session.contours()) == 2
    session.undo()
    session.undo()
    assert session.state.structures == () and not session.can_undo and session.undo() is None
    session.redo()
    session.add_structure("bone")  # a new change clears the redo stack
    assert not session.can_redo


def test_merged_steps_undo_together():
    session = Session()
    session.add_structure("skin", preset="skin")
    for k in range(3):
        with session.change("range", merge_key="range-1"):
            session.add_contour("skin", axis="axial", slice=k, points=SQUARE)
    session.undo()
    assert session.contours() == [] and len(session.state.structures) == 1


def test_sync_drawn_detects_new_edited_and_removed_shapes():
    session = Session()
    session.add_structure("skin", preset="skin")
    first, second = session.sync_drawn("skin", axis="axial", shapes=[(None, 2, SQUARE), (None, 2, SQUARE + 40)])
    session.update_contour(first, points=SQUARE * 1.01, rough=SQUARE, fit={"converged": True})
    uids = session.sync_drawn("skin", axis="axial", shapes=[(first, 2, SQUARE * 1.01), (second, 3, SQUARE + 41)])
    assert uids == [first, second]
    assert session.contour(first).fit == {"converged": True}  # untouched shape keeps its fit
    assert session.contour(second).slice == 3 and np.allclose(session.contour(second).rough, SQUARE + 41)
    session.sync_drawn("skin", axis="axial", shapes=[(second, 3, SQUARE + 41)])
    assert [c.uid for c in session.contours()] == [second]
    session.undo()
    assert {c.uid for c in session.contours()} == {first, second}


def test_autosave_and_restore_round_trip(tmp_path):
    sidecar = sidecar_for(tmp_path / "ct.nii.gz")
    assert sidecar == tmp_path / "ct.nii.gz.workbench-session.json"
    session = Session.open(sidecar, image={"shape": [4, 50, 50]})
    assert session.restore_message == ""
    session.add_structure("radius", preset="bone")
    session.set_parameter("radius", "capture_range", 5.0)
    weak = np.zeros(4, dtype=bool)
    weak[1] = True
    uid = session.add_contour("radius", axis="coronal", slice=7, points=SQUARE, rough=SQUARE + 1, fit={"converged": False}, weak=weak)
    reopened = Session.open(sidecar, image={"shape": [4, 50, 50]})
    assert "restored 1 structure(s) and 1 contour(s)" in reopened.restore_message
    record = reopened.contour(uid)
    assert record.axis == "coronal" and record.slice == 7 and np.allclose(record.points, SQUARE)
    assert np.allclose(record.rough, SQUARE + 1) and record.fit == {"converged": False} and record.weak.tolist() == weak.tolist()
    assert reopened.state.structure("radius").parameters().capture_range == 5.0
    assert reopened.add_contour("radius", axis="axial", slice=0, points=SQUARE) > uid
    assert not list(tmp_path.glob(".*tmp"))  # atomic writes leave no temporary files


@pytest.mark.parametrize(
    "content, reason",
    [
        ("{not json", "not valid JSON"),
        (json.dumps({"format": "other"}), "not a labelling session"),
        (json.dumps({"format": "workbench.session/1", "structures": [{"name": "a"}], "contours": []}), "damaged labelling session"),
        (json.dumps({"format": "workbench.session/1", "image": {"shape": [9, 9, 9]}, "structures": [], "contours": []}), "saved for an image of shape"),
    ],
)
def test_corrupt_sidecar_is_kept_as_backup(tmp_path, content, reason):
    sidecar = tmp_path / "ct.workbench-session.json"
    sidecar.write_text(content)
    session = Session.open(sidecar, image={"shape": [4, 50, 50]})
    assert reason in session.restore_message and "kept it as" in session.restore_message
    assert str(sidecar) in session.restore_message  # names the file
    backups = list(tmp_path.glob("ct.workbench-session.json.corrupt-*"))
    assert len(backups) == 1 and backups[0].read_text() == content
    session.add_structure("skin", preset="skin")  # the new session's autosave leaves the backup alone
    assert backups[0].read_text() == content and json.loads(sidecar.read_text())["structures"][0]["name"] == "skin"


def test_background_saver_writes_the_newest_snapshot(tmp_path):
    from workbench.napari.session import BackgroundSaver

    saver = BackgroundSaver()
    session = Session(sidecar=tmp_path / "s.json", saver=saver)
    session.add_structure("skin", preset="skin")
    for k in range(20):
        session.add_contour("skin", axis="axial", slice=k, points=SQUARE + k)
    session.flush()
    saved = json.loads((tmp_path / "s.json").read_text())
    assert len(saved["contours"]) == 20 and saved["contours"][-1]["slice"] == 19
    assert Session.open(tmp_path / "s.json").contour(session.contours()[-1].uid).slice == 19
    assert not list(tmp_path.glob(".*tmp"))


def test_background_saver_reports_a_failed_write(tmp_path):
    from workbench.napari.session import BackgroundSaver

    blocker = tmp_path / "not-a-folder"
    blocker.write_text("")
    session = Session(sidecar=blocker / "s.json", saver=BackgroundSaver())
    session.add_structure("skin", preset="skin")  # the write fails on the worker thread...
    session.flush()
    with pytest.raises(WorkbenchError, match="autosave failed"):  # ...and the next change says so
        session.add_structure("bone")


def test_sidecar_of_read_only_data_goes_to_the_state_folder(tmp_path, monkeypatch):
    import os

    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "state"))
    writable = os.access
    monkeypatch.setattr(os, "access", lambda path, mode: False if str(path) == str(tmp_path / "shared") else writable(path, mode))
    first = sidecar_for(tmp_path / "shared" / "ct_slices")
    assert first.parent == tmp_path / "state" / "anatomy-workbench" / "sessions" and first.name.endswith("-ct_slices.workbench-session.json")
    assert sidecar_for(tmp_path / "shared" / "ct_slices") == first != sidecar_for(tmp_path / "shared" / "other")
    session = Session.open(first)
    session.add_structure("skin", preset="skin")  # the state folder is created on the first save
    assert first.is_file()

"""The *fitting* part of the labelling dock: fit the selected polygons (G) or the whole slice
(Shift-G) in a background thread, the fit quality of the shown slice, and the snap preview
(where the contour under the cursor would go, fitted but not committed).

Every fit of the dock -- propagation's too -- runs through :meth:`FittingPanel.run` /
:meth:`FittingPanel.start`: one worker at a time, its outcomes applied to the session (one
undo step) when it returns, never after the dock has closed.
"""

from __future__ import annotations

from magicgui.widgets import CheckBox, Container, Label, PushButton
from napari.qt.threading import create_worker

from workbench.errors import WorkbenchError
from workbench.napari import labelling


class FittingPanel:
    """Fit actions, quality line and snap preview of the labelling dock ``dock`` (a
    :class:`~workbench.napari.widget.LabellingWidget`)."""

    def __init__(self, dock):
        self.dock = dock
        self.worker = None  # the fit running, if any
        self._hover = None  # (uid, record) under the cursor, or None
        self._hover_worker = None
        self._closed = False
        self.fit_button = PushButton(text="Fit selected [G]")
        self.fit_slice_button = PushButton(text="Fit slice [Shift-G]")
        self.quality = Label(value="")
        self.snap_check = CheckBox(text="snap preview on hover (G commits)")
        self.fit_button.changed.connect(lambda: dock.guard(self.fit_selected))
        self.fit_slice_button.changed.connect(lambda: dock.guard(self.fit_slice))
        self.snap_check.changed.connect(lambda on: None if on else dock.contour_layers.show_snap(None))

    def buttons(self) -> Container:
        return Container(widgets=[self.fit_button, self.fit_slice_button], layout="horizontal", labels=False)

    # -- actions -----------------------------------------------------------------------------
    def fit_selected(self):
        """Fit the polygons selected in the current structure's layer (all of the structure's
        polygons on this slice when none is selected); returns the worker."""
        dock = self.dock
        structure = dock.structure
        uids = dock.contour_layers.selected_uids(structure)
        if not uids:
            uids = [c.uid for c in dock.session.contours(structure=structure, axis=dock.axis, slice=dock.current_slice())]
        if not uids:
            raise WorkbenchError(f"draw a {structure} polygon on this slice first (Shapes polygon tool, P)")
        return self.run(labelling.refit_jobs(dock.session, uids), f"fit {structure}")

    def fit_slice(self):
        """Fit every polygon, of every structure, on the current slice; returns the worker."""
        dock = self.dock
        dock.require_image()
        jobs = labelling.slice_jobs(dock.session, axis=dock.axis, slice_index=dock.current_slice())
        if not jobs:
            raise WorkbenchError(f"no polygon on {dock.axis} slice {dock.current_slice()}")
        return self.run(jobs, "fit slice")

    # -- the one worker ----------------------------------------------------------------------
    def require_idle(self) -> None:
        self.dock.require_image()
        if self.worker is not None:
            raise WorkbenchError("a fit is still running; wait for it or cancel it")

    def run(self, jobs, description: str, *, then=None):
        """Fit ``jobs`` (:mod:`workbench.napari.labelling` jobs) in the background, apply them
        as one undo step called ``description``, then call ``then()``; returns the worker."""
        self.require_idle()
        labeller = self.dock.labeller

        def fit_all():
            return [labelling.run_job(labeller, job) for job in jobs]

        def on_return(outcomes):
            self.apply(outcomes, description)
            if then is not None:
                then()

        # create_worker's underscore keywords are its public options (named so to stay clear
        # of the function's own keyword arguments)
        return self.start(create_worker(fit_all, _start_thread=False, _ignore_errors=True), returned=on_return)

    def start(self, worker, **signals):
        """Connect ``signals`` (signal name -> slot) of ``worker``, start it, return it.  Slots
        are skipped once the dock has closed: a fit finishing after that changes nothing."""
        self.worker = worker
        for name, slot in signals.items():
            getattr(worker, name).connect(self._while_open(slot))
        worker.errored.connect(self._while_open(lambda exc: self.dock.show_status(f"fit failed: {exc}")))
        worker.finished.connect(self._on_worker_finished)
        worker.start()
        return worker

    def _while_open(self, slot):
        return lambda *args: None if self._closed else slot(*args)

    def _on_worker_finished(self) -> None:
        self.worker = None
        if not self._closed:
            self.dock.propagation.cancel_button.enabled = False

    def apply(self, outcomes, description: str, *, merge_key=None) -> None:
        """Put fit ``outcomes`` into the session and say how they went."""
        labelling.apply_outcomes(self.dock.session, outcomes, description=description, merge_key=merge_key)
        errors = [o.error for o in outcomes if o.error]
        fitted = [o for o in outcomes if o.result is not None]
        if errors:
            self.dock.show_status(errors[0])
        elif fitted:
            converged = sum(bool(o.result.converged) for o in fitted)
            self.dock.show_status(f"{description}: {len(fitted)} contour(s), {converged} converged")

    def update_quality(self) -> None:
        """The fit quality of every contour on the shown slice."""
        dock = self.dock
        if dock.labeller is None:
            return
        records = dock.session.contours(axis=dock.axis, slice=dock.current_slice())
        self.quality.value = "\n".join(labelling.quality_text(r) for r in records) or "no contour on this slice"

    # -- snap on hover ---------------------------------------------------------------------
    def on_mouse_move(self, viewer, event) -> None:
        """napari mouse-move callback: the snap preview follows the cursor when enabled."""
        if self.snap_check.value and self.dock.labeller is not None and self.dock.current_structure is not None:
            self.hover(event.position)

    def hover(self, world_position):
        """Preview, without committing, where the contour under ``world_position`` (world mm,
        napari order) would snap; returns the worker fitting it (``None`` if nothing to do)."""
        dock = self.dock
        uid = dock.contour_layers.uid_at(dock.structure, world_position)
        if uid < 0 or not dock.session.has_contour(uid):
            self._hover = None
            dock.contour_layers.show_snap(None)
            return None
        record = dock.session.contour(uid)
        if self._hover is not None and self._hover[1] is record:
            return None  # already previewed (or being fitted)
        self._hover = (uid, record)
        if self._hover_worker is not None:
            self._hover_worker.quit()
        (job,) = labelling.refit_jobs(dock.session, [uid])
        labeller = dock.labeller
        worker = create_worker(lambda: labelling.run_job(labeller, job), _start_thread=False, _ignore_errors=True)
        worker.returned.connect(self._while_open(lambda outcome, record=record: self._on_snap(record, outcome)))
        worker.finished.connect(lambda: setattr(self, "_hover_worker", None))
        self._hover_worker = worker
        worker.start()
        return worker

    def _on_snap(self, record, outcome) -> None:
        still_there = self._hover is not None and self._hover[1] is record
        self.dock.contour_layers.show_snap(outcome.result.points if still_there and outcome.result is not None else None, record)

    def close(self) -> None:
        """Stop listening to the fits still running (they end on their own; a range fit stops
        after its current slice)."""
        self._closed = True
        for worker in (self.worker, self._hover_worker):
            if worker is not None:
                worker.quit()

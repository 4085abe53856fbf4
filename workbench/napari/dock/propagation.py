"""The *propagation* part of the labelling dock: carry the current structure's contours to the
next (K) or previous (J) slice and refit there, or fit a whole range of slices in the
background, slice by slice from a drawn one, with progress, cancel and one undo step."""

from __future__ import annotations

from magicgui.widgets import Container, ProgressBar, PushButton, SpinBox
from napari.qt.threading import create_worker

from workbench.errors import WorkbenchError
from workbench.napari import labelling


class PropagationPanel:
    """Propagation and range controls of the labelling dock ``dock`` (a
    :class:`~workbench.napari.widget.LabellingWidget`); the fits run through its
    :class:`~workbench.napari.dock.fitting.FittingPanel`."""

    def __init__(self, dock):
        self.dock = dock
        self.previous_button = PushButton(text="◀ Propagate [J]")
        self.next_button = PushButton(text="Propagate ▶ [K]")
        self.range_start = SpinBox(label="from", min=0, max=0)
        self.range_stop = SpinBox(label="to", min=0, max=0)
        self.range_button = PushButton(text="Fit range")
        self.cancel_button = PushButton(text="Cancel", enabled=False)
        self.progress = ProgressBar(label="progress", min=0, max=1, value=0)
        self.previous_button.changed.connect(lambda: dock.guard(self.propagate, -1))
        self.next_button.changed.connect(lambda: dock.guard(self.propagate, 1))
        self.range_button.changed.connect(lambda: dock.guard(self.fit_range, self.range_start.value, self.range_stop.value))
        self.cancel_button.changed.connect(self.cancel)

    def widgets(self) -> list:
        """The controls, in the order the dock shows them."""
        row = lambda *widgets: Container(widgets=widgets, layout="horizontal", labels=False)  # noqa: E731
        return [
            row(self.previous_button, self.next_button),
            row(self.range_start, self.range_stop, self.range_button, self.cancel_button),
            self.progress,
        ]

    def set_depth(self, depth: int) -> None:
        """The labelling axis has ``depth`` slices: the range spans them all."""
        for spin in (self.range_start, self.range_stop):
            spin.max = depth - 1
        self.range_stop.value = depth - 1

    def propagate(self, step: int):
        """Carry the structure's contours to the slice ``step`` away, refit there and go there;
        returns the worker."""
        dock = self.dock
        dock.require_image()
        jobs = labelling.propagate_jobs(dock.session, dock.labeller, dock.structure, axis=dock.axis, slice_index=dock.current_slice(), step=step)
        target = jobs[0].slice
        return dock.fitting.run(jobs, f"propagate {dock.structure}", then=lambda: dock.go_to_slice(target))

    def propagate_next(self):
        return self.propagate(1)

    def propagate_previous(self):
        return self.propagate(-1)

    def fit_range(self, start: int, stop: int):
        """Fit the structure on slices ``start`` .. ``stop`` in the background, slice by slice
        (live updates, progress, cancel; one undo step); returns the worker."""
        dock, fitting = self.dock, self.dock.fitting
        fitting.require_idle()
        structure = dock.structure
        if not dock.session.contours(structure=structure, axis=dock.axis, slice=dock.labeller.check_slice(dock.axis, start)):
            raise WorkbenchError(f"draw a {structure} polygon on {dock.axis} slice {start} to start the range from")
        steps = labelling.fit_range(dock.session, dock.labeller, structure, axis=dock.axis, start=start, stop=stop)
        merge_key = object()  # every slice of the range merges into one undo step

        def on_yield(progress):
            done, total, outcomes = progress
            self.progress.max, self.progress.value = total, done
            fitting.apply(outcomes, f"fit {structure} slices {start}-{stop}", merge_key=merge_key)

        self.progress.value = 0
        self.cancel_button.enabled = True
        return fitting.start(create_worker(_generator(steps), _start_thread=False, _ignore_errors=True), yielded=on_yield)

    def cancel(self) -> None:
        """Stop a background range fit after the slice being fitted."""
        worker = self.dock.fitting.worker
        if worker is not None:
            worker.quit()
            self.dock.show_status("cancelling...")


def _generator(steps):
    def run():
        yield from steps

    return run

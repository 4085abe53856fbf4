"""Reconstructed surfaces in the stack view: napari Surface layers in mm, rebuilt on demand from
the current contours, with each surface's quality report in a dock panel.

Meshes are physical ``(x, y, z)`` mm (:mod:`workbench.surfaces.reconstruct`); napari's world axes are
physical ``(z, y, x)`` mm, where the image layers are placed (``scale``/``translate`` or, for a
rotated volume, the full affine), so vertices only change axis order.
The faces keep their winding: napari reverses the axes again when it hands the mesh to vispy, so
the rendered orientation is the physical one (outward normals, correct lighting).
"""

from __future__ import annotations

import threading
from typing import Callable

import numpy as np

SURFACE_PREFIX = "surface: "


def world_from_physical(points) -> np.ndarray:
    """Physical ``(x, y, z)`` mm -> napari world ``(z, y, x)`` mm, the frame in which
    :func:`workbench.napari.labelling.layer_geometry` places every image layer (``scale`` and
    ``translate``, or the full affine of a rotated volume)."""
    return np.asarray(points, dtype=float)[:, ::-1]


def surface_layer_tuples(surfaces: dict, *, colours: dict | None = None) -> list[tuple]:
    """napari layer-data tuples ``((vertices, faces), kwargs, "surface")``, one per entry of
    ``surfaces`` (label -> :class:`workbench.surfaces.reconstruct.Surface` or a bare trimesh)."""
    colours = colours or {}
    layers = []
    for label, surface in surfaces.items():
        mesh = getattr(surface, "mesh", surface)
        vertices = world_from_physical(mesh.vertices).astype(np.float32)
        faces = np.asarray(mesh.faces, dtype=np.int32)
        kwargs = {
            "name": f"{SURFACE_PREFIX}{label}",
            "opacity": 0.6,
            "blending": "translucent_no_depth",
            "shading": "smooth",
            "units": ("mm",) * 3,
            "metadata": {"workbench_surface": label, "quality": getattr(surface, "quality", None)},
        }
        if label in colours:
            kwargs["colormap"] = _single_colour_map(colours[label])
        layers.append(((vertices, faces), kwargs, "surface"))
    return layers


def _single_colour_map(colour):
    from napari.utils.colormaps import Colormap

    rgba = np.asarray(_rgba(colour), dtype=float)
    return Colormap(np.stack([rgba, rgba]), name=f"workbench-{'-'.join(f'{c:.3f}' for c in rgba)}")


def _rgba(colour):
    from napari.utils.colormaps.standardize_color import transform_color

    return transform_color(colour)[0]


def report_text(reports: dict, warnings: dict | None = None) -> str:
    """A plain-text quality table for the dock (one line per surface, then warnings)."""
    lines = [f"{'label':<12} {'closed':>6} {'euler':>5} {'volume mm3':>11} {'fidelity mm':>11} {'rr p5':>6}"]
    for label, quality in reports.items():
        fidelity = quality.get("contour_fidelity_mm", {}).get("mean")
        lines.append(
            f"{label:<12} {str(quality['watertight']):>6} {quality['euler_characteristic']:>5} "
            f"{(quality['volume_mm3'] or 0):>11.1f} {fidelity if fidelity is not None else float('nan'):>11.3f} "
            f"{quality['radius_ratio']['p5']:>6.2f}"
        )
    for label, messages in (warnings or {}).items():
        lines += [f"! {message}" for message in messages]
    return "\n".join(lines)


def build_surfaces(document, *, caps: str = "rounded", edge_length: float | None = None, cache=None) -> tuple[dict, dict, dict]:
    """Reconstruct and finish every label of ``document``: (surfaces, quality reports, warnings).
    Pure (no Qt): :func:`raw_surfaces` then :func:`finish_surfaces`.

    With a :class:`workbench.surfaces.reconstruct.SurfaceCache` (the panel keeps one), a rebuild
    after an edit recomputes only the slices and slabs the edit touched, and finishes (remeshes)
    and reports only the labels whose raw surface changed."""
    from workbench.surfaces.reconstruct import SurfaceCache

    cache = cache if cache is not None else SurfaceCache()
    return finish_surfaces(raw_surfaces(document, caps=caps, cache=cache), edge_length=edge_length, cache=cache)


def raw_surfaces(document, *, caps: str = "rounded", cache=None) -> dict:
    """The raw (marching-cubes) surface of every label with contours on two slices or more,
    label -> :class:`~workbench.surfaces.reconstruct.Surface` (mm); what the panel shows first,
    before finishing and the quality report."""
    from workbench.surfaces.reconstruct import reconstruct_label

    labels = [label for label in document.labels() if len({c.slice for c in document.contours if c.label == label}) >= 2]
    return {label: reconstruct_label(document, label, caps=caps, cache=cache) for label in labels}


def finish_surfaces(raw: dict, *, edge_length: float | None = None, cache=None) -> tuple[dict, dict, dict]:
    """Finish (remesh to ``edge_length``; 0 keeps the raw mesh) and report every surface of
    ``raw``: (surfaces, quality reports, warnings); labels whose raw mesh is unchanged since the
    last call with the same ``cache`` are reused.  Sweeps the cache."""
    from workbench.surfaces.mesh import quality_report
    from workbench.surfaces.reconstruct import SurfaceCache, finish

    cache = cache if cache is not None else SurfaceCache()
    built, reports, warnings = {}, {}, {}
    for label, surface in raw.items():
        key = ("finished", label, edge_length, _mesh_digest(surface.mesh), tuple(surface.warnings))

        def finished(surface=surface):
            done = finish(surface, edge_length=edge_length)
            return done, quality_report(done.mesh, contour_points=done.contour_points)

        built[label], reports[label] = cache.get(key, finished)
        warnings[label] = built[label].warnings
    cache.sweep()  # after the finished surfaces too: the cache holds this rebuild's worth
    return built, reports, warnings


def rebuild_steps(document, *, caps: str = "rounded", edge_length: float | None = None, cache=None, shown=None):
    """The panel's worker, a generator: yields the raw surfaces (shown at once), then returns
    what :func:`build_surfaces` returns.  After an edit the raw surfaces come from the cache's
    slabs in a fraction of a second; finishing and the report follow.

    ``shown``: a ``threading.Event`` the GUI sets once the raw surfaces are in their layers;
    finishing waits for it (at most 10 s), so that it does not hold the GIL against the layer
    update the user is waiting for (measured: the update took 2-3x longer alongside it)."""
    raw = raw_surfaces(document, caps=caps, cache=cache)
    yield raw
    if shown is not None:
        shown.wait(timeout=10.0)
    return finish_surfaces(raw, edge_length=edge_length, cache=cache)


def _same_mesh(current, new) -> bool:
    """Whether a Surface layer's ``(vertices, faces, ...)`` already holds ``new``'s mesh (an
    unchanged label is not re-uploaded to the GPU)."""
    return all(np.shape(a) == np.shape(b) and np.array_equal(a, b) for a, b in zip(current[:2], new[:2]))


def _mesh_digest(mesh) -> str:
    import hashlib

    digest = hashlib.blake2b(digest_size=16)
    digest.update(np.ascontiguousarray(mesh.vertices).tobytes())
    digest.update(np.ascontiguousarray(mesh.faces).tobytes())
    return digest.hexdigest()


class SurfacesPanel:
    """Dock panel: *rebuild surfaces* from the current contours (in a ``thread_worker``), caps and
    edge length options, and the quality report.  ``document_provider()`` returns the current
    ``ContourDocument`` (with the volume's origin and direction), ``colours()`` label -> colour."""

    def __init__(self, viewer, document_provider: Callable, *, colours: Callable | None = None):
        from magicgui.widgets import ComboBox, Container, FloatSpinBox, PushButton, TextEdit

        self.viewer = viewer
        self.document_provider = document_provider
        self.colours = colours or (lambda: {})
        self.caps = ComboBox(label="caps", choices=["rounded", "half", "flat"], value="rounded")
        self.edge_length = FloatSpinBox(label="edge mm (0 raw)", value=1.0, min=0.0, max=20.0, step=0.25)
        self.button = PushButton(text="Rebuild surfaces")
        self.report = TextEdit(value="no surfaces yet")
        self.report.read_only = True
        self.widget = Container(widgets=[self.caps, self.edge_length, self.button, self.report], labels=True)
        self.button.changed.connect(lambda *_: self.rebuild())
        self.worker = None
        self.cache = None  # a SurfaceCache, made on the first rebuild (keeps Qt-free imports lazy)
        self._raw_shown = threading.Event()  # set when a rebuild's raw surfaces are shown; its finishing waits for it
        self._shown: dict = {}  # layer name -> (layer, raw mesh, mesh shown): an unchanged label is skipped
        self._raw: dict = {}  # the last rebuild's raw surfaces

    def rebuild(self):
        """Start reconstructing in the background; layers and report update when it returns."""
        from napari.qt.threading import thread_worker

        document = self.document_provider()
        if document is None or not document.contours:
            self.report.value = "no contours to reconstruct"
            return None
        edge = float(self.edge_length.value) or 0.0
        self.button.enabled = False
        self.report.value = "reconstructing ..."
        if self.cache is None:
            from workbench.surfaces.reconstruct import SurfaceCache

            self.cache = SurfaceCache()
        self._raw_shown = threading.Event()
        worker = thread_worker(rebuild_steps)(document, caps=self.caps.value, edge_length=edge, cache=self.cache, shown=self._raw_shown)
        worker.yielded.connect(self._show_raw)
        worker.returned.connect(self._show)
        worker.errored.connect(self._failed)
        worker.finished.connect(lambda: setattr(self.button, "enabled", True))
        self.worker = worker
        worker.start()
        return worker

    def _show_raw(self, surfaces) -> None:
        """The raw surfaces, at once; the quality report waits for :meth:`_show`."""
        try:
            self._raw = surfaces
            self._update_layers(surfaces, {label: None for label in surfaces})
            self.report.value = f"{len(surfaces)} raw surface(s) shown; finishing and checking ..."
        finally:
            self._raw_shown.set()

    def _show(self, result) -> None:
        surfaces, reports, warnings = result
        self._update_layers(surfaces, reports, raw=self._raw)
        self.report.value = report_text(reports, warnings)

    def _update_layers(self, surfaces: dict, reports: dict, *, raw: dict | None = None) -> None:
        """Show ``surfaces`` (label -> surface; ``raw``: label -> the raw surface each was
        finished from, if they are finished).  A label whose mesh is the one its layer shows, or
        (raw) the one the shown finished mesh was made from, is left alone: nothing re-uploaded."""
        from workbench.napari import _vispy_normals

        _vispy_normals.install()
        colours = self.colours()
        for label, surface in surfaces.items():
            name, mesh = f"{SURFACE_PREFIX}{label}", getattr(surface, "mesh", surface)
            source = getattr(raw[label], "mesh", raw[label]) if raw and label in raw else mesh
            layer = self.viewer.layers[name] if name in self.viewer.layers else None
            shown_layer, shown_source, shown_mesh = self._shown.get(name, (None, None, None))
            if layer is not None and layer is shown_layer and source is shown_source and (mesh is shown_mesh or mesh is source):
                if reports[label] is not None:
                    layer.metadata = layer.metadata | {"quality": reports[label]}
                continue
            [(data, kwargs, _)] = surface_layer_tuples({label: surface}, colours=colours)
            kwargs["metadata"] = kwargs["metadata"] | {"quality": reports[label]}
            if layer is None:
                layer = self.viewer.add_surface(data, **kwargs)
            else:
                if not _same_mesh(layer.data, data):
                    layer.data = data
                layer.metadata = kwargs["metadata"]
            self._shown[name] = (layer, source, mesh)
        stale = [layer.name for layer in self.viewer.layers if layer.name.startswith(SURFACE_PREFIX) and layer.name[len(SURFACE_PREFIX):] not in surfaces]
        for name in stale:
            self.viewer.layers.remove(name)
            self._shown.pop(name, None)

    def _failed(self, error) -> None:
        self.report.value = f"reconstruction failed: {error}"

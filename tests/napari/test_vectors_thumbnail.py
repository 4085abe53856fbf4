"""The array-built Vectors thumbnail the workbench gives napari equals napari's own, bit for bit."""

import numpy as np
import pytest

from workbench.napari import _vectors_thumbnail


@pytest.fixture
def drawn(monkeypatch):
    """The arrays the thumbnail methods draw, as they are given to the layer (napari's blending
    with the background then washes a Vectors thumbnail out: compare what was drawn)."""
    from napari.layers import Layer, Vectors

    arrays = []
    setter = Layer.thumbnail.fset

    def recording(layer, thumbnail):
        arrays.append(np.array(thumbnail))
        setter(layer, thumbnail)

    monkeypatch.setattr(Vectors, "thumbnail", property(Layer.thumbnail.fget, recording), raising=False)
    return arrays


@pytest.fixture
def napari_thumbnail(drawn):
    """Layer -> (the thumbnail array drawn by the workbench's method, by napari's)."""
    from napari.layers import Vectors

    assert _vectors_thumbnail.install() and _vectors_thumbnail.install()  # idempotent
    assert Vectors._update_thumbnail is _vectors_thumbnail.update_thumbnail
    original = _vectors_thumbnail.ORIGINAL
    assert original is not None and original is not _vectors_thumbnail.update_thumbnail

    def both(layer):
        drawn.clear()
        _vectors_thumbnail.update_thumbnail(layer)
        original(layer)
        mine, theirs = drawn
        assert mine.dtype == np.uint8 and mine.shape == layer._thumbnail_shape
        return mine, theirs

    return both


def _display(layer, ndisplay):
    from napari.components import Dims

    layer._slice_dims(Dims(ndim=layer.ndim, ndisplay=ndisplay), force=True)


def _vectors(count, seed, *, ndim=3, scale=30.0):
    rng = np.random.default_rng(seed)
    vectors = rng.normal(size=(count, 2, ndim)) * scale
    vectors[: count // 5, 1] = 0.0  # zero-length vectors: a single point, or none
    vectors[count // 5: count // 4, 1] = 1e-3  # shorter than a pixel
    vectors[::2, :, 0] = 0.0  # half of them in the 2-D slice at 0
    return vectors


@pytest.mark.parametrize("ndisplay", [2, 3])
@pytest.mark.parametrize("count", [1, 7, 60, 1024])
def test_the_thumbnail_is_napari_s(napari_thumbnail, count, ndisplay):
    from napari.layers import Vectors

    rng = np.random.default_rng(count)
    colours = rng.integers(0, 2, size=(count, 4)).astype(float)  # napari's uint8 cast keeps 0 and 1 only
    colours[:, 3] = 1.0
    layer = Vectors(_vectors(count, count), ndim=3, edge_color=colours, length=1.7, opacity=0.8)
    _display(layer, ndisplay)
    if not len(layer._view_data):
        pytest.skip("no vector in the slice")
    mine, theirs = napari_thumbnail(layer)
    np.testing.assert_array_equal(mine, theirs)
    if count > 1:  # something was drawn, in more than one colour
        assert len(np.unique(mine.reshape(-1, 4), axis=0)) > 2


def test_the_model_view_s_layers_get_napari_s_thumbnails(napari_thumbnail):
    """Frames (one colour, a length of 20 mm) and crowded short segments (the action lines)."""
    from napari.layers import Vectors

    from workbench.napari.model_view import frame_vectors

    frames = [np.eye(4)] + [np.block([[np.linalg.qr(np.random.default_rng(s).normal(size=(3, 3)))[0], np.random.default_rng(s).normal(size=(3, 1)) * 80],
                                      [np.zeros((1, 3)), np.ones((1, 1))]]) for s in range(12)]
    steps = np.cumsum(np.random.default_rng(3).normal(size=(400, 3)), axis=0)
    segments = np.stack([steps[:-1], np.diff(steps, axis=0)], axis=1)
    for data, colour in ((frame_vectors(frames), "royalblue"), (segments, "crimson"), (segments, "white")):
        layer = Vectors(data, edge_color=colour, vector_style="line", length=1.0)
        for ndisplay in (2, 3):
            _display(layer, ndisplay)
            mine, theirs = napari_thumbnail(layer)
            np.testing.assert_array_equal(mine, theirs)
    assert (mine[..., :3] == 1).any()  # the white segments were drawn


def test_napari_s_own_method_where_it_samples_or_has_nothing(napari_thumbnail, monkeypatch):
    from napari.layers import Vectors

    calls = []
    monkeypatch.setattr(_vectors_thumbnail, "ORIGINAL", lambda layer: calls.append(layer))
    for layer in (Vectors(_vectors(1025, 1, ndim=2)), Vectors(np.zeros((0, 2, 3)), ndim=3)):
        calls.clear()
        _vectors_thumbnail.update_thumbnail(layer)
        assert calls == [layer]


def test_a_changed_napari_method_is_left_alone(monkeypatch):
    monkeypatch.setattr(_vectors_thumbnail, "_NAPARI_SOURCE", "0" * 64)
    from napari.layers import Vectors

    if Vectors.__dict__["_update_thumbnail"] is _vectors_thumbnail.update_thumbnail:
        monkeypatch.setattr(Vectors, "_update_thumbnail", _vectors_thumbnail.ORIGINAL)
    assert not _vectors_thumbnail.install()
    assert Vectors.__dict__["_update_thumbnail"] is not _vectors_thumbnail.update_thumbnail

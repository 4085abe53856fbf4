"""Fuzzing the readers (issue 18, item 8): whatever a contour document, a recipe or a JSON
file holds, reading it either succeeds or raises a one-line WorkbenchError -- never another
exception, never a traceback."""

from __future__ import annotations

import json

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from workbench.contours import parse_document
from workbench.errors import WorkbenchError
from workbench.io import read_json
from workbench.pipeline.run import load_recipe, plan

numbers = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**6, 10**6), st.booleans(), st.none(), st.text(max_size=5))
points = st.lists(st.one_of(st.tuples(numbers, numbers), st.lists(numbers, max_size=3), numbers), max_size=6)
contour = st.fixed_dictionaries({}, optional={"label": st.one_of(st.text(max_size=8), numbers), "slice": numbers, "points": points,
                                              "preset": st.one_of(st.none(), st.text(max_size=6))})
document = st.fixed_dictionaries(
    {"format": st.sampled_from(["workbench.contours/1", "workbench.contours/1", "other"])},
    optional={"axis": st.one_of(st.sampled_from(["axial", "coronal", "sagittal"]), st.text(max_size=4)),
              "spacing": st.lists(numbers, max_size=4), "slice_positions": st.lists(numbers, max_size=4),
              "contours": st.lists(contour, max_size=4)},
)


def assert_one_line(error: WorkbenchError) -> None:
    assert "\n" not in str(error) and str(error)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(document)
def test_any_contour_document_parses_or_fails_in_one_line(data):
    try:
        parse_document(data)
    except WorkbenchError as error:
        assert_one_line(error)


step = st.fixed_dictionaries({"id": st.one_of(st.sampled_from(["phantom", "segment", "load", "reconstruct", "x:y", ""]), numbers)},
                             optional={"name": st.one_of(st.text(max_size=10), numbers),
                                       "parameters": st.dictionaries(st.sampled_from(["seed", "modality", "image", "labels", "source"]),
                                                                     st.one_of(numbers, st.text(max_size=10)), max_size=3)})
recipe = st.fixed_dictionaries({"steps": st.lists(step, max_size=3)},
                               optional={"format": st.sampled_from(["workbench.recipe/1", "x"]), "name": st.text(max_size=5),
                                         "requires": st.lists(st.text(max_size=6), max_size=2)})


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(recipe)
def test_any_recipe_plans_or_fails_in_one_line(tmp_path, data):
    path = tmp_path / "r.json.yaml"
    path.write_text(json.dumps(data))  # JSON is YAML
    try:
        planned, base = load_recipe(path)
        plan(planned, base=base)
    except WorkbenchError as error:
        assert_one_line(error)


@pytest.mark.parametrize("text", ["[" * 100_000, '{"a":' * 50_000 + "1" + "}" * 50_000, "\x00\xff", "", "[]"])
def test_hostile_json_files_fail_in_one_line(tmp_path, text):
    path = tmp_path / "doc.json"
    path.write_bytes(text.encode("utf-8", "surrogateescape") if isinstance(text, str) else text)
    with pytest.raises(WorkbenchError) as error:
        read_json(path)
    assert_one_line(error.value)

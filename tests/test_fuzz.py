"""Fuzzing the readers and the options (issue 18, item 8): whatever a contour document, a
recipe, a JSON file, a command's numeric option or a step's parameter holds, reading it either
succeeds (with a value in range) or raises a one-line error -- never another exception, never a
traceback.  Examples are few and small: the whole file runs in about half a minute."""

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
              "origin": st.lists(numbers, max_size=4), "direction": st.lists(st.lists(numbers, max_size=3), max_size=3),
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


# ----------------------------------------------------------------------------------------------
# every numeric option of every command, and every numeric parameter of every step
# ----------------------------------------------------------------------------------------------
def _commands(command, path=()):
    """``(command path, click command)`` of every leaf command of the ``workbench`` app (plugins'
    commands included: a group lists them when asked, as for a user)."""
    if hasattr(command, "list_commands"):
        context = command.context_class(command, info_name=path[-1] if path else "workbench")
        for name in sorted(command.list_commands(context)):
            yield from _commands(command.get_command(context, name), (*path, name))
    else:
        yield path, command


def _numeric_options():
    import typer.main

    from workbench.cli.main import app

    return [(path, command, param) for path, command in _commands(typer.main.get_command(app))
            for param in command.params if getattr(param.callback, "allowed", None) is not None]


NUMERIC_OPTIONS = _numeric_options()
#: what a user might type for a number: numbers of every size, non-finite ones, words, booleans
typed = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(str), st.integers(-10**12, 10**12).map(str),
    st.sampled_from(["true", "false", "nan", "-inf", "1e400", "0x10", "1_000", "", " ", "--", "½", "NaN", "-0"]), st.text(max_size=6),
)


def _placeholders(command, skip) -> list[str]:
    """Values for the parameters a command requires (parsing never reads them)."""
    args, positional = [], []
    for param in command.params:
        if param.required and param is not skip:
            values = ["x"] * max(param.nargs, 1)
            positional += values if param.param_type_name == "argument" else []
            args += [] if param.param_type_name == "argument" else [param.opts[0], *values]
    return positional + args


def _as_number(text: str):
    try:
        return float(text)
    except ValueError:
        return None


def test_every_command_with_a_numeric_option_is_fuzzed():
    names = {(" ".join(path), param.opts[0]) for path, _, param in NUMERIC_OPTIONS}
    assert {("phantom", "--seed"), ("reconstruct", "--smooth"), ("segment", "--spacing"), ("match", "--holdout"),
            ("model template", "--patch-radius"), ("gui", "--slice")} <= names


@pytest.mark.parametrize("path, command, param", NUMERIC_OPTIONS, ids=[f"{' '.join(p)} {o.opts[0]}" for p, _, o in NUMERIC_OPTIONS])
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_any_numeric_option_value_parses_in_range_or_fails_in_one_line(path, command, param, data):
    from typer._click import exceptions as click_errors

    allowed = param.callback.allowed
    values = data.draw(st.lists(typed, min_size=param.nargs, max_size=param.nargs))
    args = _placeholders(command, param) + [param.opts[0], *values]
    numbers = [_as_number(v) for v in values]
    acceptable = all(n is not None and allowed.contains(n) for n in numbers)
    try:
        context = command.make_context(" ".join(path), list(args))
    except WorkbenchError as error:
        assert_one_line(error)
        assert str(error).startswith(f"{param.opts[0]} must be {allowed.describe()}, got ")
        assert not acceptable, (values, str(error))
    except click_errors.UsageError as error:  # e.g. a value that looks like an option: "--"
        assert "\n" not in error.format_message() and any(v.startswith("-") or not v.strip() for v in values), (values, error.format_message())
    else:
        parsed = context.params[param.name]
        parsed = parsed if isinstance(parsed, tuple) else (parsed,)
        assert acceptable and all(allowed.contains(v) for v in parsed), (values, parsed)


def _step_numeric_fields():
    from workbench.plugins import discover

    found = discover()
    return [(step_id, step, name) for step_id, step in sorted(found.steps.items()) for name, info in step.Parameters.model_fields.items()
            if any(t in str(info.annotation) for t in ("int", "float"))]


STEP_FIELDS = _step_numeric_fields()
json_values = st.one_of(numbers, st.lists(numbers, max_size=4), st.dictionaries(st.text(max_size=4), numbers, max_size=2))


@pytest.mark.parametrize("step_id, step, name", STEP_FIELDS, ids=[f"{s}.{n}" for s, _, n in STEP_FIELDS])
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(value=json_values)
def test_any_step_parameter_value_validates_or_fails_in_one_line(step_id, step, name, value):
    from workbench.plugins import validate_parameters

    required = {n: "ct" for n, info in step.Parameters.model_fields.items() if info.is_required() and n != name}
    try:
        validate_parameters(step, required | {name: value})
    except WorkbenchError as error:
        assert_one_line(error)
        assert f"step {step_id!r}" in str(error)


@settings(max_examples=60, deadline=None)
@given(op=st.sampled_from(["median", "gaussian", "edge_preserving", "window_level", "downsample"]),
       name=st.sampled_from(["radius", "sigma_mm", "iterations", "window", "level", "factors"]), value=json_values)
def test_any_preprocessing_operation_validates_or_fails_in_one_line(op, name, value):
    from workbench.plugins import discover, validate_parameters
    from workbench.ranges import Range

    step = discover().steps["preprocess"]
    try:
        parameters = validate_parameters(step, {"modality": "ct", "operations": [{"op": op, name: value}]})
    except WorkbenchError as error:
        assert_one_line(error)
        assert f"operations.0.{name}" in str(error)
    else:  # what passes is a finite number (three for factors), never true
        accepted = getattr(parameters.operations[0], name)
        assert all(Range().contains(v) and not isinstance(v, bool) for v in (accepted if name == "factors" else [accepted]))


@pytest.mark.parametrize("requires", [[""], ["../x"], ["a b"]])
def test_a_required_package_that_is_no_package_name_fails_in_one_line(tmp_path, requires):
    """Found by the recipe fuzz test: an empty name reached importlib.metadata (ValueError)."""
    path = tmp_path / "r.json.yaml"
    path.write_text(json.dumps({"requires": requires, "steps": [{"id": "phantom"}]}))
    with pytest.raises(WorkbenchError, match="is not a package name") as error:
        planned, base = load_recipe(path)
        plan(planned, base=base)
    assert_one_line(error.value)

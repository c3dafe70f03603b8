"""Command-line options generated from MapConfig's fields, so that every parameter can be set on the
command line under its own name (--resolution, --free-margin, --prior-a, --map-center X,Y,Z, …)
with MapConfig's own description as its help, and none is forgotten when a field is added."""
import dataclasses
import inspect
import re
from typing import Optional

import typer

from ..core.config import MapConfig
from ..core.errors import ConfigError

# Fields the command line does not take: a dataset's reader says its dimension.
NOT_OPTIONS = ("dim",)
PANEL = "Parameters"


def option_name(field: str) -> str:
    """--resolution, --prior-a, --map-center: the option of a config field."""
    return "--" + field.lower().replace("_", "-")


def field_help() -> dict:
    """{field: its description} from the Attributes section of MapConfig's docstring ("a, b: text" lines
    describe both fields; continuation lines are indented further)."""
    text = MapConfig.__doc__.split("Attributes:", 1)[1]
    helps, current = {}, []
    for line in text.splitlines():
        match = re.match(r"^ {8}([A-Za-z_0-9, ]+): (.*)$", line)
        if match:
            current = [name.strip() for name in match.group(1).split(",")]
            for name in current:
                helps[name] = match.group(2).strip()
        elif line.startswith(" " * 12) and current:
            for name in current:
                helps[name] += " " + line.strip()
    return helps


def _is_list(field) -> bool:
    return "list" in str(field.type)


def config_parameters() -> list:
    """inspect.Parameters (keyword-only, default None: not given) of a typer command, one per field."""
    helps = field_help()
    parameters = []
    for field in dataclasses.fields(MapConfig):
        if field.name in NOT_OPTIONS:
            continue
        help_text = helps.get(field.name, "")
        if _is_list(field):
            annotation, help_text = Optional[str], f"comma-separated numbers: {help_text}"
        elif field.type in (bool, "bool"):
            annotation = Optional[bool]
        else:
            kind = {"float": float, "int": int, "str": str}.get(field.type, field.type)
            annotation = Optional[kind]
        names = (f"{option_name(field.name)}/--no-{option_name(field.name)[2:]}",) if annotation == Optional[bool] \
            else (option_name(field.name),)
        parameters.append(inspect.Parameter(field.name, inspect.Parameter.KEYWORD_ONLY, annotation=annotation,
                                            default=typer.Option(None, *names, help=help_text,
                                                                 rich_help_panel=PANEL, show_default=False)))
    return parameters


def config_overrides(values: dict) -> dict:
    """The MapConfig fields given on the command line ({field: value}, lists parsed from 'X,Y,Z');
    ConfigError naming the option for a list that is not numbers."""
    fields = {f.name: f for f in dataclasses.fields(MapConfig)}
    overrides = {}
    for name, value in values.items():
        if name not in fields or value is None:
            continue
        if _is_list(fields[name]):
            try:
                # whole numbers stay integers (class ids); the rest are floats
                value = [int(v) if v.strip().lstrip("-").isdigit() else float(v) for v in str(value).split(",")]
            except ValueError:
                raise ConfigError(f"{option_name(name)} must be comma-separated numbers X,Y[,Z], got {value!r}") \
                    from None
        overrides[name] = value
    return overrides


def with_config_options(function):
    """The function, with one keyword-only option per MapConfig field appended to its signature (typer
    reads __signature__); they reach it in **kwargs."""
    signature = inspect.signature(function)
    own = [p for p in signature.parameters.values() if p.kind != inspect.Parameter.VAR_KEYWORD]
    function.__signature__ = signature.replace(parameters=own + config_parameters())
    return function

"""The machinery of the configuration, apart from what it configures: :func:`key` (a field
with its description and allowed range), the loader that checks every value against its
field's type and range and fails with one line naming the key, the value and what is allowed
(:func:`config_from_mapping`), ``--set`` overrides, and the way back to TOML
(:func:`config_to_mapping`). The sections live by layer in :mod:`rfqd_rt.config_algorithm`,
:mod:`rfqd_rt.config_runtime` and :mod:`rfqd_rt.config_hardware`; :mod:`rfqd_rt.config`
puts them together.
"""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
import typing
from collections.abc import Mapping, Sequence
from typing import Any, Literal

__all__ = [
    "DOC_LIMIT",
    "ConfigError",
    "Override",
    "annotated_toml",
    "apply_overrides",
    "choices_of",
    "config_from_mapping",
    "config_to_mapping",
    "dotted_keys",
    "field_decisions",
    "field_docs",
    "key",
    "reference_markdown",
    "toml_value",
]


class ConfigError(ValueError):
    """A configuration value is unknown, of the wrong type or out of range (one-line message)."""


def key(
    default: Any,
    doc: str,
    *,
    gt: float | None = None,
    ge: float | None = None,
    lt: float | None = None,
    le: float | None = None,
    infinite: bool = False,
    decision: str | None = None,
) -> Any:
    """Declare a config field with its default, its one-line description and its allowed
    range.

    Args:
        doc: one line, at most :data:`DOC_LIMIT` characters; the reason for a measured
            default belongs in its decision record, not here.
        infinite: the value may be ``inf`` (e.g. ``run.speed``); otherwise a number must be
            finite.
        decision: the slug of the record in ``docs/decisions/`` that chose the default.
    """
    bounds = {"gt": gt, "ge": ge, "lt": lt, "le": le}
    return dataclasses.field(
        default=default,
        metadata={
            "doc": doc,
            "bounds": {k: v for k, v in bounds.items() if v is not None},
            "infinite": infinite,
            "decision": decision,
        },
    )


DOC_LIMIT = 100  # characters of a key's one-line description


def _check_bounds(
    name: str, value: float, bounds: Mapping[str, float], *, infinite: bool = False
) -> None:
    if isinstance(value, float) and math.isnan(value):
        raise ConfigError(f"config: {name} = nan: must be a number")
    if isinstance(value, float) and math.isinf(value) and not infinite:
        raise ConfigError(f"config: {name} = {value}: must be a finite number")
    tests = {
        "gt": (lambda v, b: v > b, "> {}"),
        "ge": (lambda v, b: v >= b, ">= {}"),
        "lt": (lambda v, b: v < b, "< {}"),
        "le": (lambda v, b: v <= b, "<= {}"),
    }
    for op, bound in bounds.items():
        if not tests[op][0](value, bound):
            allowed = " and ".join(tests[o][1].format(b) for o, b in bounds.items())
            raise ConfigError(f"config: {name} = {value!r}: must be {allowed}")


def choices_of(cls: type, name: str) -> tuple[str, ...]:
    """The allowed values of field ``name`` of ``cls``, a ``Literal`` (the CLI's choices)."""
    tp = typing.get_type_hints(cls)[name]
    if typing.get_origin(tp) is not Literal:
        raise TypeError(f"{cls.__name__}.{name} is not a Literal")
    return tuple(typing.get_args(tp))


def _type_name(tp: Any) -> str:
    if typing.get_origin(tp) is Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(tp))
    if typing.get_origin(tp) is tuple:
        element = typing.get_args(tp)[0]
        if typing.get_origin(element) is tuple:
            return "a list of [number, number] pairs"
        return f"a list of {({str: 'strings', int: 'integers', float: 'numbers'})[element]}"
    return {float: "a number", int: "an integer", bool: "true or false", str: "a string"}.get(
        tp, str(tp)
    )


def _coerce(name: str, value: Any, tp: Any) -> Any:
    """Return ``value`` as type ``tp`` or raise ConfigError; never converts across kinds."""
    origin = typing.get_origin(tp)
    wrong = ConfigError(f"config: {name} = {value!r}: must be {_type_name(tp)}")
    if origin is Literal:
        if value not in typing.get_args(tp) or isinstance(value, bool):
            raise wrong
        return value
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, list | tuple):
            raise wrong
        if len(args) == 2 and args[1] is Ellipsis:  # tuple[X, ...]: any length
            elements = [args[0]] * len(value)
        elif len(value) == len(args):  # tuple[X, Y]: exactly these
            elements = list(args)
        else:
            raise wrong
        try:
            return tuple(_coerce(name, v, e) for v, e in zip(value, elements, strict=True))
        except ConfigError:
            raise wrong from None
    if tp is bool:
        if not isinstance(value, bool):
            raise wrong
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise wrong
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise wrong
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise wrong
        return value
    raise TypeError(f"unsupported config type {tp!r} for {name}")  # a bug in this module


def config_from_mapping(mapping: Mapping[str, Any], cls: type, prefix: str = "") -> Any:
    """Build and validate ``cls`` from a (TOML-like) mapping; missing keys take the defaults."""
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for name in mapping:
        if name not in fields:
            where = f"[{prefix[:-1]}]" if prefix else "the top level"
            raise ConfigError(
                f"config: unknown key '{prefix}{name}' in {where} (allowed: {', '.join(fields)})"
            )
    values: dict[str, Any] = {}
    for name, field in fields.items():
        if name not in mapping:
            continue
        full = prefix + name
        tp = hints[name]
        raw = mapping[name]
        if dataclasses.is_dataclass(tp):
            if not isinstance(raw, Mapping):
                raise ConfigError(f"config: {full} = {raw!r}: must be a table [{full}]")
            values[name] = config_from_mapping(raw, tp, prefix=full + ".")
            continue
        value = _coerce(full, raw, tp)
        bounds = field.metadata.get("bounds", {})
        infinite = field.metadata.get("infinite", False)
        for number in _numbers(value):
            _check_bounds(full, number, bounds, infinite=infinite)
        values[name] = value
    return cls(**values)


def _numbers(value: Any) -> list[float]:
    """The numbers in a value (a list's elements too), each checked against the bounds."""
    if isinstance(value, bool):
        return []
    if isinstance(value, int | float):
        return [value]
    if isinstance(value, tuple):
        return [n for v in value for n in _numbers(v)]
    return []


Override = str | tuple[str, Any]


def _parse_override_value(text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text  # a bare word is a string: run.variant=rfqd


def apply_overrides(mapping: Mapping[str, Any], overrides: Sequence[Override]) -> dict[str, Any]:
    """Return a copy of ``mapping`` with each override set (see :func:`parse_config`)."""
    result: dict[str, Any] = {
        k: dict(v) if isinstance(v, Mapping) else v for k, v in mapping.items()
    }
    for item in overrides:
        if isinstance(item, tuple):
            path, value = item
            sep = "="
        else:
            path, sep, raw = item.partition("=")
            value = _parse_override_value(raw.strip())
        parts = path.strip().split(".")
        if not sep or len(parts) != 2 or not all(parts):
            raise ConfigError(
                f"config: override {item!r}: must look like section.key=value "
                "(e.g. zones.beta_m=0.2)"
            )
        section, name = parts
        table = result.setdefault(section, {})
        if not isinstance(table, dict):
            raise ConfigError(f"config: override {item!r}: '{section}' is not a table")
        table[name] = value
    return result


def _plain(value: Any) -> Any:
    return [_plain(v) for v in value] if isinstance(value, tuple | list) else value


def config_to_mapping(config: Any) -> dict[str, Any]:
    """The config as plain TOML-compatible values (tuples become lists)."""
    out: dict[str, Any] = {}
    for field in dataclasses.fields(config):
        value = getattr(config, field.name)
        if dataclasses.is_dataclass(value):
            out[field.name] = config_to_mapping(value)
        else:
            out[field.name] = _plain(value)
    return out


def dotted_keys(mapping: Mapping[str, Any]) -> dict[str, Any]:
    """``{"section.key": value}`` of a config mapping (:func:`config_to_mapping`'s, or the
    same read back from JSON or TOML)."""
    return {
        f"{section}.{key}": value
        for section, table in mapping.items()
        for key, value in table.items()
    }


def field_docs(cls: type) -> dict[str, str]:
    """``section.key`` -> one-line description, for help texts and the config test."""
    docs: dict[str, str] = {}
    hints = typing.get_type_hints(cls)
    for field in dataclasses.fields(cls):
        tp = hints[field.name]
        if dataclasses.is_dataclass(tp):
            for sub, doc in field_docs(tp).items():
                docs[f"{field.name}.{sub}"] = doc
        else:
            docs[field.name] = field.metadata.get("doc", "")
    return docs


# What ``rfqd-rt run --resume`` may change: budgets, pacing and the runtime around the
# algorithm. Every other key shapes the saved state (archive rules, model, controller,
# zones...), so a checkpoint taken under another value of it is refused.


def toml_value(value: Any) -> str:
    """``value`` as an inline TOML value (the form ``config.toml`` writes it in)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, tuple | list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    raise TypeError(f"no TOML form for {value!r}")


def _sections(cls: type) -> list[tuple[str, type]]:
    hints = typing.get_type_hints(cls)
    return [(f.name, hints[f.name]) for f in dataclasses.fields(cls)]


def _section_doc(section: type) -> str:
    return (section.__doc__ or "").strip().split("\n\n")[0].replace("\n", " ")


def _default(field: dataclasses.Field[Any]) -> Any:
    if field.default is not dataclasses.MISSING:
        return field.default
    return field.default_factory()  # type: ignore[misc]


def annotated_toml(cls: type, header: Sequence[str] = ()) -> str:
    """Every key of ``cls`` at its default with its one-line doc as a comment: what
    ``rfqd-rt config --annotated`` prints and the shipped ``config.toml`` is."""
    lines = [f"# {line}".rstrip() for line in header]
    for name, section in _sections(cls):
        lines += ["", f"[{name}]  # {_section_doc(section)}"]
        for field in dataclasses.fields(section):
            doc = field.metadata.get("doc", "")
            lines.append(f"{field.name} = {toml_value(_default(field))}  # {doc}")
    return "\n".join(lines).lstrip("\n") + "\n"


def _allowed(field: dataclasses.Field[Any], tp: Any) -> str:
    words = {"gt": ">", "ge": ">=", "lt": "<", "le": "<="}
    bounds = field.metadata.get("bounds", {})
    limits = " and ".join(f"{words[op]} {bound}" for op, bound in bounds.items())
    kind = _type_name(tp)
    return f"{kind}, {limits}" if limits else kind


def reference_markdown(cls: type, intro: str, decisions: str) -> str:
    """The configuration reference (``docs/configuration.md``): per section, every key with
    its default, what it allows, what it means and the decision record behind it."""
    lines = [intro.rstrip(), ""]
    for name, section in _sections(cls):
        lines += [f"## `[{name}]`", "", _section_doc(section), ""]
        lines += ["| key | default | allowed | meaning |", "|---|---|---|---|"]
        hints = typing.get_type_hints(section)
        for field in dataclasses.fields(section):
            doc = field.metadata.get("doc", "").replace("|", "\\|")
            slug = field.metadata.get("decision")
            if slug:
                doc += f" ([why]({decisions}/{slug}.md))"
            allowed = _allowed(field, hints[field.name]).replace("|", "\\|")
            default = toml_value(_default(field)).replace("|", "\\|")
            lines.append(f"| `{field.name}` | `{default}` | {allowed} | {doc} |")
        lines.append("")
    return "\n".join(lines)


def field_decisions(cls: type) -> dict[str, str]:
    """``section.key`` -> the decision record slug, for the keys chosen by measurement."""
    found: dict[str, str] = {}
    for name, section in _sections(cls):
        for field in dataclasses.fields(section):
            if field.metadata.get("decision"):
                found[f"{name}.{field.name}"] = field.metadata["decision"]
    return found

"""Typed plugin configs: the base of every detector's and feature's config model.

A plugin declares its settings once, as a pydantic model with ``extra="forbid"``
(defaults, types, descriptions and the checks the plugin needs), and gets
the validated model as ``self.config``. A misspelt key or a wrong type is
then an error naming the setting, not a silently ignored key::

    >>> from pydantic import Field
    >>> class FlowSettings(FeatureConfig):
    ...     width: int = Field(default=320, ge=0, description="working width in pixels")
    >>> FlowSettings.model_validate({"width": 160})["width"]
    160
    >>> [issue.message for issue in config_issues(FlowSettings, {"widht": 1}, "feature 'flow'")]
    ["unknown setting of feature 'flow' (known: width)"]

Plugin bodies written against the untyped dicts keep working: a config
reads as a read-only mapping (``config["width"]``, ``config.get("width", 0)``,
``dict(config)``, ``{**config}``).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, TypeVar

from pydantic import BaseModel, ConfigDict, ValidationError
from pydantic_core import PydanticUndefined

from taskmon.errors import ConfigError, Problem


class PluginConfig(BaseModel):
    """Settings of one plugin instance: validated, with defaults, read like a mapping."""

    model_config = ConfigDict(extra="forbid", validate_default=True, protected_namespaces=())

    # -- read-only mapping access, for plugin bodies written against dicts ------------------
    def __getitem__(self, key: str) -> Any:
        if key not in type(self).model_fields:
            raise KeyError(key)
        return getattr(self, key)

    def get(self, key: str, default: Any = None) -> Any:
        """The setting's value, or ``default`` when the model has no such setting."""
        return getattr(self, key) if key in type(self).model_fields else default

    def keys(self) -> list[str]:
        return list(type(self).model_fields)

    def __contains__(self, key: object) -> bool:
        return key in type(self).model_fields



class FeatureConfig(PluginConfig):
    """Base of a feature plugin's config model (the task YAML's ``features.<name>``)."""


ConfigT = TypeVar("ConfigT", bound=PluginConfig)


@dataclass(frozen=True)
class ConfigIssue:
    """One problem of a config: where in it (a path of keys and indices), what, and whether at the key."""

    loc: tuple[Any, ...]
    message: str
    at_key: bool = False  # an unknown setting points at its key, a bad value at the value


def _shown(value: Any) -> str:
    shown = json.dumps(value, default=str)
    return shown if len(shown) <= 60 else shown[:57] + "..."


def config_issues(model: type[PluginConfig], data: Any, owner: str) -> list[ConfigIssue]:
    """Every problem of ``data`` as a config of ``model``; ``owner`` names the plugin ("detector 'hmm'")."""
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        return [ConfigIssue((), f"expected a mapping of settings of {owner}, got {type(data).__name__}")]
    try:
        model.model_validate(dict(data))
    except ValidationError as err:
        return issues_of(err, model, owner)
    return []


def issues_of(err: ValidationError, model: type[PluginConfig], owner: str) -> list[ConfigIssue]:
    """Translate pydantic's errors into messages in the plugin's words."""
    known = ", ".join(model.model_fields)
    issues: dict[tuple[tuple[Any, ...], str], ConfigIssue] = {}
    for item in err.errors(include_url=False):
        loc = tuple(item["loc"])
        kind = item["type"]
        if kind == "extra_forbidden" and len(loc) == 1:
            issue = ConfigIssue(loc, f"unknown setting of {owner} (known: {known or 'none, it has no settings'})",
                                at_key=True)
        elif kind == "extra_forbidden":
            issue = ConfigIssue(loc, f"unknown key '{loc[-1]}' in a setting of {owner}", at_key=True)
        else:
            message = item["msg"]
            if kind.startswith("value_error"):
                message = message.removeprefix("Value error, ")
            elif "input" in item and kind != "missing":
                message = f"{message} (got {_shown(item['input'])})"
            # a union's member names ("int", "list[int]") are not the user's keys
            while len(loc) > 1 and not isinstance(loc[-1], int) and loc[0] in model.model_fields \
                    and _is_member_name(loc[-1]):
                loc = loc[:-1]
            issue = ConfigIssue(loc, message)
        issues.setdefault((issue.loc, issue.message), issue)
    return list(issues.values())


def _is_member_name(part: Any) -> bool:
    text = str(part)
    return any(c in text for c in "[]'\"()") or text in ("int", "float", "str", "bool", "none", "dict", "list")


def format_loc(loc: tuple[Any, ...]) -> str:
    text = ""
    for part in loc:
        text += f"[{part}]" if isinstance(part, int) else ("." if text else "") + str(part)
    return text


def validate_config(model: type[ConfigT], data: Mapping[str, Any] | PluginConfig | None, owner: str,
                    where: str) -> ConfigT:
    """``data`` as a validated ``model``; :class:`ConfigError` naming ``where`` and each setting otherwise.

    ``where`` is the config's place in the task ("detectors.hmm.config", "features.flow").
    """
    if isinstance(data, model):
        return data
    if isinstance(data, PluginConfig):
        data = data.model_dump()
    issues = config_issues(model, data, owner)
    if issues:
        problems = [Problem(message=i.message, field=".".join(p for p in (where, format_loc(i.loc)) if p))
                    for i in issues]
        raise ConfigError("", problems)
    return model.model_validate(dict(data or {}))


def config_rows(model: type[PluginConfig]) -> list[dict[str, Any]]:
    """One row per setting: name, type, default, description (for ``taskmon plugins --config``)."""
    schema = model.model_json_schema()
    properties = schema.get("properties", {})
    rows = []
    for name, info in model.model_fields.items():
        default: Any = info.get_default(call_default_factory=True)
        if default is PydanticUndefined:
            default = None
        rows.append({"setting": name, "type": _type_text(properties.get(name, {}), schema.get("$defs", {})),
                     "default": json.loads(json.dumps(default, default=str)),
                     "description": info.description or ""})
    return rows


def _type_text(prop: Mapping[str, Any], defs: Mapping[str, Any]) -> str:
    if "$ref" in prop:
        return _type_text(defs.get(prop["$ref"].rsplit("/", 1)[-1], {}), defs)
    if "enum" in prop:
        return " | ".join(json.dumps(v) for v in prop["enum"])
    if "const" in prop:
        return json.dumps(prop["const"])
    for union in ("anyOf", "oneOf"):
        if union in prop:
            return " | ".join(_type_text(p, defs) for p in prop[union])
    kind = prop.get("type")
    if kind == "array":
        if "prefixItems" in prop:
            return "[" + ", ".join(_type_text(p, defs) for p in prop["prefixItems"]) + "]"
        return f"list[{_type_text(prop.get('items', {}), defs)}]"
    if kind == "object":
        extra = prop.get("additionalProperties")
        return f"dict[str, {_type_text(extra, defs)}]" if isinstance(extra, Mapping) and extra else "dict"
    if kind == "null":
        return "null"
    return str(kind) if kind else "any"


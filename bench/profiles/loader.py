"""Finding, parsing (safe YAML), overriding and validating profiles."""

from __future__ import annotations

import copy
import os
import re
from pathlib import Path
from typing import Any, Sequence

import yaml

from bench.errors import ConfigError
from bench.profiles._fields import Ctx
from bench.profiles.schema import Profile, build_profile
from bench.resources import shipped_dir

OVERRIDE_SOURCE = "<override>"
#: The shipped profiles: the installed package's copy, or the checkout's ``profiles/``.
PACKAGE_PROFILES_DIR = shipped_dir("profiles")
_MAX_BYTES = 1 << 20


def profile_dirs() -> list[Path]:
    """Where profile names are looked up, in order: ``./profiles`` (a user's own win by name), then the
    shipped ones."""
    dirs = [Path.cwd() / "profiles", PACKAGE_PROFILES_DIR]
    out: list[Path] = []
    for d in dirs:
        try:
            r = d.resolve()
        except OSError:
            continue
        if r not in out:
            out.append(r)
    return out


def list_profiles() -> list[str]:
    """Names of the profiles found in :func:`profile_dirs` (sorted, unique)."""
    names: set[str] = set()
    for d in profile_dirs():
        try:
            names.update(p.stem for p in d.glob("*.yaml") if p.is_file())
        except OSError:
            pass
    return sorted(names)


class _StrictLoader(yaml.SafeLoader):
    """SafeLoader that refuses duplicate mapping keys."""


def _construct_mapping(loader: _StrictLoader, node: yaml.MappingNode, deep: bool = False) -> dict:
    loader.flatten_mapping(node)
    seen: dict[Any, Any] = {}
    for key_node, value_node in node.value:
        key = loader.construct_object(key_node, deep=deep)
        try:
            hash(key)
        except TypeError:
            raise yaml.constructor.ConstructorError(
                None, None, "unhashable mapping key", key_node.start_mark
            ) from None
        if key in seen:
            raise yaml.constructor.ConstructorError(
                None, None, f"duplicate key {key!r}", key_node.start_mark
            )
        seen[key] = loader.construct_object(value_node, deep=deep)
    return seen


_StrictLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)
# YAML 1.1 reads 1e6 (no dot) as a string; YAML 1.2, JSON and Python read it as a number: so do we.
# PyYAML keeps its implicit resolvers in a class-level dict shared by every loader, so copy it first.
_StrictLoader.yaml_implicit_resolvers = {k: list(v) for k, v in yaml.SafeLoader.yaml_implicit_resolvers.items()}
_StrictLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float", re.compile(r"^[-+]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."))


def parse_yaml(text: str, source: str, *, field: str | None = None) -> Any:
    """Safe-load YAML; any failure becomes a ConfigError (with line/column when YAML gives one)."""
    try:
        return yaml.load(text, Loader=_StrictLoader)  # noqa: S506 (SafeLoader subclass)
    except yaml.MarkedYAMLError as e:
        mark = e.problem_mark or e.context_mark
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        what = " ".join(str(x) for x in (e.context, e.problem) if x)
        raise ConfigError(f"invalid YAML{where}: {what}", source=source, field=field) from None
    except RecursionError:
        raise ConfigError("invalid YAML: nested too deeply", source=source, field=field) from None
    except Exception as e:  # yaml may raise ValueError etc. (e.g. an impossible timestamp)
        raise ConfigError(f"invalid YAML: {type(e).__name__}: {e}", source=source, field=field) from None


# ------------------------------------------------------------------------------------------------
# overrides
# ------------------------------------------------------------------------------------------------
_TOKEN_RE = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)((?:\[\d+\])*)")


def parse_override_path(text: str, override: str) -> list[str | int]:
    """``a.b[0].c`` -> ``['a', 'b', 0, 'c']``."""
    out: list[str | int] = []
    if not text:
        raise ConfigError(f"override {override!r}: empty path", source=OVERRIDE_SOURCE, field=None)
    for part in text.split("."):
        m = _TOKEN_RE.fullmatch(part)
        if not m:
            raise ConfigError(
                f"override {override!r}: malformed path component {part!r} "
                "(expected name or name[index], joined by '.')",
                source=OVERRIDE_SOURCE,
                field=text,
            )
        out.append(m.group(1))
        out.extend(int(i) for i in re.findall(r"\[(\d+)\]", m.group(2)))
    return out


def _path_text(tokens: Sequence[str | int]) -> str:
    s = ""
    for t in tokens:
        s = f"{s}[{t}]" if isinstance(t, int) else (f"{s}.{t}" if s else t)
    return s


def apply_override(data: dict, override: str) -> str:
    """Apply one ``path=value`` override in place; returns the dotted path."""
    if not isinstance(override, str) or "=" not in override:
        raise ConfigError(
            f"override {override!r}: expected 'path=value' (e.g. controller.eps_inv=900)",
            source=OVERRIDE_SOURCE,
        )
    path_text, value_text = override.split("=", 1)
    path_text = path_text.strip()
    tokens = parse_override_path(path_text, override)
    value = parse_yaml(value_text, OVERRIDE_SOURCE, field=path_text) if value_text.strip() else None
    node: Any = data
    for depth, tok in enumerate(tokens):
        last = depth == len(tokens) - 1
        here = _path_text(tokens[: depth + 1])
        if isinstance(tok, int):
            if not isinstance(node, list):
                raise ConfigError(
                    f"override {override!r}: {_path_text(tokens[:depth]) or 'top level'} is not a list",
                    source=OVERRIDE_SOURCE,
                    field=here,
                )
            if tok >= len(node):
                raise ConfigError(
                    f"override {override!r}: index {tok} out of range (list has {len(node)} item(s))",
                    source=OVERRIDE_SOURCE,
                    field=here,
                )
        else:
            if not isinstance(node, dict):
                raise ConfigError(
                    f"override {override!r}: {_path_text(tokens[:depth]) or 'top level'} is not a mapping",
                    source=OVERRIDE_SOURCE,
                    field=here,
                )
            if not last and (tok not in node or node[tok] is None):
                # a section the file leaves to its defaults: create it, validation names bad keys
                node[tok] = [] if isinstance(tokens[depth + 1], int) else {}
        if last:
            node[tok] = value
        else:
            node = node[tok]
    return path_text


def _attribute(err: ConfigError, applied: list[tuple[str, str]]) -> ConfigError:
    """Blame an override for a validation error in (or under) the field it set."""
    f = err.field or ""
    for path, text in reversed(applied):
        if f == path or f.startswith(path + ".") or f.startswith(path + "["):
            return ConfigError(f"override {text!r}: {err.reason}", source=OVERRIDE_SOURCE, field=err.field)
        # an unknown intermediate key created by the override
        if path.startswith(f + ".") or path.startswith(f + "["):
            if "unknown key" in err.reason:
                return ConfigError(f"override {text!r}: {err.reason}", source=OVERRIDE_SOURCE, field=err.field)
    if applied:
        note = ", ".join(repr(t) for _, t in applied)
        return ConfigError(f"{err.reason} (with overrides {note})", source=err.source, field=err.field)
    return err


# ------------------------------------------------------------------------------------------------
# public entry points
# ------------------------------------------------------------------------------------------------
def _default_name(source: str) -> str:
    stem = Path(source).stem if source and not source.startswith("<") else ""
    return stem or "profile"


def load_profile_text(text: str, source: str = "<string>", overrides: Sequence[str] = ()) -> Profile:
    """Parse, override and validate profile YAML ``text`` (``source`` names it in errors)."""
    if not isinstance(text, str):
        raise ConfigError(f"profile text must be a string, got {type(text).__name__}", source=source)
    data = parse_yaml(text, source)
    return _build(data, source, overrides)


def build_from_data(data: Any, source: str = "<data>", overrides: Sequence[str] = ()) -> Profile:
    """A profile from already parsed data (e.g. :func:`profile_to_dict` of another profile) with
    ``--set``-style overrides, validated exactly as :func:`load_profile` does; ``data`` is not changed."""
    return _build(data if overrides else copy.deepcopy(data), source, overrides)


def _build(data: Any, source: str, overrides: Sequence[str]) -> Profile:
    ctx = Ctx(source)
    if isinstance(overrides, str):
        overrides = (overrides,)
    applied: list[tuple[str, str]] = []
    if overrides:
        if not isinstance(data, dict):
            ctx.fail("", "top level must be a mapping of profile fields, cannot apply overrides")
        data = copy.deepcopy(data)
        for ov in overrides:
            applied.append((apply_override(data, ov), ov))
    try:
        return build_profile(data, ctx, _default_name(source))
    except ConfigError as e:
        raise _attribute(e, applied) from None
    except RecursionError:
        raise ConfigError("profile nested too deeply", source=source) from None


def resolve_profile_path(name_or_path: str) -> Path:
    """A path (anything with a separator or a .yaml/.yml suffix, or an existing file) or a name."""
    if not isinstance(name_or_path, (str, os.PathLike)):
        raise ConfigError(f"profile name must be a string, got {type(name_or_path).__name__}")
    s = os.fspath(name_or_path)
    p = Path(s)
    looks_like_path = os.sep in s or "/" in s or p.suffix in (".yaml", ".yml")
    if looks_like_path or (p.is_file() and not re.fullmatch(r"[A-Za-z0-9_.\-]+", s)):
        if not p.is_file():
            raise ConfigError("profile file not found", source=s)
        return p
    if re.fullmatch(r"[A-Za-z0-9_\-][A-Za-z0-9_.\-]*", s):
        for d in profile_dirs():
            cand = d / f"{s}.yaml"
            if cand.is_file():
                return cand
    if p.is_file():
        return p
    avail = ", ".join(list_profiles()) or "(none)"
    raise ConfigError(
        f"no profile named {s!r} (looked in {', '.join(str(d) for d in profile_dirs())}); available: {avail}",
        source=s,
    )


def load_profile(name_or_path: str, overrides: Sequence[str] = ()) -> Profile:
    """Load ``profiles/<name>.yaml`` (or a file path), apply ``--set``-style overrides, validate."""
    path = resolve_profile_path(name_or_path)
    source = str(path)
    try:
        raw = path.read_bytes()
    except OSError as e:
        raise ConfigError(f"cannot read profile: {e.strerror or e}", source=source) from None
    if len(raw) > _MAX_BYTES:
        raise ConfigError(f"profile file larger than {_MAX_BYTES} bytes", source=source)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ConfigError(f"not UTF-8 text ({e.reason} at byte {e.start})", source=source) from None
    data = parse_yaml(text, source)
    return _build(data, source, overrides)

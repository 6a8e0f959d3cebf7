"""The profile JSON Schema, generated from the hand-written validator itself.

Editors (``# yaml-language-server: $schema=...`` in a profile) complete and check profiles with it.
There is no second description of the fields to keep in step: :func:`profile_json_schema` runs the
validator (:func:`bench.profiles.schema.build_profile`) on a set of probe documents that together use
every field and variant, through a recording :class:`~bench.validation.Ctx`; every field reader of the
validator (``number``, ``integer``, ``choice``, ``obj`` ...) reports its field path, type, constant bounds,
allowed keys and whether the field is required or nullable, and the schema is assembled from those
records. Polymorphic mappings (signals, disturbances, faults: a ``type`` key chosen from a fixed list)
become ``oneOf`` variants in ``$defs``.

The validator stays the authority: what it checks across fields (a setpoint rate dividing the control
rate, ``t_end_s > t_start_s`` (a :class:`~bench.validation.FieldBound`), Q positive definite, a value
inside the driver's own table as float32, DBC message names ...) is checked there only, so the schema
accepts a little more than the validator; a bound that differs between probes is left out.
"""

from __future__ import annotations

import copy
import json
import re
from typing import Any

from bench.faults.examples import FAULT_EXAMPLES
from bench.profiles.model import BUDGET_METRICS, METRICS
from bench.profiles.schema import build_profile
from bench.profiles.sections import DISTURBANCE_TYPES
from bench.profiles.signals import SIGNAL_TYPES
from bench.validation import MISSING, Ctx, FieldBound, Obj

__all__ = ["SCHEMA_ID", "profile_json_schema", "schema_text"]

SCHEMA_ID = "https://sea-bench.invalid/profile.schema.json"
_BOUNDS = {"gt": "exclusiveMinimum", "ge": "minimum", "lt": "exclusiveMaximum", "le": "maximum"}
_PATH_TOKEN = re.compile(r"\[(\d+)\]|\.?([^.\[\]]+)")

Record = tuple[str, str, dict[str, Any]]  # (field path, what, details)


# ------------------------------------------------------------------------------------------------
# recording the validator's readers
# ------------------------------------------------------------------------------------------------
class _RecordingCtx(Ctx):
    """A :class:`Ctx` that validates as usual and records every field reader's call."""

    def __init__(self, source: str, records: list[Record]) -> None:
        super().__init__(source)
        self.records = records

    def shape(self, path: str, schema: dict[str, Any]) -> None:
        self.records.append((path, "shape", {"schema": schema}))

    def number(self, path: str, v: Any, **kw: Any) -> float:
        self.records.append((path, "number", kw))
        return super().number(path, v, **kw)

    def integer(self, path: str, v: Any, **kw: Any) -> int:
        self.records.append((path, "integer", kw))
        return super().integer(path, v, **kw)

    def boolean(self, path: str, v: Any) -> bool:
        self.records.append((path, "boolean", {}))
        return super().boolean(path, v)

    def string(self, path: str, v: Any, *, nonempty: bool = False) -> str:
        self.records.append((path, "string", {"nonempty": nonempty}))
        return super().string(path, v, nonempty=nonempty)

    def choice(self, path: str, v: Any, allowed: Any) -> str:
        allowed = tuple(allowed)
        self.records.append((path, "choice", {"allowed": allowed, "value": v}))
        return super().choice(path, v, allowed)

    def sequence(self, path: str, v: Any, *, min_len: int = 0, max_len: int | None = None) -> list:
        self.records.append((path, "sequence", {"min_len": min_len, "max_len": max_len}))
        return super().sequence(path, v, min_len=min_len, max_len=max_len)

    def obj(self, path: str, v: Any, allowed: Any) -> Obj:
        allowed = tuple(allowed)
        self.records.append((path, "obj", {"allowed": allowed}))
        return _RecordingObj(self, path, v, allowed)


class _RecordingObj(Obj):
    """An :class:`Obj` that records whether each field it reads is required or may be null."""

    def raw(self, key: str, default: Any = MISSING) -> Any:
        ctx: _RecordingCtx = self.ctx  # type: ignore[assignment]
        if default is MISSING:
            ctx.records.append((self.at(key), "required", {}))
        elif default is None:
            ctx.records.append((self.at(key), "nullable", {}))
        return super().raw(key, default)

    def _get(self, key: str, default: Any, nullable: bool) -> tuple[bool, Any]:
        if nullable:
            self.ctx.records.append((self.at(key), "nullable", {}))  # type: ignore[attr-defined]
        return super()._get(key, default, nullable)


def _record(doc: dict[str, Any], source: str) -> list[Record]:
    records: list[Record] = []
    build_profile(copy.deepcopy(doc), _RecordingCtx(source, records), "probe")
    return records


# ------------------------------------------------------------------------------------------------
# probe documents: together they use every field and every variant
# ------------------------------------------------------------------------------------------------
_SIGNALS: tuple[dict[str, Any], ...] = (
    {"type": "step", "amplitude_nm": 1.0, "t0_s": 0.01, "offset_nm": 0.0},
    {"type": "sine", "amplitude_nm": 1.0, "freq_hz": 5.0, "offset_nm": 0.0, "phase_rad": 0.0, "t0_s": 0.0},
    {"type": "chirp", "amplitude_nm": 1.0, "f0_hz": 1.0, "f1_hz": 20.0, "t0_s": 0.0, "t1_s": 1.0,
     "method": "logarithmic", "offset_nm": 0.0},
    {"type": "chirp", "amplitude_nm": 1.0, "f0_hz": 0.0, "f1_hz": 20.0, "t1_s": 1.0, "method": "linear"},
    {"type": "square", "amplitude_nm": 1.0, "freq_hz": 2.0, "offset_nm": 0.0, "duty": 0.5, "t0_s": 0.0},
    {"type": "ramp", "start_nm": 0.0, "end_nm": 1.0, "t0_s": 0.0, "t1_s": 0.5},
    {"type": "constant", "value_nm": 1.0},
    {"type": "sum", "terms": [{"type": "constant", "value_nm": 0.5},
                              {"type": "sequence", "segments": [{"duration_s": 0.5,
                                                                 "signal": {"type": "constant", "value_nm": 1.0}}]}]},
)
_DISTURBANCES: tuple[dict[str, Any], ...] = (
    {"type": "push", "t_s": 0.1, "peak_nm": 1.0, "duration_s": 0.1, "shape": "half_sine"},
    {"type": "push", "t_s": 0.1, "peak_nm": 1.0, "duration_s": 0.1, "shape": "trapezoid", "ramp_s": 0.02},
    {"type": "random_pushes", "seed": 1, "rate_hz": 1.0, "peak_nm": [-1.0, 1.0], "duration_s": [0.05, 0.1],
     "shape": "half_sine", "t_start_s": 0.0, "t_end_s": 1.0},
    {"type": "wobble", "amplitude_nm": 0.5, "freq_hz": 1.0, "t_start_s": 0.0, "t_end_s": 1.0, "phase_rad": 0.0},
    {"type": "grab", "t_start_s": 0.1, "t_end_s": 0.5, "stiffness_nm_per_rad": 10.0, "damping_nms": 0.1,
     "hand_amplitude_rad": 0.1, "hand_freq_hz": 1.0, "hand_offset_rad": 0.0},
)


def _base() -> dict[str, Any]:
    """A valid profile with every optional scalar section written out (the validator's own defaults)."""
    from bench.profiles.dump import profile_to_dict

    minimal = {"duration_s": 1.0, "controller": {"eps_inv": 900.0, "tau_max": 30.0},
               "setpoint": {"signal": {"type": "constant", "value_nm": 1.0}}}
    doc = profile_to_dict(build_profile(minimal, Ctx("<probe>"), "probe"))
    doc["controller"]["Q"] = [[1.0, 0.0], [0.0, 1.0]]
    doc["mutant_exemptions"] = [{"mutant": "eps_halved", "reason": "probe"}]
    return doc


def _probes() -> list[dict[str, Any]]:
    base = _base()
    weighted = _base()
    weighted["rig"]["kind"] = "weighted_link"
    from bench.profiles.dump import profile_to_dict

    weighted = profile_to_dict(build_profile(weighted, Ctx("<probe>"), "probe"))
    weighted["disturbances"] = list(_DISTURBANCES)
    out = [base, weighted]
    for sig in _SIGNALS:
        d = copy.deepcopy(base)
        d["setpoint"]["signal"] = sig
        out.append(d)
    for limits in ({m: "<= 1" for m in METRICS}, {m: {"min": 0.0, "max": 1.0} for m in METRICS},
                   {m: ["<= 1", ">= 0"] for m in METRICS}):
        d = copy.deepcopy(base)
        d["limits"] = limits
        d["realtime"] = {m: v for m, v in limits.items() if m in BUDGET_METRICS}
        d["realtime"].update({m: limits[METRICS[0]] for m in BUDGET_METRICS if m not in limits})
        out.append(d)
    d = copy.deepcopy(base)
    d["faults"] = [dict(f) for f in FAULT_EXAMPLES]
    out.append(d)
    return out


# ------------------------------------------------------------------------------------------------
# assembling the schema
# ------------------------------------------------------------------------------------------------
class _Node:
    """What the records say about one place in the document (after list indices and variants)."""

    def __init__(self) -> None:
        self.kinds: dict[str, dict[str, Any]] = {}
        self.shapes: list[dict[str, Any]] = []
        self.props: dict[str, _Node] = {}
        self.items: _Node | None = None
        self.variants: dict[tuple[str, ...], dict[str, _Node]] = {}
        #: the mappings read here (probe, concrete path), and those of them in which the field was required
        self.instances: set[str] = set()
        self.required_in: set[str] = set()
        self.nullable = False

    def add(self, what: str, info: dict[str, Any]) -> None:
        if what == "nullable":
            self.nullable = True
        elif what == "shape":
            if info["schema"] not in self.shapes:
                self.shapes.append(info["schema"])
        else:
            info = {k: v for k, v in info.items() if k != "value"}
            old = self.kinds.get(what)
            if old is not None and "allowed" in info:  # keys or choices: all that any probe allows
                info = {**info, "allowed": tuple(dict.fromkeys((*old["allowed"], *info["allowed"])))}
                old = {**old, "allowed": info["allowed"]}
            # a bound that differs between probes depends on something else: left out
            self.kinds[what] = info if old is None else {k: v for k, v in old.items() if info.get(k) == v}

    def merge(self, other: _Node) -> None:
        for what, info in other.kinds.items():
            self.add(what, info)
        for s in other.shapes:
            self.add("shape", {"schema": s})
        self.instances |= other.instances
        self.required_in |= other.required_in
        self.nullable |= other.nullable
        for k, n in other.props.items():
            self.props.setdefault(k, _Node()).merge(n)
        if other.items is not None:
            self.items = self.items or _Node()
            self.items.merge(other.items)
        for t, vs in other.variants.items():
            mine = self.variants.setdefault(t, {})
            for v, n in vs.items():
                mine.setdefault(v, _Node()).merge(n)


def _tokens(path: str) -> list[str | int]:
    return [int(m.group(1)) if m.group(1) is not None else m.group(2) for m in _PATH_TOKEN.finditer(path)]


def _variants_by_path(records: list[Record]) -> dict[str, tuple[tuple[str, ...], str]]:
    """Concrete path of each polymorphic mapping -> (its type list, the chosen type)."""
    out = {}
    for path, what, info in records:
        if what == "choice" and (path == "type" or path.endswith(".type")):
            out[path[:-len(".type")] if path.endswith(".type") else ""] = (info["allowed"], info["value"])
    return out


def _tree(records: list[Record], probe: str) -> _Node:
    """The records of one probe as a tree; a field is required where every mapping holding it required it."""
    root = _Node()
    variants = _variants_by_path(records)
    for path, what, info in records:
        node, concrete = root, ""
        for tok in _tokens(path):
            if isinstance(tok, int):
                concrete = f"{concrete}[{tok}]"
                node.items = node.items or _Node()
                node = node.items
            else:
                concrete = f"{concrete}.{tok}" if concrete else tok
                node = node.props.setdefault(tok, _Node())
            var = variants.get(concrete)
            if var is not None:  # a polymorphic mapping: its fields belong to the chosen variant
                node = node.variants.setdefault(var[0], {}).setdefault(var[1], _Node())
        if what == "obj":
            node.instances.add(f"{probe}:{path}")
            node.add(what, info)
        elif what == "required":
            node.required_in.add(f"{probe}:{path.rsplit('.', 1)[0] if '.' in path else ''}")
        else:
            node.add(what, info)
    return root


def _leaf(what: str, info: dict[str, Any]) -> dict[str, Any]:
    if what in ("number", "integer"):
        out: dict[str, Any] = {"type": what}
        for kw, key in _BOUNDS.items():
            b = info.get(kw)
            if b is None or isinstance(b, FieldBound) or (kw == "le" and info.get("allow_inf")):
                continue
            out[key] = int(b) if what == "integer" else float(b)
        return out
    if what == "boolean":
        return {"type": "boolean"}
    if what == "string":
        return {"type": "string", **({"pattern": r"\S"} if info.get("nonempty") else {})}
    if what == "choice":
        return {"enum": list(info["allowed"])}
    raise AssertionError(what)


class _Builder:
    def __init__(self, defs_named: dict[tuple[str, ...], str]) -> None:
        self.defs_named = defs_named
        self.pool: dict[tuple[str, ...], dict[str, _Node]] = {}
        self.defs: dict[str, Any] = {}

    def collect(self, node: _Node) -> None:
        """Pool every occurrence of each named polymorphic mapping (signals nest in signals)."""
        for t, vs in node.variants.items():
            if t in self.defs_named:
                pool = self.pool.setdefault(t, {})
                for v, n in vs.items():
                    pool.setdefault(v, _Node()).merge(n)
        for child in [*node.props.values(), *([node.items] if node.items else []),
                      *(n for vs in node.variants.values() for n in vs.values())]:
            self.collect(child)

    def build_defs(self) -> None:
        for t, vs in self.pool.items():
            self.defs[self.defs_named[t]] = {"oneOf": [self._variant(v, vs[v]) for v in t if v in vs]}

    def _variant(self, value: str, node: _Node) -> dict[str, Any]:
        s = self.emit(node, in_variant=True)
        s["properties"]["type"] = {"const": value}
        s["required"] = sorted(set(s.get("required", [])) | {"type"})
        return s

    def emit(self, node: _Node, in_variant: bool = False) -> dict[str, Any]:
        alts: list[dict[str, Any]] = []
        for t, vs in node.variants.items():
            if t in self.defs_named:
                alts.append({"$ref": f"#/$defs/{self.defs_named[t]}"})
            else:
                alts.append({"oneOf": [self._variant(v, vs[v]) for v in t if v in vs]})
        for what, info in node.kinds.items():
            if what == "obj":
                props = {k: self.emit(node.props[k]) if k in node.props else {} for k in info["allowed"]}
                req = [k for k in info["allowed"]
                       if k in node.props and node.instances and node.instances <= node.props[k].required_in]
                alts.append({"type": "object", "properties": props, "additionalProperties": False,
                             **({"required": req} if req else {})})
            elif what == "sequence":
                arr: dict[str, Any] = {"type": "array", "items": self.emit(node.items) if node.items else {}}
                if info.get("min_len"):
                    arr["minItems"] = info["min_len"]
                if info.get("max_len") is not None:
                    arr["maxItems"] = info["max_len"]
                alts.append(arr)
            else:
                alts.append(_leaf(what, info))
        alts.extend(node.shapes)
        if node.nullable and not in_variant:
            alts.append({"type": "null"})
        if in_variant:
            return next(a for a in alts if a.get("type") == "object")
        return alts[0] if len(alts) == 1 else ({"anyOf": alts} if alts else {})


def profile_json_schema() -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of a profile file, from the validator's own readers."""
    from bench.faults.spec import FAULT_TYPES

    root = _Node()
    for i, doc in enumerate(_probes()):  # one tree per probe: a path's variant is the probe's own
        root.merge(_tree(_record(doc, f"<probe {i}>"), str(i)))

    builder = _Builder({tuple(SIGNAL_TYPES): "signal", tuple(DISTURBANCE_TYPES): "disturbance",
                        tuple(FAULT_TYPES): "fault"})
    builder.collect(root)
    builder.build_defs()
    body = builder.emit(root)
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "$id": SCHEMA_ID,
            "title": "SEA bench profile",
            "description": "Generated by `bench schema` from the profile validator (bench/profiles); the validator "
                           "also checks what spans fields (rates, time windows, Q, driver ranges, DBC names).",
            **body, "$defs": builder.defs}


def schema_text() -> str:
    """:func:`profile_json_schema` as the text shipped in ``profiles/profile.schema.json``."""
    return json.dumps(profile_json_schema(), indent=2, sort_keys=False) + "\n"

"""Fuzz: any YAML-able data or any text either loads or raises ConfigError, nothing else."""

from __future__ import annotations

import copy
import math

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bench.errors import ConfigError
from bench.profiles.loader import resolve_profile_path
from bench.profiles import Profile, load_profile, load_profile_text, profile_to_dict

_scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=12),
)
_KEYS = [
    "name", "duration_s", "rig", "controller", "setpoint", "signal", "type", "eps_inv", "tau_max",
    "rate_hz", "disturbances", "limits", "kind", "amplitude_nm", "terms", "segments", "Q", "model",
]
_keys = st.one_of(st.sampled_from(_KEYS), st.text(max_size=8), st.integers(-3, 3))
_data = st.recursive(
    _scalars,
    lambda kids: st.one_of(st.lists(kids, max_size=4), st.dictionaries(_keys, kids, max_size=5)),
    max_leaves=30,
)

BASE = profile_to_dict(load_profile("hold_push"))


def _ok_or_config_error(fn, sources=("<fuzz>", "<override>")):
    """Refused: a ConfigError that starts with the source and names its field (one line: see
    test_yaml_reader_error_is_one_line, the known exception). Accepted: a profile a run can use
    (positive, finite times and rates) that survives its own round trip."""
    try:
        prof = fn()
    except ConfigError as e:
        msg = str(e).split("\n")[0]
        assert msg.startswith(tuple(f"{src}: " for src in sources)), msg
        if not msg.startswith(("<fuzz>: ", "<override>: ")):
            assert "(with overrides " in msg, msg  # the file's field, broken by an override: named
        if e.field is not None:
            assert f": {e.field}: " in str(e), (e.field, str(e))
        return
    assert isinstance(prof, Profile)
    for v in (prof.duration_s, prof.controller.rate_hz, prof.controller.dt_s, prof.setpoint.rate_hz,
              prof.controller.eps_inv):
        assert math.isfinite(v) and v > 0, prof
    assert prof.controller.tau_max > 0 and prof.n_ticks >= 1
    assert load_profile_text(yaml.safe_dump(profile_to_dict(prof)), "<round trip>") == prof


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_data)
def test_arbitrary_data(data):
    try:
        text = yaml.safe_dump(data)
    except yaml.YAMLError:
        return
    _ok_or_config_error(lambda: load_profile_text(text, "<fuzz>"))


@settings(max_examples=300, deadline=None)
@given(st.text(max_size=200))
def test_arbitrary_text(text):
    _ok_or_config_error(lambda: load_profile_text(text, "<fuzz>"))


def _paths(d, prefix=""):
    if isinstance(d, dict):
        for k, v in d.items():
            p = f"{prefix}.{k}" if prefix else k
            yield p
            yield from _paths(v, p)
    elif isinstance(d, list):
        for i, v in enumerate(d):
            p = f"{prefix}[{i}]"
            yield p
            yield from _paths(v, p)


PATHS = sorted(set(_paths(BASE)))


def _set(d, path, value):
    import re

    toks = []
    for part in path.split("."):
        m = re.fullmatch(r"(\w+)((?:\[\d+\])*)", part)
        toks.append(m.group(1))
        toks.extend(int(i) for i in re.findall(r"\d+", m.group(2)))
    node = d
    for t in toks[:-1]:
        node = node[t]
    node[toks[-1]] = value


@settings(max_examples=400, deadline=None)
@given(st.sampled_from(PATHS), _data)
def test_mutated_valid_profile(path, value):
    """Replace one field of a valid profile by arbitrary data (deep, realistic corruption)."""
    d = copy.deepcopy(BASE)
    _set(d, path, value)
    try:
        text = yaml.safe_dump(d)
    except yaml.YAMLError:
        return
    _ok_or_config_error(lambda: load_profile_text(text, "<fuzz>"))


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(PATHS + ["x.y", "disturbances[7]", "rig[0]"]), st.text(max_size=30))
def test_arbitrary_override(path, value):
    # an override can make a field of the file itself invalid (rig= empties the rig, so the file's
    # disturbances no longer fit): then the file is the source and the message names the override
    hold_push = str(resolve_profile_path("hold_push"))
    _ok_or_config_error(lambda: load_profile("hold_push", [f"{path}={value}"]), ("<override>", hold_push))


@settings(max_examples=200, deadline=None)
@given(st.text(max_size=40))
def test_arbitrary_override_text(ov):
    _ok_or_config_error(lambda: load_profile("step", [ov]))


@pytest.mark.xfail(strict=True, reason="known bug: PyYAML's ReaderError text has a second line "
                   "('  in \"<unicode string>\", position 0') that bench/profiles passes on: the CLI prints "
                   "a two-line error")
@pytest.mark.parametrize("text", ["\x1b", "duration_s: \x07"])
def test_yaml_reader_error_is_one_line(text):
    with pytest.raises(ConfigError) as err:
        load_profile_text(text, "<fuzz>")
    assert "\n" not in str(err.value), str(err.value)

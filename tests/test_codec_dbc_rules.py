"""The codec compiles any DBC that keeps the protocol's rules, and refuses one that breaks them.

Each DBC here is built in the test (a codec compiled at import time is never the one a mutant changes:
docs/mutation.md) from a small text: signals with an offset, a negative scale, no range, floats at
aligned and unaligned starts; then one broken rule per case, refused with a ProtocolError naming the
message (or node) and the rule, as the module doc promises ("every failure ... naming message, id,
signal and reason").
"""

from __future__ import annotations

import math
import struct

import pytest

from bench.errors import ProtocolError
from bench.protocol import Codec

_HDR = 'VERSION ""\n\nNS_ :\n\tCM_\n\tBA_DEF_\n\tBA_\n\tVAL_\n\tSIG_VALTYPE_\n\nBS_:\n\nBU_: A B\n\n'
_DEFS = ('BA_DEF_  "ProtocolVersion" INT 0 255;\nBA_DEF_ BU_  "NodeId" INT 0 15;\n'
         'BA_DEF_ BO_  "E2EDataId" INT 0 255;\nBA_DEF_ BO_  "E2ESession" INT 0 1;\n'
         'BA_DEF_ BO_  "E2EFreshnessBits" INT 0 16;\n'
         'BA_DEF_DEF_  "ProtocolVersion" 0;\nBA_DEF_DEF_  "NodeId" 0;\nBA_DEF_DEF_  "E2EDataId" 0;\n'
         'BA_DEF_DEF_  "E2ESession" 0;\nBA_DEF_DEF_  "E2EFreshnessBits" 4;\n')

#: an unprotected message exercising every conversion the compiler generates
_PLAIN = ('BO_ 17 Mix: 8 A\n'
          ' SG_ Off : 0|8@1+ (0.5,-20) [-20|107.5] "degC" B\n'   # offset
          ' SG_ Free : 8|8@1+ (1,0) [0|0] "" B\n'                 # no range in the DBC
          ' SG_ Neg : 16|8@1- (-0.25,0) [-31.75|32] "" B\n'       # negative scale
          ' SG_ Part : 24|4@1- (1,0) [-3|5] "" B\n'               # a range narrower than the raw field
          ' SG_ F : 28|32@1- (1,0) [0|0] "" B\n\n')                # float32 at an unaligned start
_PROT = ('BO_ 33 Prot: 8 A\n'
         ' SG_ CRC : 0|8@1+ (1,0) [0|255] "" B\n'
         ' SG_ AliveCounter : 8|4@1+ (1,0) [0|15] "" B\n'
         ' SG_ Cmd : 12|4@1+ (1,0) [0|2] "" B\n'
         ' SG_ G : 32|32@1- (1,0) [0|0] "" B\n\n')               # float32 at a byte-aligned start
_ATTRS = ('BA_ "ProtocolVersion" 3;\nBA_ "NodeId" BU_ A 1;\nBA_ "NodeId" BU_ B 2;\n'
          'BA_ "E2EDataId" BO_ 33 7;\n')
_VALS = 'VAL_ 33 Cmd 0 "OFF" 1 "ON" 2 "AUTO" ;\nSIG_VALTYPE_ 17 F : 1;\nSIG_VALTYPE_ 33 G : 1;\n'


def dbc(messages: str = _PLAIN + _PROT, attrs: str = _ATTRS, vals: str = _VALS, defs: str = _DEFS,
        comments: str = "") -> str:
    return _HDR + messages + comments + defs + attrs + vals


def f32(v: float) -> float:
    return struct.unpack("<f", struct.pack("<f", v))[0]


# ------------------------------------------------------------------ a DBC that keeps the rules
def test_a_small_dbc_compiles_with_its_own_attributes():
    c = Codec.from_string(dbc(), source="small.dbc")
    assert c.protocol_version == 3 and c.node_ids == {"A": 1, "B": 2}
    assert list(c.messages) == ["Mix", "Prot"]
    mix, prot = c.messages["Mix"], c.messages["Prot"]
    assert (mix.frame_id, mix.message_class, mix.length, mix.senders) == (17, 1, 8, ("A",))
    assert not mix.protected and prot.e2e_data_id == 7 and not prot.e2e_session and not prot.e2e_extended
    assert [s.name for s in mix.signals] == ["Off", "Free", "Neg", "Part", "F"]  # by start bit
    assert c.path.name == "small.dbc"


def test_raw_ranges_follow_offset_negative_scale_missing_and_narrow_ranges():
    s = Codec.from_string(dbc()).messages["Mix"].by_name
    assert (s["Off"].raw_min, s["Off"].raw_max) == (0, 255)
    assert (s["Free"].raw_min, s["Free"].raw_max) == (0, 255) and s["Free"].minimum is None
    assert (s["Neg"].raw_min, s["Neg"].raw_max) == (-128, 127)  # -0.25 scale: the bounds swap
    assert (s["Part"].raw_min, s["Part"].raw_max) == (-3, 5)
    assert (s["F"].raw_min, s["F"].raw_max) == (-(2**31), 2**31 - 1)


@pytest.mark.parametrize("values", [
    {"Off": -20.0, "Free": 0, "Neg": 32.0, "Part": -3, "F": -1.5},
    {"Off": 107.5, "Free": 255, "Neg": -31.75, "Part": 5, "F": 3.0e38},
    {"Off": 21.5, "Free": 17, "Neg": 0.25, "Part": 0, "F": f32(math.pi)},
])
def test_encode_and_decode_agree_with_cantools_on_every_conversion(values):
    c = Codec.from_string(dbc())
    fid, data = c.encode("Mix", values)
    assert fid == 17 and data == c.reference_encode("Mix", values)
    got = c.decode(fid, data).signals
    assert got == c.reference_decode("Mix", data)
    assert got == pytest.approx(values)


def test_values_outside_the_dbc_range_are_refused_inside_the_raw_field():
    c = Codec.from_string(dbc())
    base = {"Off": 0.0, "Free": 0, "Neg": 0.0, "Part": 0, "F": 0.0}
    for name, bad in (("Off", -20.5), ("Off", 108.0), ("Part", 6), ("Part", -4), ("Neg", 32.25), ("Free", 256)):
        with pytest.raises(ProtocolError, match=f"Mix .*signal {name}"):
            c.encode("Mix", {**base, name: bad})
    with pytest.raises(ProtocolError, match=r"signal Free: value -1 is outside the 8-bit raw range \[0, 255\]"):
        c.encode("Mix", {**base, "Free": -1})  # no DBC range: the raw field's
    with pytest.raises(ProtocolError, match="Mix .*signal F.*float32"):
        c.encode("Mix", {**base, "F": 3.5e38})
    # a raw value the field can hold but the DBC range excludes (Part raw 7): refused on decode
    raw = (7 & 0xF) << 24
    with pytest.raises(ProtocolError, match=r"Mix \(0x011\): signal Part raw value 7 is outside the DBC range \[-3, 5\]"):
        c.decode(17, raw.to_bytes(8, "little"))
    raw = (-4 & 0xF) << 24
    with pytest.raises(ProtocolError, match="signal Part raw value -4"):
        c.decode(17, raw.to_bytes(8, "little"))


def test_protected_message_takes_its_counter_and_an_aligned_float():
    c = Codec.from_string(dbc())
    fid, data = c.encode("Prot", {"Cmd": "AUTO", "G": -2.5}, counter=5)
    assert fid == 33 and data[1] & 0x0F == 5 and c.check_e2e("Prot", data)
    assert c.decode(fid, data).signals == {"CRC": data[0], "AliveCounter": 5, "Cmd": 2, "G": -2.5}
    assert data[1:] == c.reference_encode("Prot", {"CRC": 0, "AliveCounter": 5, "Cmd": 2, "G": -2.5})[1:]


# ------------------------------------------------------------------ a DBC that breaks a rule
def _refused(text: str, match: str) -> None:
    with pytest.raises(ProtocolError, match=match):
        Codec.from_string(text, source="broken.dbc")


def test_unloadable_text_is_refused_naming_its_source():
    _refused("this is not a DBC", r"protocol DBC broken\.dbc cannot be loaded")


def test_a_dbc_without_protocol_version_is_refused():
    _refused(dbc(attrs=_ATTRS.replace('BA_ "ProtocolVersion" 3;\n', ""), defs=_DEFS.replace(
        'BA_DEF_  "ProtocolVersion" INT 0 255;\n', "").replace('BA_DEF_DEF_  "ProtocolVersion" 0;\n', "")),
        r"broken\.dbc: DBC has no ProtocolVersion attribute")


def test_a_node_without_node_id_is_refused_naming_it():
    _refused(dbc(attrs=_ATTRS.replace('BA_ "NodeId" BU_ B 2;\n', ""),
                 defs=_DEFS.replace('BA_DEF_DEF_  "NodeId" 0;\n', "")),
             r"broken\.dbc: node B has no NodeId attribute")


def test_two_messages_of_one_message_class_are_refused():
    other = 'BO_ 1 Dup: 8 A\n SG_ X : 0|8@1+ (1,0) [0|255] "" B\n\n'  # class 0 ... and node 1
    clash = 'BO_ 273 Dup: 8 A\n SG_ X : 0|8@1+ (1,0) [0|255] "" B\n\nBO_ 529 Dup2: 8 A\n SG_ Y : 0|8@1+ (1,0) [0|255] "" B\n\n'
    Codec.from_string(dbc(messages=_PLAIN + _PROT + other))  # positive control: another class is fine
    _refused(dbc(messages=_PLAIN + _PROT + clash.replace("529", "273").replace("Dup2", "Dup3")),
             r"broken\.dbc: Dup3 and Dup share message class 0x11")


@pytest.mark.parametrize(("bo", "match"), [
    ("BO_ 2147485713 Ext: 8 A", r"Ext \(0x811\): not a standard 11-bit ID"),
    ("BO_ 2147483697 Ext: 8 A", r"Ext \(0x031\): not a standard 11-bit ID"),  # extended, even if small
    ("BO_ 49 Short: 4 A", r"Short \(0x031\): length 4, every frame must be 8 bytes"),
    ("BO_ 50 Node2: 8 A", r"Node2 \(0x032\): DBC IDs must be given for node id 1"),
    ("BO_ 2047 Top: 8 A", r"Top \(0x7ff\): DBC IDs must be given for node id 1"),  # 11-bit: the node is wrong
])
def test_ids_and_lengths_outside_the_protocol_are_refused(bo, match):
    _refused(dbc(messages=_PLAIN + _PROT + bo + '\n SG_ X : 0|8@1+ (1,0) [0|255] "" B\n\n'), match)


def test_freshness_bits_other_than_4_or_12_are_refused():
    for bits, ok in ((4, True), (12, True), (8, False), (16, False)):
        text = dbc(attrs=_ATTRS + f'BA_ "E2EFreshnessBits" BO_ 33 {bits};\n')
        if ok:
            assert Codec.from_string(text).messages["Prot"].e2e_extended == (bits == 12)
        else:
            _refused(text, rf"Prot \(0x021\): E2EFreshnessBits must be 4 or 12, got {bits}")


@pytest.mark.parametrize("attr", ['BA_ "E2ESession" BO_ 17 1;\n', 'BA_ "E2EFreshnessBits" BO_ 17 12;\n'])
def test_session_or_freshness_without_a_data_id_is_refused(attr):
    _refused(dbc(attrs=_ATTRS + attr), r"Mix \(0x011\): E2ESession / E2EFreshnessBits need an E2EDataId")


def test_session_bound_message_is_read_from_the_attribute():
    c = Codec.from_string(dbc(attrs=_ATTRS + 'BA_ "E2ESession" BO_ 33 1;\n'))
    assert c.messages["Prot"].e2e_session
    _, a = c.encode("Prot", {"Cmd": 0, "G": 0.0}, counter=0, session=0x101)
    assert c.check_e2e("Prot", a, 1, 0x101) and not c.check_e2e("Prot", a, 1, 0x102)


_CRC, _CTR = 'CRC : 0|8@1+ (1,0) [0|255]', 'AliveCounter : 8|4@1+ (1,0) [0|15]'


@pytest.mark.parametrize(("crc", "ctr"), [
    ('CRC : 0|8@1- (1,0) [-128|127]', _CTR),
    ('CRC : 1|7@1+ (1,0) [0|127]', _CTR),
    ('CRC : 0|4@1+ (1,0) [0|15]', _CTR),
    ('Crc : 0|8@1+ (1,0) [0|255]', _CTR),
    (_CRC, 'AliveCounter : 8|4@1- (1,0) [-8|7]'),
    (_CRC, 'AliveCounter : 9|3@1+ (1,0) [0|7]'),
    (_CRC, 'AliveCounter : 8|3@1+ (1,0) [0|7]'),
    (_CRC, 'Alive : 8|4@1+ (1,0) [0|15]'),
])
def test_protected_messages_need_the_profile_2_crc_and_counter_layout(crc, ctr):
    Codec.from_string(dbc(messages=_PLAIN + _PROT))  # positive control: the profile 2 layout
    text = dbc(messages=_PLAIN + _PROT.replace(_CRC, crc).replace(_CTR, ctr))
    _refused(text, r"Prot \(0x021\): E2E protected messages need CRC at 0\|8 and AliveCounter at 8\|4")


@pytest.mark.parametrize(("sig", "vals", "match"), [
    (' SG_ X : 7|8@0+ (1,0) [0|255] "" B', "", "Bad: signal X is big endian; the protocol is Intel only"),
    (' SG_ X : 0|64@1- (1,0) [0|0] "" B', "SIG_VALTYPE_ 65 X : 2;\n", "Bad: float signal X must be 32 bits, is 64"),
    (' SG_ X : 0|32@1- (2,0) [0|0] "" B', "SIG_VALTYPE_ 65 X : 1;\n", "Bad: float signal X must have scale 1 and offset 0"),
    (' SG_ X : 0|32@1- (1,1) [0|0] "" B', "SIG_VALTYPE_ 65 X : 1;\n", "Bad: float signal X must have scale 1 and offset 0"),
    (' SG_ X M : 0|8@1+ (1,0) [0|255] "" B', "", "Bad: multiplexed signal X is not supported"),
    (' SG_ X : 0|8@1+ (1,0) [0|256] "" B', "",
     r"Bad: DBC range \[0, 256\] of signal X does not fit its 8-bit unsigned raw range \[0, 255\]"),
    (' SG_ X : 0|8@1- (1,0) [-129|0] "" B', "",
     r"Bad: DBC range \[-129, 0\] of signal X does not fit its 8-bit signed raw range \[-128, 127\]"),
    (' SG_ X : 0|8@1+ (1,0) [5|4] "" B', "", r"Bad: DBC range \[5, 4\] of signal X does not fit"),
])
def test_signal_layouts_outside_the_protocol_are_refused(sig, vals, match):
    _refused(dbc(messages=_PLAIN + _PROT + "BO_ 65 Bad: 8 A\n" + sig + "\n\n", vals=_VALS + vals), match)


def test_range_at_the_edges_of_the_raw_field_is_accepted():
    c = Codec.from_string(dbc(messages=_PLAIN + _PROT + 'BO_ 65 Edge: 8 A\n SG_ X : 0|8@1- (1,0) [-128|127] "" B\n'
                                                        ' SG_ Y : 8|8@1+ (1,0) [0|255] "" B\n\n'))
    x, y = c.messages["Edge"].by_name["X"], c.messages["Edge"].by_name["Y"]
    assert (x.raw_min, x.raw_max, y.raw_min, y.raw_max) == (-128, 127, 0, 255)


# ------------------------------------------------------------------ JSON schema of the decoded topics
def test_json_schema_types_units_and_comments_come_from_the_dbc():
    comments = ('CM_ BO_ 17 "A mixed message.";\nCM_ SG_ 17 Off "Temperature.";\n'
                'CM_ SG_ 17 Free "Raw byte.";\n')
    c = Codec.from_string(dbc(comments=comments))
    s = c.json_schema("Mix")
    assert s["title"] == "Mix" and s["description"] == "A mixed message." and s["type"] == "object"
    p = s["properties"]
    assert list(p) == ["node_id", "Off", "Free", "Neg", "Part", "F"]
    assert p["node_id"] == {"type": "integer", "description": "low 4 bits of the CAN ID"}
    assert p["Off"] == {"type": "number", "description": "Temperature. [degC]"}
    assert p["Free"] == {"type": "integer", "description": "Raw byte."}
    assert p["Neg"] == {"type": "number", "description": ""}
    assert p["Part"]["type"] == "integer" and p["F"]["type"] == "number"
    assert c.json_schema("Prot")["description"] == "Prot"  # no comment: the name


def test_json_schema_of_the_shipped_setpoint():
    from bench.protocol import Codec as C

    c = C.from_string(C.load().dbc_text)
    p = c.json_schema("TorqueSetpoint")["properties"]
    assert p["TauD"] == {"type": "number", "description": "Desired spring torque tau_d. [N m]"}
    assert p["AliveCounter"]["type"] == "integer" and p["TauDDdot"]["type"] == "integer"
    with pytest.raises(ProtocolError, match="unknown message 'Nope'"):
        c.json_schema("Nope")


# ------------------------------------------------------------------ where the DBC is found
def test_dbc_lookup_order_env_then_shipped_then_cwd_and_its_parents(tmp_path, monkeypatch):
    import bench.protocol.codec as codec_mod

    shipped = tmp_path / "pkg" / "dbc"
    tree = tmp_path / "a" / "b" / "c"
    tree.mkdir(parents=True)
    monkeypatch.setattr(codec_mod, "shipped_dir", lambda name: tmp_path / "pkg" / name)
    monkeypatch.delenv("SEA_BENCH_DBC", raising=False)
    monkeypatch.chdir(tree)
    with pytest.raises(ProtocolError) as err:
        codec_mod.default_dbc_path()
    msg = str(err.value)
    assert msg.startswith("protocol DBC sea_bench.dbc not found: set $SEA_BENCH_DBC or pass a path; looked in ")
    assert msg.endswith(", ...")
    cwd = tree.resolve()
    looked = ", ".join(str(p) for p in (shipped, cwd / "dbc", cwd.parent / "dbc", cwd.parent.parent / "dbc"))
    assert f"looked in {looked}, ..." in msg
    for where in (tmp_path / "a" / "dbc", tree / "dbc"):  # a parent, then the cwd itself (nearer wins)
        where.mkdir()
        (where / "sea_bench.dbc").write_text("x")
        assert codec_mod.default_dbc_path() == where.resolve() / "sea_bench.dbc"
    shipped.mkdir(parents=True)
    (shipped / "sea_bench.dbc").write_text("x")
    assert codec_mod.default_dbc_path() == shipped / "sea_bench.dbc"
    (shipped / "sea_bench.dbc").unlink()
    (shipped / "sea_bench.dbc").mkdir()  # not a file: skipped
    assert codec_mod.default_dbc_path() == tree.resolve() / "dbc" / "sea_bench.dbc"
    monkeypatch.setenv("SEA_BENCH_DBC", str(tmp_path / "elsewhere.dbc"))
    assert codec_mod.default_dbc_path() == tmp_path / "elsewhere.dbc"  # taken as given, even if absent
    monkeypatch.setenv("SEA_BENCH_DBC", "")
    assert codec_mod.default_dbc_path() == tree.resolve() / "dbc" / "sea_bench.dbc"  # empty: unset


# ------------------------------------------------------------------ IDs at the ends of the 11-bit range
_ENDS = ('BO_ 1 Zero: 8 A\n SG_ X : 0|8@1+ (1,0) [0|255] "" B\n\n'
         'BO_ 2033 Top: 8 A\n SG_ Y : 0|8@1+ (1,0) [0|255] "" B\n\n')


def test_message_classes_0_and_0x7f_decode_for_every_node():
    c = Codec.from_string(dbc(messages=_PLAIN + _PROT + _ENDS))
    assert c.identify(0x000) == ("Zero", 0) and c.identify(0x7FF) == ("Top", 15)
    assert c.decode(0x000, bytes((42,)) + bytes(7)) == ("Zero", 0, {"X": 42})
    assert c.decode(0x7FF, bytes((43,)) + bytes(7)) == ("Top", 15, {"Y": 43})
    for fid in (-1, 0x800):
        with pytest.raises(ProtocolError, match="not a standard 11-bit arbitration id"):
            c.decode(fid, bytes(8))


def test_field_reader_takes_only_unsigned_unscaled_integers():
    fields = ('BO_ 81 Fields: 8 A\n SG_ Half : 0|8@1+ (0.5,0) [0|127.5] "" B\n'
              ' SG_ Shift : 8|8@1+ (1,5) [5|260] "" B\n SG_ Raw : 16|8@1+ (1,0) [0|255] "" B\n'
              ' SG_ UF : 24|32@1+ (1,0) [0|0] "" B\n\n')
    c = Codec.from_string(dbc(messages=_PLAIN + _PROT + fields, vals=_VALS + "SIG_VALTYPE_ 81 UF : 1;\n"))
    assert c.field_reader("Fields", "Raw")(bytes((1, 2, 200, 4, 5, 6, 7, 8))) == 200
    for name in ("Half", "Shift", "UF"):
        with pytest.raises(ProtocolError, match=f"Fields.{name}: field_reader is for unsigned integer signals"):
            c.field_reader("Fields", name)


def test_overlapping_signals_are_refused_strictly():
    overlap = 'BO_ 97 Over: 8 A\n SG_ X : 0|8@1+ (1,0) [0|255] "" B\n SG_ Y : 4|8@1+ (1,0) [0|255] "" B\n\n'
    _refused(dbc(messages=_PLAIN + _PROT + overlap), r"protocol DBC broken\.dbc cannot be loaded: .*[Oo]verlap")


# ------------------------------------------------------------------ more layouts the compiler must get right
_MORE = ('BO_ 113 More: 8 A\n'
         ' SG_ F1 : 1|32@1- (1,0) [0|0] "" B\n'                 # float32 at start 1 (1 mod 8)
         ' SG_ One : 33|8@1+ (0.5,1) [1|128.5] "" B\n'          # offset exactly 1
         ' SG_ Low : 41|8@1+ (1,0) [1|255] "" B\n'              # unsigned, narrowed at the bottom only
         ' SG_ FreeS : 49|8@1+ (0.5,0) [0|0] "" B\n'            # scaled, no DBC range
         ' SG_ Fix : 57|4@1+ (1,0) [5|5] "" B\n\n'               # a single-value range
         'BO_ 129 Late: 8 A\n'
         ' SG_ F27 : 27|32@1- (1,0) [0|0] "" B\n'               # float32 at start 27 (0 mod 9)
         ' SG_ Tail : 0|8@1+ (1,0) [0|255] "" B\n\n')           # an integer below it
_MORE_VALS = _VALS + "SIG_VALTYPE_ 113 F1 : 1;\nSIG_VALTYPE_ 129 F27 : 1;\n"


def _more() -> Codec:
    return Codec.from_string(dbc(messages=_PLAIN + _PROT + _MORE, vals=_MORE_VALS))


@pytest.mark.parametrize("values", [
    {"F1": -1.25, "One": 1.0, "Low": 1, "FreeS": 0.0, "Fix": 5},
    {"F1": 3.0e38, "One": 128.5, "Low": 255, "FreeS": 127.5, "Fix": 5},
])
def test_floats_at_odd_starts_and_offsets_of_1_agree_with_cantools(values):
    c = _more()
    fid, data = c.encode("More", values)
    assert data == c.reference_encode("More", values)
    assert c.decode(fid, data).signals == c.reference_decode("More", data) == pytest.approx(values)
    late = {"F27": 2.5, "Tail": 7}
    fid, data = c.encode("Late", late)
    assert data == c.reference_encode("Late", late) and c.decode(fid, data).signals == late


def test_signals_after_a_float_are_decoded_too():
    c = Codec.from_string(dbc(messages=_PLAIN + _PROT + 'BO_ 145 FloatFirst: 8 A\n SG_ G : 0|32@1- (1,0) [0|0] "" B\n'
                                                        ' SG_ H : 32|32@1- (1,0) [0|0] "" B\n\n',
                              vals=_VALS + "SIG_VALTYPE_ 145 G : 1;\nSIG_VALTYPE_ 145 H : 1;\n"))
    _fid, data = c.encode("FloatFirst", {"G": 1.5, "H": -2.0})
    assert c.decode(145, data).signals == {"G": 1.5, "H": -2.0}
    c = _more()
    _fid, data = c.encode("More", {"F1": 1.5, "One": 2.0, "Low": 3, "FreeS": 4.0, "Fix": 5})
    assert c.decode(113, data).signals == pytest.approx({"F1": 1.5, "One": 2.0, "Low": 3, "FreeS": 4.0, "Fix": 5})


def test_narrowed_bottom_single_value_and_no_range_scaled_signals():
    c = _more()
    base = {"F1": 0.0, "One": 1.0, "Low": 1, "FreeS": 0.0, "Fix": 5}
    raw = bytearray(c.encode("More", base)[1])
    raw[5] &= 0x01  # Low raw 0 (bits 41..48): below its range
    raw[6] &= 0xFE
    with pytest.raises(ProtocolError, match=r"More \(0x071\): signal Low raw value 0 is outside the DBC range \[1, 255\]"):
        c.decode(113, bytes(raw))
    with pytest.raises(ProtocolError, match=r"signal FreeS: value 200.0 is outside the 8-bit raw range \[0, 255\]"):
        c.encode("More", {**base, "FreeS": 200.0})
    with pytest.raises(ProtocolError, match=r"signal Fix: value 6 is above the maximum 5"):
        c.encode("More", {**base, "Fix": 6})


def test_values_between_the_physical_limit_and_the_next_raw_step_are_refused():
    c = Codec.from_string(dbc())
    base = {"Off": 0.0, "Free": 0, "Neg": 0.0, "Part": 0, "F": 0.0}
    with pytest.raises(ProtocolError, match=r"signal Off: value -20.1 degC is below the minimum -20 degC"):
        c.encode("Mix", {**base, "Off": -20.1})  # rounds to raw 0, the minimum's own raw value
    with pytest.raises(ProtocolError, match=r"signal Off: value 107.6 degC is above the maximum 107.5 degC"):
        c.encode("Mix", {**base, "Off": 107.6})


def test_a_float_at_the_float32_maximum_is_not_the_problem_reported():
    c = Codec.from_string(dbc(messages=_PLAIN + _PROT + 'BO_ 145 FloatFirst: 8 A\n SG_ G : 0|32@1- (1,0) [0|0] "" B\n'
                                                        ' SG_ K : 32|8@1+ (1,0) [0|9] "" B\n\n',
                              vals=_VALS + "SIG_VALTYPE_ 145 G : 1;\n"))
    with pytest.raises(ProtocolError, match="signal K: value 10 is above the maximum 9"):
        c.encode("FloatFirst", {"G": 3.4028234663852886e38, "K": 10})


def test_codec_loaded_from_a_file_keeps_its_text_and_from_a_string_its_source(tmp_path):
    text = dbc()
    path = tmp_path / "copy.dbc"
    path.write_text(text, encoding="utf-8")
    c = Codec.load(path)
    assert c.dbc_text == text and c.path == path.resolve()
    assert Codec.from_string(text).path.name == "<dbc text>"


def test_unknown_message_lists_the_dbcs_messages():
    with pytest.raises(ProtocolError, match=r"^unknown message 'Nope' \(DBC has Mix, Prot\)$"):
        Codec.from_string(dbc()).spec("Nope")


def test_signal_range_of_a_signal_without_one_is_refused_naming_it():
    c = Codec.from_string(dbc())
    assert c.signal_range("Mix", "Off") == (-20.0, 107.5)
    with pytest.raises(ProtocolError, match=r"^Mix\.Free: the DBC gives it no range$"):
        c.signal_range("Mix", "Free")


# ------------------------------------------------------------------ E2E names in an unprotected message
_LOG = ('BO_ 161 Log: 8 A\n SG_ CRC : 0|8@1+ (1,0) [0|200] "" B\n'
        ' SG_ AliveCounter : 8|4@1+ (1,0) [0|15] "" B\n SG_ X : 16|8@1+ (1,0) [0|255] "" B\n\n')


def test_an_unprotected_message_treats_signals_named_crc_and_alivecounter_as_its_own():
    """Without an E2EDataId, CRC and AliveCounter are ordinary signals: given, checked, named."""
    c = Codec.from_string(dbc(messages=_PLAIN + _PROT + _LOG))
    assert not c.messages["Log"].protected
    fid, data = c.encode("Log", {"CRC": 9, "AliveCounter": 3, "X": 4})
    assert fid == 161 and data[:3] == bytes((9, 3, 4)) and c.decode(fid, data).signals == {"CRC": 9, "AliveCounter": 3, "X": 4}
    with pytest.raises(ProtocolError, match=r"^Log \(0x0a1\): missing signal\(s\) CRC$"):
        c.encode("Log", {"AliveCounter": 3, "X": 4})
    with pytest.raises(ProtocolError, match=r"^Log \(0x0a1\): signal CRC: value 201 is above the maximum 200$"):
        c.encode("Log", {"CRC": 201, "AliveCounter": 3, "X": 4})


def test_the_codec_keeps_the_cantools_database_it_was_built_from():
    c = Codec.from_string(dbc())
    assert c.db.get_message_by_name("Mix").frame_id == 17  # what benchmarks/bench_protocol.py reads
    assert [m.name for m in c.db.messages] == list(c.messages)


def test_reference_encode_is_strict_about_the_dbc_range_inside_the_raw_field():
    c = Codec.from_string(dbc())
    base = {"Off": 0.0, "Free": 0, "Neg": 0.0, "Part": 5, "F": 0.0}
    assert c.reference_encode("Mix", base) == c.encode("Mix", base)[1]  # positive control: the range's top
    with pytest.raises(ProtocolError, match=r"^Mix \(0x011\): "):
        c.reference_encode("Mix", {**base, "Part": 6})  # raw 6 fits the 4-bit field, not [-3, 5]

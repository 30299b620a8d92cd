"""Tolerant DBC loading: every opendbc file loads, each repair is reported, real errors are DbcErrors."""

from __future__ import annotations

import re
import warnings

import cantools
import pytest
from decode_support import OPENDBC_DIR, opendbc_databases

from logtools.dbc import DbcRepairWarning, load_dbc, load_dbc_string
from logtools.errors import DbcError

HEADER = 'VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_: ECU\n\n'


def test_every_opendbc_file_loads(reference_dir):
    paths = sorted(OPENDBC_DIR.glob("*.dbc"))
    assert len(paths) >= 26
    databases = opendbc_databases()
    assert set(databases) == {path.name for path in paths}
    for path in paths:
        assert databases[path.name].messages, path.name
    # Reference: the reference README -- cantools 45.1 refuses these outright (a comment without a
    # signal name, 29-bit IDs without bit 31, VAL_ for absent signals, an ID that is no CAN ID).
    for name in (
        "acura_ilx_2016_can_generated.dbc",
        "honda_crv_ex_2017_body_generated.dbc",
        "hyundai_palisade_2023_generated.dbc",
        "toyota_2017_ref_pt.dbc",
    ):
        with pytest.raises(Exception):  # noqa: B017 - cantools raises several unrelated types
            cantools.database.load_file(OPENDBC_DIR / name, strict=False)
        assert databases[name].logtools_repairs, name
    repaired = [name for name, database in databases.items() if database.logtools_repairs]
    assert len(repaired) == 24  # all but hyundai_kia_generic.dbc and vw_mqb_2010.dbc, which are clean
    assert {r.kind for database in databases.values() for r in database.logtools_repairs} == {
        "comment_without_signal",
        "comment_without_object",
        "extended_id_flag",
        "invalid_frame_id",
        "value_table_without_signal",
        "overlapping_signals",
        "signal_past_message_end",
    }


def test_repairs_keep_signal_layouts(reference_dir):
    # Oracle: for a file cantools loads with strict=False, our repaired load has the same signals
    # (layout, scaling) -- the repair does not change any signal's meaning.
    path = OPENDBC_DIR / "toyota_new_mc_pt_generated.dbc"
    theirs = cantools.database.load_file(path, strict=False)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ours = load_dbc(path)
    reported = [str(w.message) for w in caught if issubclass(w.category, DbcRepairWarning)]
    assert any(re.search(r"line 256: signals (PCS_TEMP and SET_ME_X10|SET_ME_X10 and PCS_TEMP) of message PCS_HUD share bits", m) for m in reported)
    for message in theirs.messages:
        mine = ours.get_message_by_frame_id(message.frame_id)
        assert [(s.name, s.start, s.length, s.byte_order, s.scale, s.offset, s.is_signed) for s in mine.signals] == [
            (s.name, s.start, s.length, s.byte_order, s.scale, s.offset, s.is_signed) for s in message.signals
        ]


def test_extended_id_without_flag_is_repaired_with_line():
    text = HEADER + (
        "BO_ 318291879 BSM: 8 ECU\n"
        ' SG_ SPEED : 7|8@0+ (0.5,0) [0|127] "km/h" ECU\n\n'
        'CM_ SG_ 318291879 SPEED "a comment";\n'
        'VAL_ 318291879 SPEED 0 "stop" ;\n'
    )
    with pytest.warns(DbcRepairWarning, match=r"test.dbc: line 9: message BSM: frame ID 318291879 .*extended"):
        database = load_dbc_string(text, source="test.dbc")
    message = database.get_message_by_name("BSM")
    assert message.is_extended_frame and message.frame_id == 318291879
    assert message.get_signal_by_name("SPEED").comment == "a comment"
    assert message.get_signal_by_name("SPEED").choices == {0: "stop"}


def test_comment_without_signal_name_becomes_message_comment():
    text = HEADER + (
        "BO_ 304 GAS: 8 ECU\n"
        ' SG_ PEDAL : 7|8@0+ (1,0) [0|255] "" ECU\n\n'
        'CM_ SG_ 304 "Seems to be platform-agnostic";\n'
        'CM_ 304 "second form";\n'
    )
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        database = load_dbc_string(text, source="honda.dbc")
    messages = [str(w.message) for w in caught if issubclass(w.category, DbcRepairWarning)]
    assert any("honda.dbc: line 12: signal comment without a signal name" in m for m in messages)
    assert any("honda.dbc: line 13: comment without an object type" in m for m in messages)
    assert database.get_message_by_name("GAS").comment == "second form"


def test_leading_dot_numbers_and_digit_names():
    text = HEADER + (
        "BO_ 100 2ND_MSG: 8 ECU\n"
        ' SG_ 1ST_GEAR : 0|8@1+ (.25,-.5) [0|63.75] "" ECU\n\n'
        'VAL_ 100 1ST_GEAR 1 "one" ;\n'
    )
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        database = load_dbc_string(text, source="x.dbc")
    messages = " | ".join(str(w.message) for w in caught)
    assert "line 10: number written without a leading zero" in messages
    assert "line 9: name '2ND_MSG' starts with a digit; renamed _2ND_MSG" in messages
    signal = database.get_message_by_name("_2ND_MSG").get_signal_by_name("_1ST_GEAR")
    # The scaling is the one written (.25, -.5), not changed.
    assert (signal.scale, signal.offset) == (0.25, -0.5)
    assert signal.choices == {1: "one"}


def test_value_table_for_missing_signal_is_skipped():
    text = HEADER + (
        "BO_ 909 FCA: 8 ECU\n"
        ' SG_ A : 0|8@1+ (1,0) [0|255] "" ECU\n\n'
        'VAL_ 909 CF_VSM_Warn 2 "FCW" 3 "AEB" ;\n'
    )
    with pytest.warns(DbcRepairWarning, match=r"line 12: VAL_ table for CF_VSM_Warn in message 909, which has no such signal"):
        database = load_dbc_string(text, source="hkg.dbc")
    assert [s.name for s in database.get_message_by_name("FCA").signals] == ["A"]


def test_invalid_frame_id_skips_only_that_message():
    text = HEADER + (
        "BO_ 1075054137 BAD: 8 ECU\n"
        ' SG_ A : 0|8@1+ (1,0) [0|255] "" ECU\n\n'
        "BO_ 100 GOOD: 8 ECU\n"
        ' SG_ B : 0|8@1+ (1,0) [0|255] "" ECU\n\n'
        'CM_ SG_ 1075054137 A "gone";\n'
    )
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        database = load_dbc_string(text, source="t.dbc")
    messages = [str(w.message) for w in caught]
    assert any(m.startswith("t.dbc: line 9: message BAD: frame ID 1075054137") and "not a valid" in m for m in messages)
    assert "t.dbc: line 15: statement about skipped message 1075054137 skipped" in messages
    assert [m.name for m in database.messages] == ["GOOD"]


def test_overlapping_signals_are_each_reported():
    text = HEADER + (
        "BO_ 100 M: 8 ECU\n"
        ' SG_ A : 0|8@1+ (1,0) [0|255] "" ECU\n'
        ' SG_ B : 4|8@1+ (1,0) [0|255] "" ECU\n'
        ' SG_ C : 7|4@0+ (1,0) [0|15] "" ECU\n'
    )
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        database = load_dbc_string(text, source="o.dbc")
    messages = sorted(str(w.message) for w in caught)
    # A = bits 0-7, B = bits 4-11, C (Motorola, MSB 7) = bits 4-7: every pair shares bits
    pairs = {frozenset(m.split(": ")[2].split(" of")[0].removeprefix("signals ").split(" and ")) for m in messages}
    assert pairs == {frozenset("AB"), frozenset("AC"), frozenset("BC")}
    assert all(m.startswith("o.dbc: line 9: ") for m in messages)
    assert {s.name for s in database.get_message_by_name("M").signals} == {"A", "B", "C"}


def test_syntax_error_names_file_and_line(tmp_path):
    path = tmp_path / "broken.dbc"
    path.write_text(HEADER + 'BO_ 100 M: 8 ECU\n SG_ A : 0|8@1+ (1,0) [0|255] "" ECU\n SG_ B 0|8@1+ garbage\n')
    with pytest.raises(DbcError, match=r"broken.dbc: line 11, column \d+: invalid DBC"):
        load_dbc(path)


def test_missing_file_is_file_not_found(tmp_path):
    with pytest.raises(FileNotFoundError):
        load_dbc(tmp_path / "absent.dbc")

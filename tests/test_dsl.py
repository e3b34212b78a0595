import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from asciivla.core import dsl


@pytest.mark.parametrize(
    "text,action",
    [
        ("MOVE(0,0)", dsl.Move(0, 0)),
        ("MOVE(191,107)", dsl.Move(191, 107)),
        ("  MOVE( 12 , 40 )\n", dsl.Move(12, 40)),
        ("MOVE(\t3,\t4\t)", dsl.Move(3, 4)),
        ("GRIP(PICK)", dsl.Grip("PICK")),
        ("GRIP(DROP)", dsl.Grip("DROP")),
        ("UNREACHABLE(BLOCKED)", dsl.Unreachable("BLOCKED")),
        ("UNREACHABLE(NARROW)", dsl.Unreachable("NARROW")),
        ("UNREACHABLE(UNDEFINED)", dsl.Unreachable("UNDEFINED")),
    ],
)
def test_accepts(text, action):
    assert dsl.parse(text) == action


@pytest.mark.parametrize(
    "text,err",
    [
        ("MOVE(192,0)", dsl.OutOfRange),
        ("MOVE(0,108)", dsl.OutOfRange),
        ("MOVE(-1,5)", dsl.MalformedAction),
        ("MOVE(1.5,2)", dsl.MalformedAction),
        ("MOVE(1,2,3)", dsl.MalformedAction),
        ("move(1,2)", dsl.UnknownCommand),
        ("MOVE (1,2)", dsl.MalformedAction),
        ("MOVE(1,2) GRIP(PICK)", dsl.MalformedAction),
        ("MOVE(1,2)\nMOVE(3,4)", dsl.MalformedAction),
        ("GRIP(pick)", dsl.UnknownCommand),
        ("GRIP(HOLD)", dsl.UnknownCommand),
        ("UNREACHABLE(FAR)", dsl.UnknownCommand),
        ("JUMP(1,2)", dsl.UnknownCommand),
        ("", dsl.MalformedAction),
        ("The answer is MOVE(1,2)", dsl.MalformedAction),
        ("MOVE(" + "1" * 80 + ",2)", dsl.MalformedAction),
    ],
)
def test_rejects_with_typed_error(text, err):
    with pytest.raises(err):
        dsl.parse(text)


def test_non_string_is_malformed():
    for bad in (None, 3, b"MOVE(1,2)", ["MOVE(1,2)"]):
        with pytest.raises(dsl.MalformedAction):
            dsl.parse(bad)


actions = st.one_of(
    st.builds(dsl.Move, st.integers(0, 191), st.integers(0, 107)),
    st.builds(dsl.Grip, st.sampled_from(dsl.GRIP_MODES)),
    st.builds(dsl.Unreachable, st.sampled_from(dsl.REASONS)),
)


@given(actions)
def test_format_parse_round_trip(a):
    assert dsl.parse(dsl.format_action(a)) == a


@settings(max_examples=500)
@given(st.text(max_size=80))
def test_no_input_crashes_the_parser(s):
    try:
        a = dsl.parse(s)
    except dsl.DSLError:
        return
    # whatever parses re-formats to a canonical string that parses to the same action
    assert dsl.parse(dsl.format_action(a)) == a


ws = st.text(alphabet=" \t", max_size=3)


@given(st.integers(0, 191), st.integers(0, 107), ws, ws, ws, ws)
def test_documented_whitespace_is_accepted(x, y, a, b, c, d):
    assert dsl.parse(f"MOVE({a}{x}{b},{c}{y}{d})") == dsl.Move(x, y)

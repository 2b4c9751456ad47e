"""The error hierarchy: exit codes from the README's table, and the builtin each error also is."""

from __future__ import annotations

import pickle

import pytest

from pointglip_data import errors

EXPECTED = {
    "UsageError": (2, ValueError),
    "DatasetFormatError": (3, ValueError),
    "CocoFormatError": (4, ValueError),
    "OutputError": (5, None),
    "ModelError": (6, ValueError),
    "PoseInputError": (7, ValueError),
    "MissingDependencyError": (8, ImportError),
    "ResultsFormatError": (9, ValueError),
    "GateFailedError": (10, None),
    "Interrupted": (130, None),
}


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_each_error_has_its_exit_code_and_builtin(name):
    cls = getattr(errors, name)
    code, builtin = EXPECTED[name]
    assert issubclass(cls, errors.PointglipError) and cls.exit_code == code
    exc = cls("where: what is wrong")
    assert str(exc) == "where: what is wrong"
    if builtin is not None:
        with pytest.raises(builtin):
            raise exc
    # Errors cross process pools (convert, synth workers): they must survive pickling with their message.
    again = pickle.loads(pickle.dumps(exc))
    assert type(again) is cls and str(again) == str(exc)


def test_exit_codes_are_distinct():
    classes = [c for c in vars(errors).values() if isinstance(c, type) and issubclass(c, errors.PointglipError)]
    codes = [c.exit_code for c in classes if c is not errors.PointglipError]
    assert len(codes) == len(set(codes))


def test_require_names_the_extra():
    with pytest.raises(ImportError, match=r"install the 'pose' extra"):
        errors.require("no_such_module_pointglip", "pose")


def test_an_interrupt_inside_a_compiled_call_counts_as_an_interrupt():
    from pointglip_data.errors import caused_by_interrupt

    try:
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as inner:
            raise SystemError("<function _numba_unpickle> returned a result with an exception set") from inner
    except SystemError as exc:
        assert caused_by_interrupt(exc)
    assert caused_by_interrupt(KeyboardInterrupt())
    assert not caused_by_interrupt(SystemError("something else"))
    assert not caused_by_interrupt(ValueError("bad"))

"""tsunami_io.signals and tsunami_io.inputs: a signal inside a file write is delivered after
it; NaN and infinity are found with their key; the output directory is checked and created
before any work, and a refusal leaves nothing behind."""

from __future__ import annotations

import signal

import pytest

from tsunami_io.atomic import atomic_output
from tsunami_io.inputs import InputError, first_nonfinite, prepare_output_dir, remove_if_empty
from tsunami_io.signals import Interrupted, deferred_signals, handle_signals


def test_a_signal_during_an_atomic_write_is_delivered_after_the_file_is_published(tmp_path):
    target = tmp_path / "f.txt"
    with handle_signals(), pytest.raises(Interrupted) as info:
        with atomic_output(target) as tmp:
            tmp.write_text("first half ")
            signal.raise_signal(signal.SIGTERM)
            tmp.write_text("first half, second half")
    assert info.value.signum == signal.SIGTERM
    assert target.read_text() == "first half, second half"
    assert [p.name for p in tmp_path.iterdir()] == ["f.txt"]


def test_nested_deferral_delivers_at_the_outermost_end():
    order = []
    with handle_signals(), pytest.raises(Interrupted):
        with deferred_signals():
            with deferred_signals():
                signal.raise_signal(signal.SIGINT)
                order.append("inner done")
            order.append("outer done")
    assert order == ["inner done", "outer done"]


def test_the_previous_handlers_are_restored():
    before = signal.getsignal(signal.SIGTERM)
    with handle_signals():
        with deferred_signals():
            pass
    assert signal.getsignal(signal.SIGTERM) is before


def test_first_nonfinite_names_the_key_of_nested_entries():
    doc = {"a": 1.0, "b": [{"c": 2.0}, {"c": float("nan")}], "d": float("inf")}
    assert first_nonfinite(doc, "stage1") == ("stage1.b[1].c", "must be a finite number, "
                                              "got nan")
    assert first_nonfinite({"x": [1, 2.5, True, "inf"]}) is None  # text is the schema's job


def test_prepare_output_dir_creates_the_tree_and_refuses_a_file_in_the_way(tmp_path):
    created = prepare_output_dir(tmp_path / "a" / "b")
    assert created == [tmp_path / "a", tmp_path / "a" / "b"]
    assert list((tmp_path / "a" / "b").iterdir()) == []  # the write test left nothing
    remove_if_empty(created)
    assert not (tmp_path / "a").exists()
    (tmp_path / "file").write_text("x")
    for bad in (tmp_path / "file", tmp_path / "file" / "sub"):
        with pytest.raises(InputError, match="is a file"):
            prepare_output_dir(bad)
    with pytest.raises(InputError, match="cannot write"):
        prepare_output_dir("/proc/tsunami_io_test/out")

"""The motion library: round trips, name checks, overwrite, broken files, export/import, concurrency."""

from __future__ import annotations

import json
import threading
from pathlib import Path

import numpy as np
import pytest
from daemon_helpers import demonstration, motion
from hypothesis import given, settings
from hypothesis import strategies as st

from dmpd.store import BrokenMotion, MotionExists, MotionStore, StoreError, UnknownMotion


@pytest.fixture(scope="module")
def wave():
    return motion("wave")


def test_save_load_round_trip_is_exact(tmp_path: Path, wave) -> None:
    m, demo = wave
    store = MotionStore(tmp_path / "lib")
    store.save(m, [demo, demonstration(duration=1.5)])
    assert store.names() == ["wave"]
    assert "wave" in store
    assert store.load("wave") == m
    demos = store.demonstrations("wave")
    assert len(demos) == 2
    np.testing.assert_array_equal(demos[0].t, demo.t)
    np.testing.assert_array_equal(demos[0].x, demo.x)
    # human-readable: one indented JSON document holding the motion and its demonstrations
    text = (tmp_path / "lib" / "wave.json").read_text()
    doc = json.loads(text)
    assert doc["motion"]["name"] == "wave" and len(doc["demonstrations"]) == 2 and "\n  " in text
    assert sorted(p.name for p in (tmp_path / "lib").iterdir()) == ["wave.json"]


def test_a_library_of_the_earlier_layout_is_read_and_rewritten_as_one_file(tmp_path: Path, wave) -> None:
    m, demo = wave
    (tmp_path / "wave.json").write_text(json.dumps(m.to_dict(), indent=2))
    rows = "".join(
        f"0,{t!r},{x[0]!r},{x[1]!r},{x[2]!r}\n" for t, x in zip(demo.t.tolist(), demo.x.tolist(), strict=True)
    )
    (tmp_path / "wave.demo.csv").write_text("demo,t,x,y,z\n" + rows)
    store = MotionStore(tmp_path)
    assert store.load("wave") == m
    [back] = store.demonstrations("wave")
    np.testing.assert_array_equal(back.x, demo.x)
    store.save(m, [demo, demo], overwrite=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["wave.json"]
    assert len(store.demonstrations("wave")) == 2


def test_overwrite_must_be_asked_for(tmp_path: Path, wave) -> None:
    m, demo = wave
    store = MotionStore(tmp_path)
    store.save(m, [demo])
    with pytest.raises(MotionExists, match="overwrite"):
        store.save(m, [])
    assert len(store.demonstrations("wave")) == 1
    store.save(m, [], overwrite=True)
    assert store.demonstrations("wave") == []


@pytest.mark.parametrize("name", ["../evil", "a/b", ".hidden", "..", "", "x" * 65, "a.b", "wave\x00", "é"])
def test_bad_names_are_refused_and_nothing_is_written(tmp_path: Path, name: str) -> None:
    store = MotionStore(tmp_path / "lib")
    with pytest.raises(StoreError, match="motion name"):
        store.load(name)
    with pytest.raises(StoreError, match="motion name"):
        store.delete(name)
    assert list((tmp_path / "lib").iterdir()) == []
    assert list(tmp_path.iterdir()) == [tmp_path / "lib"]


@settings(max_examples=60, deadline=None)
@given(name=st.text(min_size=0, max_size=80))
def test_any_name_either_stays_inside_the_library_or_is_refused(tmp_path_factory, wave, name: str) -> None:
    root = tmp_path_factory.mktemp("h")
    store = MotionStore(root / "lib")
    doc = wave[0].to_dict()
    try:
        store.import_document(doc, name=name)
    except StoreError:
        assert list(root.rglob("*")) == [root / "lib"]
        return
    assert store.names() == [name]
    assert {p.parent for p in root.rglob("*.json")} == {root / "lib"}


def test_unknown_motion_is_named(tmp_path: Path) -> None:
    store = MotionStore(tmp_path)
    with pytest.raises(UnknownMotion, match="no motion named 'nope'"):
        store.load("nope")
    with pytest.raises(UnknownMotion):
        store.delete("nope")
    with pytest.raises(UnknownMotion):
        store.export("nope")


def test_a_broken_file_is_reported_and_the_listing_goes_on(tmp_path: Path, wave) -> None:
    m, demo = wave
    store = MotionStore(tmp_path)
    store.save(m, [demo])
    (tmp_path / "broken.json").write_text("{not json")
    (tmp_path / "renamed.json").write_text((tmp_path / "wave.json").read_text())
    (tmp_path / "baddemo.json").write_text(json.dumps({**m.to_dict(), "name": "baddemo"}))
    (tmp_path / "baddemo.demo.csv").write_text("demo,t,x,y,z\n0,1,2\n")
    entries = {e["name"]: e for e in store.entries()}
    assert entries["wave"]["ok"] and entries["wave"]["demonstrations"] == 1
    assert entries["wave"]["n_bases"] == m.n_bases
    assert not entries["broken"]["ok"] and "broken.json" in entries["broken"]["error"]
    assert not entries["renamed"]["ok"] and "must match" in entries["renamed"]["error"]
    assert not entries["baddemo"]["ok"] and "demonstration" in entries["baddemo"]["error"]
    with pytest.raises(BrokenMotion, match="fix or remove"):
        store.load("broken")


def test_export_import_round_trip_and_rename(tmp_path: Path, wave) -> None:
    m, demo = wave
    a, b = MotionStore(tmp_path / "a"), MotionStore(tmp_path / "b")
    a.save(m, [demo])
    doc = json.loads(json.dumps(a.export("wave")))  # through JSON text, as on the bus
    assert doc["format"] == "dmpd-motion" and doc["version"] == 1
    b.import_document(doc)
    assert b.load("wave") == m
    np.testing.assert_array_equal(b.demonstrations("wave")[0].x, demo.x)
    b.import_document(doc, name="wave2")
    assert b.load("wave2").name == "wave2"
    assert b.load("wave2").weights.tolist() == m.weights.tolist()
    with pytest.raises(MotionExists):
        b.import_document(doc)


@pytest.mark.parametrize(
    "mutate, match",
    [
        (lambda d: d.update(format="other"), "format"),
        (lambda d: d.update(version=99), "version"),
        (lambda d: d.update(extra=1), "unknown field"),
        (lambda d: d["motion"].update(tau=-1.0), "tau"),
        (lambda d: d["motion"].pop("weights"), "weights"),
        (lambda d: d.update(demonstrations=[{"t": [0, 1], "x": [[0, 0]]}]), r"demonstrations\[0\]"),
        (lambda d: d.update(demonstrations=[{"t": [float("nan")] * 3, "x": [[0, 0, 0]] * 3}]), "finite"),
        (lambda d: d.update(demonstrations="x"), "list"),
    ],
)
def test_a_bad_import_writes_nothing(tmp_path: Path, wave, mutate, match: str) -> None:
    m, demo = wave
    a = MotionStore(tmp_path / "a")
    a.save(m, [demo])
    doc = a.export("wave")
    mutate(doc)
    b = MotionStore(tmp_path / "b")
    with pytest.raises(StoreError, match=match):
        b.import_document(doc)
    assert list((tmp_path / "b").iterdir()) == []


def test_delete_removes_both_files(tmp_path: Path, wave) -> None:
    m, demo = wave
    store = MotionStore(tmp_path)
    store.save(m, [demo])
    store.delete("wave")
    assert list(tmp_path.iterdir()) == []


def test_stale_temporary_files_are_cleaned_and_never_listed(tmp_path: Path, wave) -> None:
    (tmp_path / ".tmp-wave.json.abc").write_text("{half")
    store = MotionStore(tmp_path)
    assert store.names() == []
    assert list(tmp_path.iterdir()) == []


def test_concurrent_writers_and_readers_never_see_a_partial_motion(tmp_path: Path, wave) -> None:
    m, demo = wave
    other, other_demo = motion("wave", bend=0.02)
    store = MotionStore(tmp_path)
    store.save(m, [demo])
    errors: list[BaseException] = []
    stop = threading.Event()

    def writer(mm, dd) -> None:
        for _ in range(30):
            store.save(mm, [dd], overwrite=True)

    def reader() -> None:
        while not stop.is_set():
            try:
                got = store.load("wave")
                demos = store.demonstrations("wave")
                assert got in (m, other)
                assert len(demos) == 1
                store.entries()
            except BaseException as e:
                errors.append(e)
                return

    readers = [threading.Thread(target=reader) for _ in range(2)]
    writers = [threading.Thread(target=writer, args=a) for a in ((m, demo), (other, other_demo))]
    for t in readers + writers:
        t.start()
    for t in writers:
        t.join()
    stop.set()
    for t in readers:
        t.join()
    assert errors == []
    assert sorted(p.name for p in tmp_path.iterdir()) == ["wave.json"]


def test_an_unwritable_library_is_a_clear_error(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(StoreError, match="cannot create"):
        MotionStore(blocker / "lib")


json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=5),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=5),
    max_leaves=20,
)


@settings(max_examples=80, deadline=None)
@given(
    data=st.one_of(
        json_values,
        st.builds(
            lambda k, v, base: {**base, k: v},
            st.sampled_from(
                ["weights", "K", "D", "alpha", "basis", "x0", "g", "tau", "fit", "name", "schema_version"]
            ),
            json_values,
            st.just({}),
        ),
    )
)
def test_any_file_content_is_a_broken_entry_never_a_crash(tmp_path_factory, wave, data) -> None:
    lib = tmp_path_factory.mktemp("junk")
    base = wave[0].to_dict()
    doc = {**base, **data} if isinstance(data, dict) else data
    (lib / "wave.json").write_text(json.dumps(doc))
    store = MotionStore(lib)
    (entry,) = store.entries()
    assert entry["name"] == "wave" and (entry["ok"] or entry["error"].startswith("wave.json"))
    try:
        store.load("wave")
    except StoreError:
        assert not entry["ok"]

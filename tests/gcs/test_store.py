"""The GCS database keeps what it has reported stored, a power loss included."""

from __future__ import annotations

from pathlib import Path

from gcs.store import Store


def test_every_commit_is_on_disk_before_it_returns(tmp_path: Path) -> None:
    """In WAL mode ``synchronous=NORMAL`` does not sync the log at commit: after a power
    loss (a field laptop's battery) the last commits roll back, e.g. the start time of the
    show in the air, and the GCS would let another show be loaded. FULL syncs each one
    (the GCS writes a few times per show, so it costs nothing noticeable)."""
    store = Store(tmp_path / "gcs.sqlite")
    try:
        assert store._rows("PRAGMA journal_mode") == [("wal",)]
        assert store._rows("PRAGMA synchronous") == [(2,)]  # FULL
    finally:
        store.close()


def test_a_plan_put_back_is_the_plan_read_before(tmp_path: Path) -> None:
    """Undoing a refused load puts the earlier plan back whole: its start time (or none),
    or no plan at all, and survives a reopen."""
    from gcs.store import FleetPlan

    path = tmp_path / "gcs.sqlite"
    store = Store(path)
    try:
        empty = store.plan()
        assert empty == FleetPlan(None, {}, None, None)
        store.set_plan("a", {1: 11, 2: 12}, "k" * 64)
        store.set_start(1_800_000_000.25)
        before = store.plan()
        store.set_plan("b", {1: 12, 2: 13}, "j" * 64)
        store.put_plan(before)
        assert store.plan() == before
        store.put_plan(empty)
        assert store.plan() == empty
        store.put_plan(before)
    finally:
        store.close()
    store = Store(path)
    try:
        assert store.plan() == FleetPlan("a", {1: 11, 2: 12}, "k" * 64, 1_800_000_000.25)
    finally:
        store.close()

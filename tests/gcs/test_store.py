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

"""Resume checkpoints through the tracking server: no shared disk between workers' hosts.

A sweep trial's ``last.ckpt`` (written each epoch into its local checkpoint folder by
``cops.train.fit`` or the trivial objective) is uploaded as an artifact of the trial's MLflow
run, through the server's artifact proxy (``mlflow server --serve-artifacts``):

- each epoch goes to its own path, ``checkpoints/last/<epoch>/last.ckpt`` with a
  ``last.ckpt.json`` beside it (epoch, size, SHA-256), and only once both are uploaded do the
  run's ``cops.ckpt.*`` tags point at it. A reader follows the tags, so it never sees a
  half-written checkpoint as the latest (a worker killed mid-upload leaves the tags on the
  previous one);
- older epochs are then deleted: ``keep`` (1) are kept per trial, so a sweep needs, besides
  one ``best.ckpt`` per finished trial, about ``keep`` + 1 last checkpoints per running one;
  a COMPLETE or PRUNED trial's are removed (``best.ckpt`` is its result).

A worker that claims a retried trial (``prepare_resume``) resumes from its local ``last.ckpt``
when that is there and sound; otherwise it downloads the latest checkpoint of the cell x seed's
earlier runs. Every candidate is verified before use, by size, SHA-256 (the tag or the JSON
beside it) and a ``weights_only`` load; a corrupt one falls back to the previous epoch, then to
a fresh start, with one logged line saying which. The local folder is a cache: losing it (a
new pod, another SLURM node) costs a download, not the epochs.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import shutil
import tempfile
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from cops import schema
from cops.sweep.objectives import read_checkpoint_epoch

#: The run tags that point at a trial's latest uploaded ``last.ckpt``.
CKPT_TAGS = (
    schema.TAG_CKPT_PATH,
    schema.TAG_CKPT_EPOCH,
    schema.TAG_CKPT_SHA256,
    schema.TAG_CKPT_SIZE,
)

if TYPE_CHECKING:
    from cops.sweep.tracking import Tracker

__all__ = ["CheckpointSync", "Resumed", "prepare_resume", "remove_uploads"]

log = logging.getLogger(__name__)

LAST = "last.ckpt"
ARTIFACT_DIR = "checkpoints/last"
_SIDECAR = LAST + ".json"  # {"epoch", "size", "sha256", "run_id"}, beside every copy


@dataclass(frozen=True)
class Resumed:
    """Where a retry resumes: the run whose checkpoint it is (None: a local file of unknown
    origin), the epoch to resume at (epochs already done, >= 1) and ``local`` or ``mlflow``."""

    run_id: str | None
    epoch: int
    source: str

    def attr(self) -> dict[str, Any]:
        return {"run_id": self.run_id, "epoch": self.epoch, "source": self.source}


def _digest(path: Path) -> tuple[int, str]:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return path.stat().st_size, h.hexdigest()


def _verified_epoch(path: Path, meta: dict[str, Any] | None) -> int | None:
    """The epoch in ``path`` when its size and SHA-256 match ``meta`` (if given) and it loads
    with ``weights_only``; None when it is corrupt."""
    if not path.is_file():
        return None
    if meta is not None:
        size, sha = _digest(path)
        if size != int(meta.get("size", -1)) or sha != meta.get("sha256"):
            return None
    return read_checkpoint_epoch(path)


def _read_meta(path: Path) -> dict[str, Any] | None:
    try:
        meta = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return meta if isinstance(meta, dict) else None


def prepare_resume(
    tracker: Tracker | None, *, cell: str, seed: int, ckpt_dir: Path, number: int
) -> Resumed | None:
    """Make ``ckpt_dir/last.ckpt`` the newest sound checkpoint of the cell x seed, local or
    downloaded; where it came from, or None for a fresh start (a corrupt local file is moved
    aside, so that training does not trip over it). One warning when something was corrupt
    or the download failed, saying what the trial does instead."""
    local = ckpt_dir / LAST
    corrupt = 0
    local_corrupt = False
    if local.exists():
        epoch = read_checkpoint_epoch(local)
        meta = _read_meta(ckpt_dir / _SIDECAR)
        if meta is not None and meta.get("epoch") != epoch:
            meta = None  # the JSON of an earlier epoch (the trainer moved on since its upload)
        if epoch is not None and (meta is None or _verified_epoch(local, meta) == epoch):
            return Resumed(meta.get("run_id") if meta else None, epoch + 1, "local")
        local.replace(local.with_suffix(".ckpt.corrupt"))
        (ckpt_dir / _SIDECAR).unlink(missing_ok=True)
        corrupt, local_corrupt = 1, True
    resumed: Resumed | None = None
    failure = ""
    if tracker is not None:
        try:
            resumed, skipped = _download_latest(tracker, cell=cell, seed=seed, ckpt_dir=ckpt_dir)
            corrupt += skipped
        except Exception as exc:  # the server down: the epochs are lost for this attempt only
            failure = f"; the download failed ({' '.join(str(exc).split())[:200]})"
    if corrupt or failure:
        then = (
            f"resuming from run {resumed.run_id} epoch {resumed.epoch - 1}"
            if resumed is not None
            else "starting fresh"
        )
        log.warning(
            "trial %d: %d corrupt checkpoint(s) skipped%s%s; %s",
            number,
            corrupt,
            " (the local one moved to last.ckpt.corrupt)" if local_corrupt else "",
            failure,
            then,
        )
    return resumed


def _download_latest(
    tracker: Tracker, *, cell: str, seed: int, ckpt_dir: Path
) -> tuple[Resumed | None, int]:
    """The newest verified checkpoint of the cell x seed's runs, moved into ``ckpt_dir``;
    and how many candidates failed verification."""
    from mlflow.artifacts import download_artifacts

    client = tracker.client
    if tracker.experiment_id is None:
        return None, 0
    runs = client.search_runs(
        [tracker.experiment_id],
        filter_string=(
            f"tags.`{schema.TAG_CELL}` = '{cell}' and tags.`{schema.TAG_SEED}` = '{seed}'"
        ),
        max_results=200,
    )
    # Candidates, newest epoch first: every run's uploaded epochs (the tagged one and any
    # older one still kept), each with the size and hash it was uploaded with.
    candidates: list[tuple[int, str, str]] = []
    tagged: dict[tuple[str, int], str] = {}  # (run, epoch) -> the SHA-256 its tag records
    for run in runs:
        tags = run.data.tags
        if schema.TAG_CKPT_EPOCH not in tags:
            continue
        tagged[(run.info.run_id, int(tags[schema.TAG_CKPT_EPOCH]))] = tags.get(
            schema.TAG_CKPT_SHA256, ""
        )
        for item in client.list_artifacts(run.info.run_id, ARTIFACT_DIR):
            if item.is_dir and item.path.rsplit("/", 1)[-1].isdigit():
                epoch = int(item.path.rsplit("/", 1)[-1])
                candidates.append((epoch, run.info.run_id, item.path))
    candidates.sort(reverse=True)
    skipped = 0
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    for epoch, run_id, path in candidates:
        with tempfile.TemporaryDirectory(dir=ckpt_dir, prefix=".download-") as tmp:
            try:
                got = Path(
                    download_artifacts(
                        run_id=run_id, artifact_path=path, dst_path=tmp, tracking_uri=tracker.uri
                    )
                )
            except Exception:
                skipped += 1
                continue
            meta = _read_meta(got / _SIDECAR)
            if meta is not None and (run_id, epoch) in tagged:
                meta["sha256"] = tagged[(run_id, epoch)]  # the tag is the record of the latest
            found = _verified_epoch(got / LAST, meta) if meta is not None else None
            if found is None or found != epoch:
                skipped += 1
                continue
            os.replace(got / _SIDECAR, ckpt_dir / _SIDECAR)
            os.replace(got / LAST, ckpt_dir / LAST)  # last: the sidecar is never newer
            return Resumed(run_id, epoch + 1, "mlflow"), skipped
    return None, skipped


class CheckpointSync:
    """Uploads each new ``last.ckpt`` of a running trial to its MLflow run, from a thread.

    Polls the file every ``interval`` s (a ``stat``); a changed one is snapshotted, verified
    (``weights_only`` load), uploaded with its JSON, the run's tags pointed at it, and the
    epochs beyond ``keep`` deleted. Upload errors (a server restart) are logged and retried at
    the next change or at exit. ``uploaded`` counts the epochs stored.
    """

    def __init__(
        self, tracker: Tracker, run_id: str, ckpt_dir: Path, *, interval: float = 1.0, keep: int = 1
    ) -> None:
        self.tracker, self.run_id, self.ckpt_dir = tracker, run_id, ckpt_dir
        self.interval, self.keep = interval, max(1, keep)
        self.uploaded = 0
        self._seen: tuple[int, int] | None = None
        self._epochs: list[int] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()

    def __enter__(self) -> CheckpointSync:
        local = self.ckpt_dir / LAST
        if local.is_file():  # the resumed-from file is another run's: not re-uploaded at once
            st = local.stat()
            self._seen = (st.st_mtime_ns, st.st_size)
        self._thread = threading.Thread(target=self._loop, daemon=True, name="ckpt-sync")
        self._thread.start()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, *exc: object) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        if exc_type is not None:  # stopped (a signal, an error, the pruner): what it reached
            self.sync()

    @property
    def last_epoch(self) -> int | None:
        """The epoch of the latest checkpoint this sync stored, or None."""
        return self._epochs[-1] if self._epochs else None

    def _loop(self) -> None:
        while not self._stop.wait(self.interval):
            self.sync()

    def sync(self) -> bool:
        """Upload ``last.ckpt`` if it changed since the last upload; whether one was stored."""
        with self._lock:
            local = self.ckpt_dir / LAST
            try:
                st = local.stat()
            except OSError:
                return False
            if self._seen == (st.st_mtime_ns, st.st_size):
                return False
            try:
                return self._upload(local, (st.st_mtime_ns, st.st_size))
            except Exception as exc:
                log.warning(
                    "checkpoint upload to run %s: %s: %s",
                    self.run_id,
                    type(exc).__name__,
                    " ".join(str(exc).split())[:200],
                )
                return False

    def _upload(self, local: Path, stamp: tuple[int, int]) -> bool:
        client = self.tracker.client
        with tempfile.TemporaryDirectory(dir=self.ckpt_dir, prefix=".upload-") as tmp:
            snap = Path(tmp) / LAST
            shutil.copyfile(local, snap)  # the trainer may rewrite it meanwhile
            epoch = read_checkpoint_epoch(snap)
            if epoch is None:
                return False  # caught mid-write: the next poll sees the finished file
            size, sha = _digest(snap)
            meta = {"epoch": epoch, "size": size, "sha256": sha, "run_id": self.run_id}
            (Path(tmp) / _SIDECAR).write_text(json.dumps(meta))
            path = f"{ARTIFACT_DIR}/{epoch:04d}"
            client.log_artifact(self.run_id, str(snap), artifact_path=path)
            client.log_artifact(self.run_id, str(Path(tmp) / _SIDECAR), artifact_path=path)
            self._tag(path, meta)
            with contextlib.suppress(OSError):  # the local cache's own record of its origin
                tmp_meta = self.ckpt_dir / (_SIDECAR + ".tmp")
                tmp_meta.write_text(json.dumps(meta))
                os.replace(tmp_meta, self.ckpt_dir / _SIDECAR)
        self._seen = stamp
        self.uploaded += 1
        self._epochs = [e for e in self._epochs if e != epoch] + [epoch]
        while len(self._epochs) > self.keep:
            old = self._epochs.pop(0)
            _delete(self.tracker, self.run_id, f"{ARTIFACT_DIR}/{old:04d}")
        return True

    def _tag(self, path: str, meta: dict[str, Any]) -> None:
        from mlflow.entities import RunTag

        self.tracker.client.log_batch(
            self.run_id,
            tags=[
                RunTag(schema.TAG_CKPT_PATH, f"{path}/{LAST}"),
                RunTag(schema.TAG_CKPT_EPOCH, str(meta["epoch"])),
                RunTag(schema.TAG_CKPT_SHA256, str(meta["sha256"])),
                RunTag(schema.TAG_CKPT_SIZE, str(meta["size"])),
            ],
        )


def _delete(tracker: Tracker, run_id: str, path: str) -> None:
    """Delete a run's artifact folder (best effort: a leftover costs storage, not results)."""
    from mlflow.store.artifact.artifact_repository_registry import get_artifact_repository

    try:
        uri = tracker.client.get_run(run_id).info.artifact_uri
        get_artifact_repository(uri, tracking_uri=tracker.uri).delete_artifacts(path)
    except Exception as exc:
        log.debug("deleting %s of run %s: %s", path, run_id, exc)


def remove_local_resume(ckpt_dir: Path) -> None:
    """Delete a finished trial's local resume state (``last.ckpt``, its sidecar, a corrupt one
    set aside): only ``best.ckpt``, the cache of its run's copy, stays in the folder."""
    for name in (LAST, _SIDECAR, LAST + ".corrupt"):
        with contextlib.suppress(OSError):
            (ckpt_dir / name).unlink(missing_ok=True)


def remove_uploads(tracker: Tracker, run_id: str) -> None:
    """Delete a finished trial's resume checkpoints (its ``best.ckpt`` is the result), and
    the ``cops.ckpt.*`` tags that pointed at the latest: no tag names a deleted artifact."""
    _delete(tracker, run_id, ARTIFACT_DIR)
    tags = tracker.client.get_run(run_id).data.tags
    for key in CKPT_TAGS:
        if key in tags:
            tracker.client.delete_tag(run_id, key)

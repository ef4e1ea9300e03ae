"""Object storage of the service: uploaded recordings, corrected tables.

Two backends behind one interface, chosen by ``ATCBIAS_STORAGE_URL``:

- a local directory (default ``<data_dir>/storage``; ``file:///path`` or a plain path);
- ``s3://bucket/prefix`` on any S3-compatible store (boto3; ``ATCBIAS_S3_ENDPOINT_URL`` etc.). Workers on
  other hosts then share only the database, the broker and this store.

Keys are ``/``-separated relative names (``recordings/<id>/files/radar.csv``). Writes are atomic: a reader
never sees half a file (local: temporary file + rename; S3: the object appears when its upload completes).
"""

from __future__ import annotations

import os
import re
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, BinaryIO
from urllib.parse import urlparse

from atcbias.settings import Settings

_KEY = re.compile(r"^[A-Za-z0-9._-]+(/[A-Za-z0-9._-]+)*$")


class StorageError(Exception):
    """A storage operation failed (missing object, unreachable store)."""


def check_key(key: str) -> str:
    if not _KEY.match(key) or any(part in (".", "..") for part in key.split("/")):
        raise ValueError(f"invalid storage key {key!r}")
    return key


class LocalStorage:
    """Objects as files below ``root``."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root).expanduser().resolve()
        self.url = str(self.root)

    def _path(self, key: str) -> Path:
        return self.root / check_key(key)

    @contextmanager
    def writer(self, key: str) -> Iterator[BinaryIO]:
        path = self._path(key)
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".part-")
        try:
            with os.fdopen(fd, "wb") as fh:
                yield fh
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise

    def put_file(self, key: str, path: Path, *, move: bool = False) -> int:
        dst = self._path(key)
        dst.parent.mkdir(parents=True, exist_ok=True)
        size = Path(path).stat().st_size
        if move:
            try:
                os.replace(path, dst)
                return size
            except OSError:  # another file system: copy below
                pass
        with self.writer(key) as out, open(path, "rb") as src:
            shutil.copyfileobj(src, out, 1024 * 1024)
        return size

    def read_chunks(self, key: str, chunk_size: int = 1024 * 1024) -> Iterator[bytes]:
        path = self._path(key)
        try:
            fh = open(path, "rb")
        except FileNotFoundError as exc:
            raise StorageError(f"no object {key!r} in {self.url}") from exc
        with fh:
            while block := fh.read(chunk_size):
                yield block

    def local_path(self, key: str, cache_dir: Path) -> Path:
        path = self._path(key)
        if not path.is_file():
            raise StorageError(f"no object {key!r} in {self.url}")
        return path

    def exists(self, key: str) -> bool:
        return self._path(key).is_file()

    def size(self, key: str) -> int:
        try:
            return self._path(key).stat().st_size
        except FileNotFoundError as exc:
            raise StorageError(f"no object {key!r} in {self.url}") from exc

    def delete_prefix(self, prefix: str) -> int:
        path = self._path(prefix)
        if not path.exists():
            return 0
        if path.is_file():  # a whole key, as S3 deletes it by its prefix
            path.unlink()
            return 1
        n = sum(1 for p in path.rglob("*") if p.is_file())
        shutil.rmtree(path)
        return n

    def check(self) -> None:
        try:
            self.root.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise StorageError(f"storage directory {self.root} is not usable: {exc}") from exc
        if not os.access(self.root, os.W_OK):
            raise StorageError(f"storage directory {self.root} is not writable")


class S3Storage:
    """Objects in an S3 bucket below ``prefix`` (any S3-compatible endpoint)."""

    def __init__(self, bucket: str, prefix: str, client: Any) -> None:
        """``client``: a boto3 S3 client."""
        self.bucket = bucket
        self.prefix = prefix.strip("/")
        self.client = client
        self.url = f"s3://{bucket}/{self.prefix}" if self.prefix else f"s3://{bucket}"

    def _key(self, key: str) -> str:
        check_key(key)
        return f"{self.prefix}/{key}" if self.prefix else key

    @contextmanager
    def writer(self, key: str) -> Iterator[BinaryIO]:
        with tempfile.TemporaryFile() as fh:
            yield fh
            fh.seek(0)
            self.client.upload_fileobj(fh, self.bucket, self._key(key))

    def put_file(self, key: str, path: Path, *, move: bool = False) -> int:
        size = Path(path).stat().st_size
        self.client.upload_file(str(path), self.bucket, self._key(key))
        if move:
            Path(path).unlink(missing_ok=True)
        return size

    def _missing(self, exc: Exception) -> bool:
        code = getattr(exc, "response", {}).get("Error", {}).get("Code")
        return code in ("404", "NoSuchKey", "NotFound")

    def read_chunks(self, key: str, chunk_size: int = 1024 * 1024) -> Iterator[bytes]:
        from botocore.exceptions import ClientError

        try:
            body = self.client.get_object(Bucket=self.bucket, Key=self._key(key))["Body"]
        except ClientError as exc:
            if self._missing(exc):
                raise StorageError(f"no object {key!r} in {self.url}") from exc
            raise
        try:
            yield from body.iter_chunks(chunk_size)
        finally:
            body.close()

    def local_path(self, key: str, cache_dir: Path) -> Path:
        dst = Path(cache_dir) / check_key(key)
        if dst.is_file():
            return dst
        dst.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=dst.parent, prefix=".part-")
        os.close(fd)
        try:
            self.client.download_file(self.bucket, self._key(key), tmp)
            os.replace(tmp, dst)
        except Exception as exc:
            Path(tmp).unlink(missing_ok=True)
            if self._missing(exc):
                raise StorageError(f"no object {key!r} in {self.url}") from exc
            raise
        return dst

    def exists(self, key: str) -> bool:
        from botocore.exceptions import ClientError

        try:
            self.client.head_object(Bucket=self.bucket, Key=self._key(key))
            return True
        except ClientError as exc:
            if self._missing(exc):
                return False
            raise

    def size(self, key: str) -> int:
        from botocore.exceptions import ClientError

        try:
            return int(self.client.head_object(Bucket=self.bucket, Key=self._key(key))["ContentLength"])
        except ClientError as exc:
            if self._missing(exc):
                raise StorageError(f"no object {key!r} in {self.url}") from exc
            raise

    def delete_prefix(self, prefix: str) -> int:
        full = self._key(prefix) + "/"
        n = 0
        paginator = self.client.get_paginator("list_objects_v2")
        for page in paginator.paginate(Bucket=self.bucket, Prefix=full):
            objs = [{"Key": o["Key"]} for o in page.get("Contents", [])]
            if objs:
                self.client.delete_objects(Bucket=self.bucket, Delete={"Objects": objs, "Quiet": True})
                n += len(objs)
        return n

    def check(self) -> None:
        try:
            self.client.head_bucket(Bucket=self.bucket)
        except Exception as exc:
            raise StorageError(f"bucket {self.bucket} is not reachable: {exc}") from exc


StorageBackend = LocalStorage | S3Storage
"""Either backend: both have ``url``, ``writer``, ``put_file``, ``read_chunks``, ``local_path``, ``exists``,
``size``, ``delete_prefix`` and ``check``, with the same behaviour (``tests/service/test_storage.py``)."""


def open_storage(settings: Settings) -> StorageBackend:
    """The storage that ``settings.effective_storage_url`` names."""
    url = settings.effective_storage_url
    parsed = urlparse(url)
    if parsed.scheme == "s3":
        try:
            import boto3
        except ImportError as exc:
            raise ValueError(
                f"ATCBIAS_STORAGE_URL {url!r} needs boto3: install the product with its [s3] extra"
            ) from exc
        if not parsed.netloc:
            raise ValueError(f"ATCBIAS_STORAGE_URL {url!r} names no bucket (s3://bucket/prefix)")
        client = boto3.client(
            "s3",
            endpoint_url=settings.s3_endpoint_url or None,
            region_name=settings.s3_region or None,
            aws_access_key_id=settings.s3_access_key_id or None,
            aws_secret_access_key=settings.s3_secret_access_key or None,
        )
        return S3Storage(parsed.netloc, parsed.path, client)
    if parsed.scheme == "file":
        return LocalStorage(Path(parsed.path))
    if parsed.scheme:
        raise ValueError(f"ATCBIAS_STORAGE_URL {url!r}: use a directory, file:///dir or s3://bucket/prefix")
    return LocalStorage(Path(url))

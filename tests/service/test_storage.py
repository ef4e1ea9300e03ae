"""Storage backends: a local directory and S3 (boto3 against moto's in-process S3), one behaviour."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from atcbias.settings import Settings
from atcbias.storage import LocalStorage, S3Storage, StorageError, check_key, open_storage


@pytest.fixture(params=["local", "s3"])
def storage(request, tmp_path):
    if request.param == "local":
        yield LocalStorage(tmp_path / "store")
        return
    import boto3
    from moto import mock_aws

    os.environ.setdefault("AWS_ACCESS_KEY_ID", "testing")
    os.environ.setdefault("AWS_SECRET_ACCESS_KEY", "testing")
    with mock_aws():
        client = boto3.client("s3", region_name="us-east-1")
        client.create_bucket(Bucket="atc")
        yield S3Storage("atc", "deploy/one", client)


def test_write_read_delete(storage, tmp_path):
    payload = os.urandom(3 * 1024 * 1024 + 17)
    with storage.writer("recordings/r1/files/radar.csv") as fh:
        for i in range(0, len(payload), 1 << 20):
            fh.write(payload[i : i + (1 << 20)])
    assert storage.exists("recordings/r1/files/radar.csv")
    assert storage.size("recordings/r1/files/radar.csv") == len(payload)
    pieces = list(storage.read_chunks("recordings/r1/files/radar.csv", 1 << 20))
    assert b"".join(pieces) == payload and max(len(p) for p in pieces) <= 1 << 20
    local = storage.local_path("recordings/r1/files/radar.csv", tmp_path / "cache")
    assert local.read_bytes() == payload

    src = tmp_path / "sensors.json"
    src.write_bytes(b'{"sensors": []}')
    assert storage.put_file("recordings/r1/sensors.json", src, move=True) == 15
    assert not src.exists()
    assert b"".join(storage.read_chunks("recordings/r1/sensors.json")) == b'{"sensors": []}'

    storage.put_file("recordings/r2/sensors.json", local)
    assert storage.delete_prefix("recordings/r1") == 2
    assert not storage.exists("recordings/r1/sensors.json")
    assert storage.exists("recordings/r2/sensors.json")
    assert storage.delete_prefix("recordings/none") == 0
    with pytest.raises(StorageError):
        list(storage.read_chunks("recordings/r1/sensors.json"))
    with pytest.raises(StorageError):
        storage.size("recordings/r1/sensors.json")
    storage.check()


def test_a_failed_write_leaves_nothing(storage):
    with pytest.raises(RuntimeError):
        with storage.writer("jobs/j/report.json") as fh:
            fh.write(b"half")
            raise RuntimeError("writer died")
    assert not storage.exists("jobs/j/report.json")


@pytest.mark.parametrize("key", ["", "/abs", "a/../b", "a//b", "a/./b", "sp ace", "a\\b"])
def test_keys_are_checked(key):
    with pytest.raises(ValueError):
        check_key(key)


def test_open_storage_from_settings(tmp_path):
    local = open_storage(Settings(_env_file=None, data_dir=tmp_path))
    assert isinstance(local, LocalStorage) and local.root == (tmp_path / "storage").resolve()
    assert open_storage(Settings(_env_file=None, storage_url=f"file://{tmp_path}/x")).root == Path(f"{tmp_path}/x")
    s3 = open_storage(
        Settings(
            _env_file=None,
            storage_url="s3://bucket/some/prefix/",
            s3_region="eu-west-1",
            s3_endpoint_url="http://127.0.0.1:9000",
            s3_access_key_id="a",
            s3_secret_access_key="b",
        )
    )
    assert isinstance(s3, S3Storage) and (s3.bucket, s3.prefix) == ("bucket", "some/prefix")
    assert s3.client.meta.endpoint_url == "http://127.0.0.1:9000"
    with pytest.raises(ValueError):
        open_storage(Settings(_env_file=None, storage_url="ftp://host/x"))
    with pytest.raises(ValueError):
        open_storage(Settings(_env_file=None, storage_url="s3:///nobucket"))

"""Files beside the lake's tables (checkpoints): under the warehouse's files root, a folder or an S3 prefix."""
from __future__ import annotations

from pathlib import Path

from warehouse.location import LakeLocation, S3Settings


def _url(location: LakeLocation, relative: str) -> str:
    return location.files + relative.lstrip("/")


def _s3(location: LakeLocation):
    import s3fs

    return s3fs.S3FileSystem(**S3Settings.from_env().fsspec_options())


def write_file(location: LakeLocation, relative: str, data: bytes) -> str:
    """Write `data` under the files root (atomically on a local disk); returns where it went."""
    url = _url(location, relative)
    if location.is_local:
        dest = Path(url)
        dest.parent.mkdir(parents=True, exist_ok=True)
        tmp = dest.with_name(dest.name + ".tmp")
        tmp.write_bytes(data)
        tmp.replace(dest)
    else:
        _s3(location).pipe_file(url, data)  # an S3 PUT replaces the object whole
    return url


def read_file(location: LakeLocation, relative: str) -> bytes:
    """The bytes of a file under the files root; FileNotFoundError names it when absent."""
    url = _url(location, relative)
    if location.is_local:
        return Path(url).read_bytes()
    return _s3(location).cat_file(url)

"""The library manifest (``manifest.json``): build settings, and the sha256 of every object file.

:func:`write_manifest` records what :mod:`sbgrasp.assets.build` made; :func:`verify_manifest`
checks a library against it (the shipped-library test in ``tests/test_catalogue.py``).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from sbgrasp.catalogue import MANIFEST_FILE, META_FILE

#: the files of one object folder, as listed in the manifest
FILES = ("visual.obj", "collision.obj", "model.urdf", META_FILE)


def sha256_file(path: Path) -> str:
    """Hex sha256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def file_checksums(folder: Path) -> dict:
    """sha256 of each of :data:`FILES` present in an object folder."""
    return {f: sha256_file(folder / f) for f in FILES if (folder / f).is_file()}


def write_manifest(root: Path, entries: list[dict], header: dict, info: dict) -> dict:
    """Write ``root/manifest.json`` and return it: ``header`` (the build settings), ``info`` (the
    build run) and one record per entry (in order) whose folder holds a ``meta.json``, with the
    checksums of its files."""
    objects = []
    for entry in entries:
        folder = root / entry["name"]
        if not (folder / META_FILE).is_file():
            continue
        rec = dict(entry)
        rec["files"] = file_checksums(folder)
        objects.append(rec)
    total_bytes = sum((root / o["name"] / f).stat().st_size for o in objects for f in o["files"])
    manifest = dict(header, build=info, n_objects=len(objects), library_bytes=total_bytes, objects=objects)
    (root / MANIFEST_FILE).write_text(json.dumps(manifest, indent=1) + "\n")
    return manifest


def verify_manifest(root: Path | None = None) -> list[str]:
    """Problems found (checksum mismatch, missing file); empty list when the library matches its manifest."""
    from sbgrasp.paths import objects_dir

    root = Path(root) if root is not None else objects_dir()
    manifest = json.loads((root / MANIFEST_FILE).read_text())
    problems = []
    for o in manifest["objects"]:
        for f, sha in o["files"].items():
            p = root / o["name"] / f
            if not p.is_file():
                problems.append(f"missing {p}")
            elif sha256_file(p) != sha:
                problems.append(f"checksum mismatch {p}")
    return problems

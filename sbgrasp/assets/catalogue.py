"""Moved to :mod:`sbgrasp.catalogue` (the catalogue sits below the simulator, the asset tools above it).

A compatibility alias for the imports that still name ``sbgrasp.assets.catalogue``; new code
imports :mod:`sbgrasp.catalogue`. To be deleted once nothing imports it.
"""

from sbgrasp.catalogue import (  # noqa: F401
    MANIFEST_FILE,
    META_FILE,
    SCALE_CLASSES,
    SPLITS,
    Catalogue,
    ObjectInfo,
    StablePose,
    UnknownObjectError,
    clear_cache,
    load_catalogue,
    read_library,
    read_manifest,
)

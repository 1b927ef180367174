"""The import report: what an IFC import found, made and could not make (JSON-ready)."""

from __future__ import annotations

from collections import Counter

import numpy as np

from .model import BimModel


def import_report(model: BimModel, objects_created: int, objects_updated: int = 0, meshes: int = 0,
                  false_origin=(0.0, 0.0, 0.0), stale_objects=(), notes=(), timings_s=None) -> dict:
    """Counts and lists; every body product is either an object or a failure with its reason."""
    return {
        "file": str(model.path),
        "schema": model.schema,
        "products_with_body": model.n_with_representation,
        "products_triangulated": len(model.meshes),
        "objects_created": objects_created,
        "objects_updated": objects_updated,
        "meshes": meshes,
        "materials": len(model.materials),
        "failures": list(model.failures),
        "without_body": {"count": len(model.without_body),
                         "by_class": dict(Counter(p["ifc_class"] for p in model.without_body)),
                         "products": list(model.without_body)},
        "repaired_attributes": dict(model.repaired_attributes),
        "storeys": [{"name": n, "elevation_m": e} for n, e in model.storeys],
        "false_origin_m": [float(v) for v in np.asarray(false_origin, dtype=np.float64)],
        "georef": model.georef,
        "stale_objects": list(stale_objects),
        "notes": list(notes),
        "timings_s": timings_s if timings_s is not None else dict(model.timings_s),
    }

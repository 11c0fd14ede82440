"""Check an archive against ``schemas/archive.schema.json``.

The schema describes the HDF5 layout through a JSON view of the file made by
:func:`describe`: a group is ``{"kind": "group", "attrs": {...}, "members": {...}}``, a
dataset ``{"kind": "dataset", "shape": [...], "dtype": "float64", "attrs": {...}}``
(dataset values are not included; attributes are).
"""

from __future__ import annotations

import os
from typing import Any

import h5py
import numpy as np

from ..errors import ArchiveError
from . import archive as arc
from .session import load_schema, schema_errors


def _attr(v: Any) -> Any:
    if isinstance(v, bytes):
        return v.decode("utf-8", "replace")
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    return v


def describe(node: h5py.Group | h5py.Dataset, /) -> dict[str, Any]:
    """The JSON view of an HDF5 group or dataset (structure and attributes, no data)."""
    attrs = {k: _attr(v) for k, v in node.attrs.items()}
    if isinstance(node, h5py.Dataset):
        return {"kind": "dataset", "shape": list(node.shape), "dtype": str(node.dtype),
                "attrs": attrs}
    return {"kind": "group", "attrs": attrs, "members": {k: describe(v) for k, v in node.items()}}


def validate_archive(path: str | os.PathLike, /) -> None:
    """Validate an archive's layout.

    Raises
    ------
    ArchiveError
        Naming the first offending HDF5 path and what the schema expected.
    """
    with arc.open_read(path) as f:
        doc = describe(f)
    errors = schema_errors(doc, load_schema("archive.schema.json"))
    if errors:
        fld, msg = errors[0]
        h5path = "/" + "/".join(p for p in fld.split(".") if p not in ("members",)
                                and p != "(root)")
        more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
        raise ArchiveError(f"layout does not match archive.schema.json: {msg}{more}",
                           file=str(path), field=h5path)


__all__ = ["describe", "validate_archive"]

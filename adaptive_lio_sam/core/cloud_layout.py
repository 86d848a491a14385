"""Point layouts of PointCloud2 messages as numpy structured dtypes (no ROS import).

``sensor_msgs/PointCloud2`` describes each point by a list of fields (name, offset, datatype,
count). This module maps that description to a numpy dtype and back, so that a cloud's bytes
are viewed as a structured array without copying. It works on anything shaped like a PointField
(rclpy messages, rosbags messages, plain tuples), so the ROS nodes, the bag tools and the
synthetic bag writer share it.
"""
from __future__ import annotations

from collections.abc import Iterable
from functools import lru_cache
from typing import Any, NamedTuple

import numpy as np

__all__ = [
    "INT8", "UINT8", "INT16", "UINT16", "INT32", "UINT32", "FLOAT32", "FLOAT64",
    "FieldSpec",
    "dtype_from_fields",
    "fields_from_dtype",
    "structured_view",
    "VELODYNE_DTYPE",
    "OUSTER_DTYPE",
    "XYZI_DTYPE",
    "XYZ_DTYPE",
    "CloudLayoutError",
]

# sensor_msgs/PointField datatype constants
INT8, UINT8, INT16, UINT16, INT32, UINT32, FLOAT32, FLOAT64 = range(1, 9)

_NUMPY_OF = {
    INT8: np.dtype("i1"), UINT8: np.dtype("u1"), INT16: np.dtype("i2"), UINT16: np.dtype("u2"),
    INT32: np.dtype("i4"), UINT32: np.dtype("u4"), FLOAT32: np.dtype("f4"), FLOAT64: np.dtype("f8"),
}
_CODE_OF = {v: k for k, v in _NUMPY_OF.items()}


class CloudLayoutError(ValueError):
    """A PointCloud2's fields or data do not describe a readable cloud."""


class FieldSpec(NamedTuple):
    name: str
    offset: int
    datatype: int
    count: int = 1


def dtype_from_fields(fields: Iterable[Any], point_step: int, *, big_endian: bool = False) -> np.dtype:
    """Structured dtype for PointField-like objects (``.name .offset .datatype .count``)."""
    # every cloud of a stream has the same layout: building a structured dtype costs ~0.3 ms
    key = tuple((f.name, int(f.offset), int(f.datatype), int(getattr(f, "count", 1) or 1))
                for f in fields)
    return _dtype_from_layout(key, int(point_step), bool(big_endian))


@lru_cache(maxsize=64)
def _dtype_from_layout(fields: tuple[tuple[str, int, int, int], ...], point_step: int,
                       big_endian: bool) -> np.dtype:
    names, formats, offsets = [], [], []
    order = ">" if big_endian else "<"
    for name, offset, datatype, count in fields:
        if datatype not in _NUMPY_OF:
            raise CloudLayoutError(f"field {name!r} has unknown PointField datatype {datatype}")
        base = _NUMPY_OF[datatype].newbyteorder(order)
        if name in names:
            continue  # some drivers repeat a field; the first one wins, like PCL
        names.append(name)
        formats.append(base if count == 1 else (base, (count,)))
        offsets.append(offset)
    end = max((o + np.dtype(fm).itemsize for o, fm in zip(offsets, formats, strict=True)), default=0)
    if end > point_step:
        raise CloudLayoutError(f"fields end at byte {end} but point_step is {point_step}")
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": point_step})


def fields_from_dtype(dtype: np.dtype) -> list[FieldSpec]:
    """PointField descriptions of a structured dtype (sub-arrays become ``count``)."""
    out = []
    for name in dtype.names:
        sub, offset = dtype.fields[name][:2]
        count = 1
        if sub.subdtype is not None:
            sub, shape = sub.subdtype
            count = int(np.prod(shape))
        code = _CODE_OF.get(sub.newbyteorder("<"))
        if code is None:
            raise CloudLayoutError(f"field {name!r}: numpy type {sub} has no PointField datatype")
        out.append(FieldSpec(name, int(offset), code, count))
    return out


def structured_view(data: Any, dtype: np.dtype, n_points: int) -> np.ndarray:
    """Zero-copy structured array over a PointCloud2's ``data`` (bytes, array or memoryview)."""
    buf = np.frombuffer(data, dtype=np.uint8) if not isinstance(data, np.ndarray) else data.view(np.uint8)
    need = n_points * dtype.itemsize
    if buf.size < need:
        raise CloudLayoutError(
            f"cloud data has {buf.size} bytes, but {n_points} points of {dtype.itemsize} bytes "
            f"need {need}: the message is truncated")
    return buf[:need].view(dtype)


def _packed(spec: list[tuple[str, str, int]], itemsize: int) -> np.dtype:
    return np.dtype({"names": [s[0] for s in spec], "formats": [s[1] for s in spec],
                     "offsets": [s[2] for s in spec], "itemsize": itemsize})


# The Velodyne ROS driver's layout (velodyne_pointcloud, as in the LIO-SAM park bag):
# time is seconds since the header stamp, point_step 22.
VELODYNE_DTYPE = _packed(
    [("x", "<f4", 0), ("y", "<f4", 4), ("z", "<f4", 8), ("intensity", "<f4", 12),
     ("ring", "<u2", 16), ("time", "<f4", 18)], 22)

# The Ouster ROS driver's layout (ouster-ros >= 0.10; older drivers have a uint8 ring):
# t is nanoseconds since the header stamp, point_step 48.
OUSTER_DTYPE = _packed(
    [("x", "<f4", 0), ("y", "<f4", 4), ("z", "<f4", 8), ("intensity", "<f4", 16),
     ("t", "<u4", 20), ("reflectivity", "<u2", 24), ("ring", "<u2", 26),
     ("ambient", "<u2", 28), ("range", "<u4", 32)], 48)

XYZI_DTYPE = _packed([("x", "<f4", 0), ("y", "<f4", 4), ("z", "<f4", 8), ("intensity", "<f4", 12)], 16)
XYZ_DTYPE = _packed([("x", "<f4", 0), ("y", "<f4", 4), ("z", "<f4", 8)], 12)

"""The initializers of an ONNX file, read with NumPy alone (no ``onnx`` package, no torch).

A shipped model's torch weights file holds its large tensors only once, in the ONNX file beside
it (:func:`kdfvote.weights.slim_weights`); this reads them back. It understands what kdfvote's
exports hold: ``ModelProto.graph.initializer`` tensors with ``raw_data`` (float32, float16,
int8, int32, int64), little-endian as ONNX stores them.
"""

from __future__ import annotations

import os

import numpy as np

__all__ = ["read_initializers"]

#: ONNX TensorProto.DataType -> NumPy dtype (little-endian).
_DTYPES = {1: "<f4", 3: "i1", 6: "<i4", 7: "<i8", 10: "<f2", 11: "<f8"}


def _varint(buf: memoryview, i: int) -> tuple[int, int]:
    shift = value = 0
    while True:
        b = buf[i]
        i += 1
        value |= (b & 0x7F) << shift
        if not b & 0x80:
            return value, i
        shift += 7
        if shift > 63:
            raise ValueError("a varint longer than 64 bits")


def _fields(buf: memoryview):
    """``(field number, wire type, value)`` of one protobuf message: ints for varints, views
    for length-delimited fields and fixed-width ones."""
    i, n = 0, len(buf)
    while i < n:
        key, i = _varint(buf, i)
        field, wire = key >> 3, key & 7
        if wire == 0:
            value, i = _varint(buf, i)
            yield field, wire, value
        elif wire == 2:
            size, i = _varint(buf, i)
            if i + size > n:
                raise ValueError("a field runs past the end of its message")
            yield field, wire, buf[i : i + size]
            i += size
        elif wire in (1, 5):
            width = 8 if wire == 1 else 4
            yield field, wire, buf[i : i + width]
            i += width
        else:
            raise ValueError(f"unsupported protobuf wire type {wire}")


def _tensor(buf: memoryview) -> tuple[str, np.ndarray]:
    dims: list[int] = []
    dtype = name = raw = None
    for field, wire, value in _fields(buf):
        if field == 1:  # dims: repeated int64, packed or not
            if wire == 2:
                j = 0
                while j < len(value):
                    d, j = _varint(value, j)
                    dims.append(d)
            else:
                dims.append(int(value))
        elif field == 2:
            dtype = int(value)
        elif field == 8:
            name = bytes(value).decode()
        elif field == 9:
            raw = value
    if name is None or dtype not in _DTYPES or raw is None:
        raise ValueError(f"initializer {name!r}: not a raw_data tensor of a known type ({dtype})")
    arr = np.frombuffer(raw, dtype=np.dtype(_DTYPES[dtype])).reshape(dims)
    return name, arr.astype(arr.dtype.newbyteorder("="))


def read_initializers(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Every initializer of the ONNX model at ``path``, by name.

    Raises:
        FileNotFoundError: no such file. ValueError: naming it, when it is not a readable ONNX
        model of this kind.
    """
    path = os.fspath(path)
    with open(path, "rb") as f:
        data = memoryview(f.read())
    try:
        graph = next((v for field, w, v in _fields(data) if field == 7 and w == 2), None)
        if graph is None:
            raise ValueError("no graph")
        return dict(_tensor(v) for field, w, v in _fields(graph) if field == 5 and w == 2)
    except (ValueError, IndexError) as e:
        raise ValueError(f"path: {path} is not a readable ONNX model ({e})") from e

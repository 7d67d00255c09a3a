"""Decode point clouds from the wire: raw float32 bytes, JSON lists, .npy, PLY, PCD.

Every decoder returns xyz as an (N, 3) little-endian float32 array (the wire
contract's dtype, so all input forms give bit-identical plans) and raises
``InvalidArgument`` naming the request field for anything it cannot read. None
of these look at the values (NaN, workspace): that is the pipeline's job.

Supported files: PLY ``ascii`` / ``binary_little_endian`` / ``binary_big_endian``
with a ``vertex`` element holding ``x y z`` (optional ``red green blue``);
PCD ``DATA ascii`` / ``DATA binary`` with fields ``x y z`` (optional packed
``rgb``/``rgba``). ``binary_compressed`` PCD is not supported.
"""

from __future__ import annotations

import io
import re
from dataclasses import dataclass

import numpy as np

from service.core.errors import InvalidArgument, ResourceExhausted

POINT_BYTES = 12  # 3 x float32
NPY_MAGIC = b"\x93NUMPY"


@dataclass(frozen=True)
class DecodedCloud:
    points: np.ndarray  # (N, 3) float32
    rgb: np.ndarray | None = None  # (N, 3) uint8


def points_from_bytes(data: bytes, field: str = "cloud.points") -> np.ndarray:
    """3*N little-endian float32 values -> (N, 3) float32."""
    if len(data) == 0:
        raise InvalidArgument(field, "the cloud is empty (0 bytes)")
    if len(data) % POINT_BYTES:
        raise InvalidArgument(
            field, f"{len(data)} bytes is not a multiple of {POINT_BYTES} (x, y, z as little-endian float32 per point)"
        )
    return np.frombuffer(data, dtype="<f4").reshape(-1, 3)


def rgb_from_bytes(data: bytes, count: int, field: str = "cloud.rgb") -> np.ndarray | None:
    """3*N uint8 values -> (N, 3) uint8; empty means no colour."""
    if len(data) == 0:
        return None
    if len(data) != 3 * count:
        raise InvalidArgument(field, f"{len(data)} bytes, expected 3 per point = {3 * count} for {count} points")
    return np.frombuffer(data, dtype=np.uint8).reshape(-1, 3)


def points_from_list(rows: list, max_points: int, field: str = "cloud.points") -> np.ndarray:
    """[[x, y, z], ...] -> (N, 3) float32 (values rounded to float32, as on the wire)."""
    if len(rows) == 0:
        raise InvalidArgument(field, "the cloud is empty (0 points)")
    if len(rows) > max_points:
        raise ResourceExhausted(
            field,
            f"{len(rows)} points as JSON lists is more than the limit of {max_points}; "
            "send base64 float32 or a binary body",
        )
    try:
        array = np.asarray(rows, dtype=np.float64)
    except (ValueError, TypeError):
        raise InvalidArgument(field, "must be a list of [x, y, z] number triples") from None
    if array.ndim != 2 or array.shape[1] != 3:
        raise InvalidArgument(field, f"must be a list of [x, y, z] number triples, got shape {list(array.shape)}")
    return array.astype("<f4")


def _as_xyz(array: np.ndarray, field: str, what: str) -> np.ndarray:
    if array.ndim != 2 or array.shape[1] != 3:
        raise InvalidArgument(field, f"{what} must hold an (N, 3) array of x, y, z, got shape {list(array.shape)}")
    if not (np.issubdtype(array.dtype, np.floating) or np.issubdtype(array.dtype, np.integer)):
        raise InvalidArgument(field, f"{what} must hold numbers, got dtype {array.dtype}")
    if len(array) == 0:
        raise InvalidArgument(field, f"{what} is empty (0 points)")
    return np.ascontiguousarray(array, dtype="<f4")


def points_from_npy(data: bytes, field: str = "body") -> np.ndarray:
    """.npy bytes of an (N, 3) float (or integer) array -> (N, 3) float32. No pickles."""
    if not data.startswith(NPY_MAGIC):
        raise InvalidArgument(field, "not a .npy file (missing the \\x93NUMPY magic)")
    try:
        array = np.load(io.BytesIO(data), allow_pickle=False)
    except Exception as exc:  # numpy raises ValueError / OSError / EOFError on bad files
        raise InvalidArgument(field, f"cannot read .npy: {exc}") from None
    return _as_xyz(array, field, ".npy")


# PLY -------------------------------------------------------------------------------
_PLY_TYPES = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
}


@dataclass
class _PlyElement:
    name: str
    count: int
    properties: list[tuple[str, str]]  # (name, numpy type code); list properties are rejected
    has_list: bool = False


def _split_header(
    data: bytes, end_marker: bytes, field: str, what: str, max_header: int = 65536
) -> tuple[list[str], int]:
    end = data.find(end_marker, 0, max_header)
    if end < 0:
        raise InvalidArgument(
            field, f"{what} header: no {end_marker.decode().strip()!r} line in the first {max_header} bytes"
        )
    body_start = end + len(end_marker)
    # Accept \r\n line ends.
    if data[body_start : body_start + 1] == b"\n":
        body_start += 1
    try:
        header = data[:end].decode("ascii")
    except UnicodeDecodeError:
        raise InvalidArgument(field, f"{what} header is not ASCII text") from None
    return [line.strip() for line in header.splitlines()], body_start


def read_ply(data: bytes, field: str = "body") -> DecodedCloud:
    if not data.startswith(b"ply"):
        raise InvalidArgument(field, "not a PLY file (must start with 'ply')")
    lines, body_start = _split_header(data, b"end_header\n", field, "PLY")
    fmt = None
    elements: list[_PlyElement] = []
    for number, line in enumerate(lines[1:], start=2):
        parts = line.split()
        if not parts or parts[0] in ("comment", "obj_info"):
            continue
        try:
            if parts[0] == "format":
                fmt = parts[1]
            elif parts[0] == "element":
                elements.append(_PlyElement(parts[1], int(parts[2]), []))
            elif parts[0] == "property":
                if not elements:
                    raise ValueError("property before any element")
                if parts[1] == "list":
                    elements[-1].has_list = True
                    elements[-1].properties.append((parts[4], "list"))
                else:
                    elements[-1].properties.append((parts[2], _PLY_TYPES[parts[1]]))
            else:
                raise ValueError(f"unknown keyword {parts[0]!r}")
        except (IndexError, KeyError, ValueError) as exc:
            raise InvalidArgument(field, f"PLY header line {number} {line!r}: {exc}") from None
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise InvalidArgument(
            field, f"PLY format {fmt!r} not supported (ascii, binary_little_endian, binary_big_endian)"
        )
    vertex_index = next((i for i, e in enumerate(elements) if e.name == "vertex"), None)
    if vertex_index is None:
        raise InvalidArgument(field, "PLY header has no 'element vertex'")
    vertex = elements[vertex_index]
    names = [name for name, _ in vertex.properties]
    if vertex.has_list or not {"x", "y", "z"} <= set(names):
        raise InvalidArgument(field, f"PLY vertex element must have scalar properties x, y, z; has {names}")
    if vertex.count == 0:
        raise InvalidArgument(field, "PLY file has 0 vertices")

    body = data[body_start:]
    if fmt == "ascii":
        text_lines = body.decode("ascii", errors="replace").split("\n")
        skip = sum(e.count for e in elements[:vertex_index])
        rows = text_lines[skip : skip + vertex.count]
        if len(rows) < vertex.count:
            raise InvalidArgument(field, f"PLY body has {len(rows)} vertex lines, header says {vertex.count}")
        try:
            table = np.loadtxt(rows, dtype=np.float64, ndmin=2)
        except ValueError as exc:
            raise InvalidArgument(field, f"PLY ascii vertex data: {exc}") from None
        if table.shape[0] != vertex.count:
            raise InvalidArgument(field, f"PLY body has {table.shape[0]} vertex lines, header says {vertex.count}")
        if table.shape[1] < len(names):
            raise InvalidArgument(field, f"PLY vertex lines have {table.shape[1]} values, header says {len(names)}")
        column: dict[str, np.ndarray] = {name: table[:, i] for i, name in enumerate(names)}
    else:
        endian = "<" if fmt == "binary_little_endian" else ">"
        offset = 0
        for element in elements[:vertex_index]:
            if element.has_list:
                raise InvalidArgument(
                    field, f"PLY element {element.name!r} with list properties before 'vertex' is not supported"
                )
            offset += element.count * int(sum(np.dtype(t).itemsize for _, t in element.properties))
        dtype = np.dtype([(name, endian + code) for name, code in vertex.properties])
        need = offset + vertex.count * dtype.itemsize
        if len(body) < need:
            raise InvalidArgument(field, f"PLY binary body is {len(body)} bytes, header needs at least {need}")
        records = np.frombuffer(body, dtype=dtype, count=vertex.count, offset=offset)
        column = {name: records[name] for name, _ in vertex.properties}
    points = np.column_stack([column["x"], column["y"], column["z"]]).astype("<f4")
    rgb = None
    if {"red", "green", "blue"} <= set(names):
        rgb = np.column_stack([column["red"], column["green"], column["blue"]]).astype(np.uint8)
    return DecodedCloud(points, rgb)


# PCD -------------------------------------------------------------------------------
def read_pcd(data: bytes, field: str = "body") -> DecodedCloud:
    match = re.search(rb"(?m)^DATA[ \t]+[^\n]*(\n|$)", data[:65536])
    if match is None:
        raise InvalidArgument(field, "not a PCD file (no 'DATA' header line in the first 65536 bytes)")
    try:
        header_lines = data[: match.end()].decode("ascii").splitlines()
    except UnicodeDecodeError:
        raise InvalidArgument(field, "PCD header is not ASCII text") from None
    header: dict[str, list[str]] = {}
    for line in header_lines:
        parts = line.strip().split()
        if parts and not parts[0].startswith("#"):
            header[parts[0].upper()] = parts[1:]
    body = data[match.end() :]
    try:
        names = header["FIELDS"]
        sizes = [int(v) for v in header.get("SIZE", ["4"] * len(names))]
        types = header.get("TYPE", ["F"] * len(names))
        counts = [int(v) for v in header.get("COUNT", ["1"] * len(names))]
        if "POINTS" in header:
            n = int(header["POINTS"][0])
        else:
            n = int(header["WIDTH"][0]) * int(header.get("HEIGHT", ["1"])[0])
        mode = header["DATA"][0].lower()
    except (KeyError, IndexError, ValueError) as exc:
        raise InvalidArgument(field, f"PCD header: missing or bad {exc}") from None
    if not (len(names) == len(sizes) == len(types) == len(counts)):
        raise InvalidArgument(field, "PCD header: FIELDS, SIZE, TYPE and COUNT differ in length")
    if not {"x", "y", "z"} <= set(names):
        raise InvalidArgument(field, f"PCD fields must include x, y, z; has {names}")
    if n == 0:
        raise InvalidArgument(field, "PCD file has 0 points")
    codes = {"F": "f", "U": "u", "I": "i"}
    try:
        dtype = np.dtype(
            [
                (name, f"<{codes[t.upper()]}{s}", (c,)) if c > 1 else (name, f"<{codes[t.upper()]}{s}")
                for name, s, t, c in zip(names, sizes, types, counts)
            ]
        )
    except (KeyError, TypeError) as exc:
        raise InvalidArgument(field, f"PCD header: bad TYPE/SIZE {exc}") from None
    if mode == "ascii":
        rows = body.decode("ascii", errors="replace").split("\n")
        rows = [r for r in rows if r.strip()][:n]
        if len(rows) < n:
            raise InvalidArgument(field, f"PCD body has {len(rows)} point lines, header says {n}")
        try:
            table = np.loadtxt(rows, dtype=np.float64, ndmin=2)
        except ValueError as exc:
            raise InvalidArgument(field, f"PCD ascii data: {exc}") from None
        if table.shape[0] != n:
            raise InvalidArgument(field, f"PCD body has {table.shape[0]} point lines, header says {n}")
        if table.shape[1] != sum(counts):
            raise InvalidArgument(field, f"PCD lines have {table.shape[1]} values, header says {sum(counts)}")
        starts = np.cumsum([0] + counts[:-1])
        column: dict[str, np.ndarray] = {name: table[:, start] for name, start in zip(names, starts)}
        if "rgb" in column or "rgba" in column:
            key = "rgb" if "rgb" in column else "rgba"
            i = names.index(key)
            packed = table[:, starts[i]]
            # ascii rgb is the float bit pattern (PCL) when TYPE F, else the integer
            column[key] = packed.astype("<f4").view("<u4") if types[i].upper() == "F" else packed.astype("<u4")
    elif mode == "binary":
        need = n * dtype.itemsize
        if len(body) < need:
            raise InvalidArgument(
                field, f"PCD binary body is {len(body)} bytes, header needs {need} ({n} points x {dtype.itemsize})"
            )
        records = np.frombuffer(body, dtype=dtype, count=n)
        column = {name: records[name] for name in records.dtype.names or ()}
    else:
        raise InvalidArgument(field, f"PCD DATA {mode!r} not supported (ascii, binary)")
    points = np.column_stack([column["x"], column["y"], column["z"]]).astype("<f4")
    rgb = None
    for key in ("rgb", "rgba"):
        if key in names:
            raw = np.asarray(column[key])
            # PCL packs rgb into the bits of a float32: reinterpret, do not convert
            bits = (raw.view(np.uint32) if raw.dtype.kind == "f" else raw.astype(np.uint32)).reshape(-1)
            rgb = np.column_stack([(bits >> 16) & 255, (bits >> 8) & 255, bits & 255]).astype(np.uint8)
            break
    return DecodedCloud(points, rgb)


# Dispatch --------------------------------------------------------------------------
CONTENT_TYPES = {
    "application/octet-stream": "npy",
    "application/x-npy": "npy",
    "application/x-ply": "ply",
    "application/ply": "ply",
    "application/x-pcd": "pcd",
    "application/pcd": "pcd",
}


def sniff_format(data: bytes, content_type: str | None = None, filename: str | None = None) -> str:
    """ "npy", "ply" or "pcd": from the magic bytes, then the content type, then the file name."""
    if data.startswith(NPY_MAGIC):
        return "npy"
    if data.startswith(b"ply"):
        return "ply"
    head = data[:512].lstrip()
    if head.startswith((b"# .PCD", b"#.PCD", b"VERSION", b"FIELDS")):
        return "pcd"
    base = (content_type or "").split(";")[0].strip().lower()
    if base in CONTENT_TYPES and base != "application/octet-stream":
        return CONTENT_TYPES[base]
    suffix = (filename or "").rsplit(".", 1)[-1].lower()
    if suffix in ("npy", "ply", "pcd"):
        return suffix
    return "npy"


def decode_file(
    data: bytes, *, content_type: str | None = None, filename: str | None = None, field: str = "body"
) -> DecodedCloud:
    """Decode a .npy, PLY or PCD upload (format from the bytes, type and name)."""
    if len(data) == 0:
        raise InvalidArgument(field, "the upload is empty (0 bytes)")
    fmt = sniff_format(data, content_type, filename)
    if fmt == "ply":
        return read_ply(data, field)
    if fmt == "pcd":
        return read_pcd(data, field)
    return DecodedCloud(points_from_npy(data, field))


def write_ply(points: np.ndarray, binary: bool = True) -> bytes:
    """(N, 3) -> PLY bytes (for tests and clients)."""
    points = np.asarray(points, dtype="<f4")
    fmt = "binary_little_endian" if binary else "ascii"
    header = (
        f"ply\nformat {fmt} 1.0\nelement vertex {len(points)}\n"
        "property float x\nproperty float y\nproperty float z\nend_header\n"
    )
    if binary:
        return header.encode() + points.tobytes()
    return header.encode() + "".join(f"{x!r} {y!r} {z!r}\n" for x, y, z in points.astype(float).tolist()).encode()


def write_pcd(points: np.ndarray, binary: bool = True) -> bytes:
    """(N, 3) -> PCD v0.7 bytes (for tests and clients)."""
    points = np.asarray(points, dtype="<f4")
    n = len(points)
    header = (
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n"
        f"WIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {'binary' if binary else 'ascii'}\n"
    )
    if binary:
        return header.encode() + points.tobytes()
    return header.encode() + "".join(f"{x!r} {y!r} {z!r}\n" for x, y, z in points.astype(float).tolist()).encode()

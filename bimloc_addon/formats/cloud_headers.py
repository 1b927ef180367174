"""PLY and PCD headers parsed and checked in Python before a native reader (open3d) sees the bytes.

Checked: the magic and format line, every header line's syntax, element/field counts (non-negative
integers), property and field types, repeated or missing names (x, y, z; normals all three or none),
and that the body holds the data the header announces (binary: bytes; ascii: lines). A file that passes
cannot make the reader allocate more than its size justifies or read past its end.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from ..errors import InputError

MAX_HEADER_BYTES = 1 << 16
PLY_TYPES = {
    "char": 1,
    "uchar": 1,
    "short": 2,
    "ushort": 2,
    "int": 4,
    "uint": 4,
    "float": 4,
    "double": 8,
    "int8": 1,
    "uint8": 1,
    "int16": 2,
    "uint16": 2,
    "int32": 4,
    "uint32": 4,
    "float32": 4,
    "float64": 8,
}
PLY_FORMATS = ("ascii", "binary_little_endian", "binary_big_endian")
_FLOAT_TYPES = {"float", "double", "float32", "float64"}
_NORMALS = {"ply": ("nx", "ny", "nz"), "pcd": ("normal_x", "normal_y", "normal_z")}
_COLOURS = ("red", "green", "blue")


@dataclass
class PlyElement:
    name: str
    count: int
    properties: list[tuple[str, str]] = field(default_factory=list)  # (name, type)
    lists: list[tuple[str, str, str]] = field(default_factory=list)  # (name, count type, item type)
    order: list[str] = field(default_factory=list)  # every property name in the header's order

    @property
    def row_bytes(self) -> int:
        """Bytes per row of the fixed-size properties (a list adds at least its count's bytes)."""
        return sum(PLY_TYPES[t] for _, t in self.properties) + sum(PLY_TYPES[c] for _, c, _ in self.lists)


@dataclass
class PlyHeader:
    format: str
    elements: list[PlyElement]
    body_start: int  # byte offset of the data


def _read_head(path: Path, magic_end: bytes, what: str) -> tuple[bytes, int]:
    with path.open("rb") as fh:
        head = fh.read(MAX_HEADER_BYTES)
    end = head.find(magic_end)
    if end < 0:
        raise InputError(
            f"{path}: {what} header has no '{magic_end.decode().strip()}' line "
            f"within its first {MAX_HEADER_BYTES // 1024} KiB"
        )
    return head, end


def _decode_header(path: Path, raw: bytes, what: str) -> list[str]:
    try:
        return raw.decode("ascii").splitlines()
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        raise InputError(
            f"{path}:{line}: the {what} header holds a non-ASCII byte (0x{raw[exc.start]:02x})"
        ) from None


def _count(path, lineno, text: str, what: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise InputError(f"{path}:{lineno}: {what} must be a whole number, got {text!r}") from None
    if n < 0:
        raise InputError(f"{path}:{lineno}: {what} must be >= 0, got {n}")
    return n


def parse_ply_header(path) -> PlyHeader:
    """Parse and check a PLY header (and the body's size against it); InputError naming the line."""
    path = Path(path)
    with path.open("rb") as fh:
        if fh.read(3) != b"ply":
            raise InputError(f"{path}:1: not a PLY file (it must start with 'ply')")
    head, end = _read_head(path, b"end_header", "PLY")
    nl = head.find(b"\n", end)
    if nl < 0 or head[end:nl].strip() != b"end_header":
        raise InputError(f"{path}: the PLY 'end_header' line must end with a newline")
    lines = _decode_header(path, head[:end], "PLY")
    if lines[0].strip() != "ply":
        raise InputError(f"{path}:1: not a PLY file (the first line must be 'ply')")
    fmt, elements = None, []
    for lineno, line in enumerate(lines[1:], 2):
        tok = line.split()
        if not tok or tok[0] in ("comment", "obj_info"):
            continue
        if tok[0] == "format":
            if fmt is not None:
                raise InputError(f"{path}:{lineno}: a second 'format' line")
            if len(tok) != 3 or tok[1] not in PLY_FORMATS or tok[2] != "1.0":
                raise InputError(
                    f"{path}:{lineno}: expected 'format ascii|binary_little_endian|"
                    f"binary_big_endian 1.0', got {line.strip()!r}"
                )
            fmt = tok[1]
        elif tok[0] == "element":
            if len(tok) != 3:
                raise InputError(f"{path}:{lineno}: expected 'element NAME COUNT', got {line.strip()!r}")
            if any(e.name == tok[1] for e in elements):
                raise InputError(f"{path}:{lineno}: element {tok[1]!r} is declared twice")
            elements.append(
                PlyElement(tok[1], _count(path, lineno, tok[2], f"the count of element {tok[1]}"))
            )
        elif tok[0] == "property":
            if not elements:
                raise InputError(f"{path}:{lineno}: a property before any element")
            el = elements[-1]
            if len(tok) == 5 and tok[1] == "list":
                types, name = tok[2:4], tok[4]
            elif len(tok) == 3:
                types, name = [tok[1]], tok[2]
            else:
                raise InputError(
                    f"{path}:{lineno}: expected 'property TYPE NAME' or 'property list COUNT_TYPE "
                    f"TYPE NAME', got {line.strip()!r}"
                )
            bad = [t for t in types if t not in PLY_TYPES]
            if bad:
                raise InputError(
                    f"{path}:{lineno}: unknown PLY type {bad[0]!r} (expected one of {', '.join(PLY_TYPES)})"
                )
            if name in {n for n, _ in el.properties} | {n for n, _, _ in el.lists}:
                raise InputError(
                    f"{path}:{lineno}: property {name!r} of element {el.name!r} is declared twice"
                )
            el.order.append(name)
            if len(types) == 2:
                if types[0] in _FLOAT_TYPES:
                    raise InputError(f"{path}:{lineno}: a list count must be an integer type, not {types[0]}")
                el.lists.append((name, types[0], types[1]))
            else:
                el.properties.append((name, types[0]))
        else:
            raise InputError(f"{path}:{lineno}: unexpected PLY header line {line.strip()!r}")
    if fmt is None:
        raise InputError(f"{path}: the PLY header has no 'format' line")
    header = PlyHeader(fmt, elements, nl + 1)
    _check_ply_body(path, header)
    return header


def _check_ply_body(path: Path, header: PlyHeader) -> None:
    body = path.stat().st_size - header.body_start
    if header.format == "ascii":
        # every row is one line of at least two bytes per value ("0 "); count lines only when that holds
        rows = sum(e.count for e in header.elements)
        least = sum(e.count * 2 * max(1, len(e.properties) + len(e.lists)) for e in header.elements)
        if least > body:
            raise InputError(
                f"{path}: truncated: the header announces {rows} rows, the body has {body} bytes"
            )
        with path.open("rb") as fh:
            fh.seek(header.body_start)
            lines = sum(1 for ln in fh if ln.strip())
        if lines < rows:
            raise InputError(
                f"{path}: truncated: the header announces {rows} rows, the body has {lines} lines"
            )
        skip = 0
        for e in header.elements:  # rows of elements before 'vertex' are skipped, the vertex rows parsed
            if e.name == "vertex" and not e.lists:
                check_ascii_rows(path, header.body_start, skip, e.count, len(e.properties))
            skip += e.count
        return
    need = sum(e.count * e.row_bytes for e in header.elements)
    if need > body:
        raise InputError(
            f"{path}: truncated: the header announces at least {need} bytes of data, the body has {body}"
        )


def check_ply_cloud(path) -> PlyHeader:
    """A PLY a point cloud reader can take: a 'vertex' element with float x, y, z; normals all or none."""
    header = parse_ply_header(path)
    vertex = next((e for e in header.elements if e.name == "vertex"), None)
    if vertex is None:
        raise InputError(f"{path}: the PLY has no 'vertex' element")
    names = dict(vertex.properties)
    _need_xyz(path, names, ("x", "y", "z"), "property")
    _all_or_none(path, names, _NORMALS["ply"], "normal properties")
    _all_or_none(path, names, _COLOURS, "colour properties")
    if vertex.count == 0:
        raise InputError(f"{path}: the cloud has no points")
    return header


def _need_xyz(path, names: dict, xyz, what: str) -> None:
    missing = [n for n in xyz if n not in names]
    if missing:
        raise InputError(f"{path}: no {what} {', '.join(missing)} (a cloud needs {', '.join(xyz)})")


def _all_or_none(path, names, group, what: str) -> None:
    present = [n for n in group if n in names]
    if present and len(present) != len(group):
        missing = [n for n in group if n not in names]
        raise InputError(f"{path}: {what} {', '.join(present)} without {', '.join(missing)} (all or none)")


# --- PCD ------------------------------------------------------------------------------------------------
_PCD_KEYS = ("VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT", "POINTS", "DATA")
_PCD_TYPE_SIZES = {"F": (4, 8), "I": (1, 2, 4, 8), "U": (1, 2, 4, 8)}


@dataclass
class PcdHeader:
    fields: list[str]
    sizes: list[int]
    types: list[str]
    counts: list[int]
    points: int
    data: str
    body_start: int

    @property
    def row_bytes(self) -> int:
        return sum(s * c for s, c in zip(self.sizes, self.counts, strict=True))


def parse_pcd_header(path) -> PcdHeader:
    """Parse and check a PCD (v0.7) header and the body's size; InputError naming the line."""
    path = Path(path)
    with path.open("rb") as fh:
        head = fh.read(MAX_HEADER_BYTES)
    values, pos = _pcd_header_lines(path, head)
    for key in ("FIELDS", "SIZE", "TYPE", "POINTS", "DATA"):
        if key not in values:
            raise InputError(f"{path}: the PCD header has no {key} line")
    fields, sizes, types, counts = _pcd_fields(path, values)
    points = _count(path, values["POINTS"][0], (values["POINTS"][1] or [""])[0], "POINTS")
    if "WIDTH" in values and "HEIGHT" in values:
        w = _count(path, values["WIDTH"][0], (values["WIDTH"][1] or [""])[0], "WIDTH")
        h = _count(path, values["HEIGHT"][0], (values["HEIGHT"][1] or [""])[0], "HEIGHT")
        if w * h != points:
            raise InputError(
                f"{path}:{values['POINTS'][0]}: POINTS {points} is not WIDTH x HEIGHT ({w} x {h})"
            )
    data = " ".join(values["DATA"][1]).lower()
    if data not in ("ascii", "binary", "binary_compressed"):
        raise InputError(
            f"{path}:{values['DATA'][0]}: DATA must be ascii, binary or binary_compressed, got {data!r}"
        )
    header = PcdHeader(fields, sizes, types, counts, points, data, pos)
    names = {f: True for f in fields}
    _need_xyz(path, names, ("x", "y", "z"), "fields")
    _all_or_none(path, names, _NORMALS["pcd"], "normal fields")
    for f in ("x", "y", "z", *[g for g in _NORMALS["pcd"] if g in names]):
        k = fields.index(f)
        if types[k] != "F" or counts[k] != 1:
            raise InputError(f"{path}:{values['TYPE'][0]}: field {f!r} must be one float (TYPE F, COUNT 1)")
    if points == 0:
        raise InputError(f"{path}: the cloud has no points")
    _check_pcd_body(path, header)
    return header


def _pcd_header_lines(path: Path, head: bytes) -> tuple[dict[str, tuple[int, list[str]]], int]:
    """({KEY: (line number, its values)} up to and including DATA, the byte offset after the DATA
    line); InputError for an unknown, repeated or out-of-order key or no DATA line in ``head``."""
    values: dict[str, tuple[int, list[str]]] = {}
    pos, lineno = 0, 0
    while "DATA" not in values:
        nl = head.find(b"\n", pos)
        if nl < 0:
            raise InputError(
                f"{path}: PCD header has no DATA line within its first {MAX_HEADER_BYTES // 1024} KiB"
            )
        lineno += 1
        line = _decode_header(path, head[pos:nl], "PCD")[0] if head[pos:nl].strip() else ""
        pos = nl + 1
        tok = line.split()
        if not tok or tok[0].startswith("#"):
            continue
        key = tok[0].upper()
        if key not in _PCD_KEYS:
            raise InputError(f"{path}:{lineno}: unexpected PCD header line {line.strip()!r}")
        if key in values:
            raise InputError(f"{path}:{lineno}: {key} is given twice")
        last = max((_PCD_KEYS.index(k) for k in values), default=-1)
        if _PCD_KEYS.index(key) < last:  # PCL's rule; open3d misreads some other orders (std::bad_alloc)
            raise InputError(
                f"{path}:{lineno}: {key} after {_PCD_KEYS[last]}: PCD header entries go in the "
                f"order {' '.join(_PCD_KEYS)}"
            )
        values[key] = (lineno, tok[1:])
    return values, pos


def _pcd_fields(path: Path, values: dict) -> tuple[list[str], list[int], list[str], list[int]]:
    """(FIELDS, SIZE in bytes, TYPE, COUNT), one entry per field, checked against each other."""
    fields = values["FIELDS"][1]
    n = len(fields)
    sizes = [_count(path, values["SIZE"][0], s, "SIZE") for s in values["SIZE"][1]]
    types = [t.upper() for t in values["TYPE"][1]]
    counts = (
        [_count(path, values["COUNT"][0], c, "COUNT") for c in values["COUNT"][1]]
        if "COUNT" in values
        else [1] * n
    )
    for key, seq in (("SIZE", sizes), ("TYPE", types), ("COUNT", counts)):
        if len(seq) != n:
            raise InputError(
                f"{path}:{values.get(key, (None,))[0]}: {key} has {len(seq)} entries for {n} FIELDS"
            )
    named = [f for f in fields if f != "_"]  # PCL names padding fields '_'
    if len(set(named)) != len(named):
        dup = next(f for f in named if named.count(f) > 1)
        raise InputError(f"{path}:{values['FIELDS'][0]}: field {dup!r} is named twice")
    for f, s, t, c in zip(fields, sizes, types, counts, strict=True):
        if t not in _PCD_TYPE_SIZES or s not in _PCD_TYPE_SIZES[t]:
            raise InputError(
                f"{path}:{values['TYPE'][0]}: field {f!r}: TYPE {t} with SIZE {s} is not valid "
                "(F: 4 or 8; I, U: 1, 2, 4 or 8)"
            )
        if c < 1:
            raise InputError(f"{path}:{values['COUNT'][0]}: field {f!r}: COUNT must be >= 1")
    return fields, sizes, types, counts


def _check_pcd_body(path: Path, h: PcdHeader) -> None:
    body = path.stat().st_size - h.body_start
    need = h.points * h.row_bytes
    if h.data == "binary" and need > body:
        raise InputError(
            f"{path}: truncated: {h.points} points need {need} bytes of data, the body has {body}"
        )
    if h.data == "binary_compressed":
        with path.open("rb") as fh:
            fh.seek(h.body_start)
            sizes = fh.read(8)
        if len(sizes) < 8:
            raise InputError(f"{path}: truncated: binary_compressed data has no size words")
        packed, unpacked = int.from_bytes(sizes[:4], "little"), int.from_bytes(sizes[4:], "little")
        if unpacked != need:
            raise InputError(
                f"{path}: binary_compressed data unpacks to {unpacked} bytes, {h.points} points need {need}"
            )
        if packed > body - 8 or packed == 0:
            raise InputError(
                f"{path}: truncated: binary_compressed data of {packed} bytes, the body has {body - 8}"
            )
        if unpacked > 90 * packed:  # LZF cannot expand more than 264 bytes from 3
            raise InputError(f"{path}: binary_compressed data of {packed} bytes cannot unpack to {unpacked}")
    if h.data == "ascii":
        if 2 * h.points * len(h.fields) > body:
            raise InputError(f"{path}: truncated: {h.points} points announced, the body has {body} bytes")
        with path.open("rb") as fh:
            fh.seek(h.body_start)
            lines = sum(1 for ln in fh if ln.strip())
        if lines < h.points:
            raise InputError(f"{path}: truncated: {h.points} points announced, the body has {lines} lines")
        check_ascii_rows(path, h.body_start, 0, h.points, sum(h.counts))


def check_ascii_rows(path: Path, body_start: int, skip: int, rows: int, columns: int) -> None:
    """ASCII rows ``skip`` .. ``skip + rows`` of the body: each exactly ``columns`` numbers (open3d fills a
    bad row with zeros or leaves it uninitialized instead of failing)."""
    with path.open("rb") as fh:
        lineno = fh.read(body_start).count(b"\n")
        k = 0
        for raw in fh:
            lineno += 1
            if not raw.strip():
                continue
            if k >= skip + rows:
                break
            if k >= skip:
                tok = raw.split()
                if len(tok) != columns:
                    raise InputError(f"{path}:{lineno}: expected {columns} numbers, got {len(tok)}")
                for t in tok:
                    try:
                        float(t)
                    except ValueError:
                        raise InputError(
                            f"{path}:{lineno}: not a number: {t[:40].decode('latin-1')!r}"
                        ) from None
            k += 1


# --- LAS / LAZ --------------------------------------------------------------------------------------------
MAX_LAZ_RATIO = 64  # LAZ packs points 5-15 times in practice; a header claiming more is not believed


def check_las_header(path) -> int:
    """The LAS public header block: magic, version 1.0-1.4, offsets and the point count against the file's
    size (before laspy allocates the count it reads). Returns the point count."""
    path = Path(path)
    size = path.stat().st_size
    with path.open("rb") as fh:
        head = fh.read(375)
    if len(head) < 227 or head[:4] != b"LASF":
        raise InputError(f"{path}: not a LAS file (it must start with 'LASF' and hold a 227-byte header)")
    major, minor = head[24], head[25]
    if major != 1 or minor > 4:
        raise InputError(f"{path}: LAS version {major}.{minor} is not supported (1.0 to 1.4)")
    header_size = int.from_bytes(head[94:96], "little")
    offset = int.from_bytes(head[96:100], "little")
    record = int.from_bytes(head[105:107], "little")
    count = int.from_bytes(head[107:111], "little")
    if minor == 4 and len(head) >= 255 and count == 0:
        count = int.from_bytes(head[247:255], "little")
    if header_size < 227 or offset < header_size or offset > size:
        raise InputError(
            f"{path}: LAS header size {header_size} / point data offset {offset} do not fit the "
            f"file ({size} bytes)"
        )
    if record == 0:
        raise InputError(f"{path}: LAS point record length is 0")
    compressed = bool(head[104] & 0x80) or path.suffix.lower() == ".laz"
    room = (size - offset) * (MAX_LAZ_RATIO if compressed else 1)
    if count * record > room:
        raise InputError(
            f"{path}: truncated: the header announces {count} points of {record} bytes, the file "
            f"holds {size - offset} bytes of point data"
        )
    return count

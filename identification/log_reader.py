"""Reading a log file into arrays: CSV, plain or gzip-compressed, through pandas' C parser
(delimiters, decimal commas, quotes, comments, CRLF), or Parquet; ISO-8601 time stamps to
seconds from the first sample. Returns raw columns in the file's units; the unit factors,
the time origin and every check are applied by :mod:`.logs` and :mod:`.log_checks`.

Line numbers: every data row's file line is known (messages name it). When the data part
has no comment or blank lines, which is the usual case and is told by counting its line
ends, they are consecutive; otherwise one pass over the bytes finds the skipped lines.
"""

from __future__ import annotations

import datetime
import gzip
import io as _io
import re
from dataclasses import dataclass

import numpy as np

from hydroarc_jax.errors import InputError

from .log_format import (
    _DECIMAL_COMMA_CELL,
    _NUMBER,
    Column,
    detect_delimiter,
    looks_like_units_row,
    metadata_value,
    parse_header,
    split_cells,
)

#: A time cell that is an ISO-8601 date and time (``2026-03-01T12:00:00.125``, a space for
#: the T, an optional zone).
ISO_TIME = re.compile(r"^\s*\"?\d{4}-\d{2}-\d{2}[T ]\d{2}:\d{2}")

_GZIP_MAGIC = b"\x1f\x8b"


def _exact_floats() -> dict:
    """pandas' float conversion, correctly rounded: the default from pandas 3 on (the
    option is deprecated there), "round_trip" before (the old default could be 1 ulp off)."""
    import pandas as pd

    return {} if int(pd.__version__.split(".")[0]) >= 3 else {"float_precision": "round_trip"}


@dataclass
class RawTable:
    """What a file holds, before units and checks."""

    columns: dict  # canonical name -> float64 array in the file's unit (t: s if ISO)
    cols: dict  # canonical name -> Column
    lines: np.ndarray | None  # file line of each row (None: not a line-based file)
    metadata: dict
    meta_lines: dict
    iso_time: bool = False


def _text(raw: bytes) -> str:
    return raw.decode("utf-8", errors="replace").rstrip("\r\n")


def _is_blank_or_comment(text: str) -> bool:
    s = text.strip()
    return not s or s.startswith("#")


def file_bytes(path) -> bytes | np.ndarray:
    """The file's bytes, decompressed when it is gzip (told by its magic number, whatever
    its name): a memory map for a plain file (no copy), bytes for a compressed one."""
    with open(path, "rb") as f:
        magic = f.read(2)
    if magic == _GZIP_MAGIC:
        try:
            with gzip.open(path, "rb") as g:
                return g.read()
        except (OSError, EOFError) as e:
            raise InputError(f"cannot decompress the gzip file: {e}", path) from None
    if magic == b"":
        return b""
    return np.memmap(path, dtype=np.uint8, mode="r")


def read_table(path, column_map: dict, options) -> RawTable:
    """Metadata, header, units row and the numeric rows of a CSV or Parquet log."""
    if str(path).lower().endswith(".parquet"):
        return _read_parquet(path, column_map)
    data = file_bytes(path)
    buf = memoryview(data if isinstance(data, bytes) else data.data) if len(data) else memoryview(b"")
    head = _Head(buf, path)
    metadata, meta_lines, header, header_line = head.preamble()
    nxt, nxt_line, nxt_offset = head.next_row()
    delim = options.delimiter
    if delim is not None and (len(delim) != 1 or delim in '"\r\n#'):
        raise InputError(f"the delimiter must be one character (not a quote, '#' or a line end), "
                         f"got {delim!r}", path, field="delimiter")
    if delim is None:
        delim = detect_delimiter(header, nxt, path, header_line, nxt_line) or ","
    cells = split_cells(header, delim)
    units_row = units_line = None
    if nxt is not None:
        first_cells = split_cells(nxt, delim)
        if looks_like_units_row(first_cells):
            units_row, units_line = first_cells, nxt_line
            nxt, nxt_line, nxt_offset = head.next_row()
    cols = parse_header(cells, path, header_line, column_map, delim, units_row, units_line)
    if units_row is not None and len(units_row) != len(cells):
        raise InputError(f"the units row has {len(units_row)} cells, the header {len(cells)}",
                         path, line=units_line)
    decimal = options.decimal
    if decimal not in (None, ".", ","):
        raise InputError(f"decimal must be '.' or ',', got {decimal!r}", path, field="decimal")
    if decimal == "," and delim == ",":
        raise InputError("a decimal comma needs ';' or tab as the delimiter", path, field="decimal")
    if nxt is None:
        raise InputError("no data rows after the header", path, line=units_line or header_line)
    start = nxt_offset
    if decimal is None:
        decimal = _detect_decimal(bytes(buf[start:start + (1 << 16)]), delim)
    iso = ISO_TIME.match(split_cells(nxt, delim)[cols["t"].index]) is not None \
        if cols["t"].index < len(split_cells(nxt, delim)) else False
    first_line = nxt_line
    columns = _parse_rows(data, buf, start, cols, delim, decimal, len(cells), iso, path, first_line)
    n = next(iter(columns.values())).shape[0]
    lines = _row_lines(path, data, start, n, first_line)
    return RawTable(columns, cols, lines, metadata, meta_lines, iso)


class _Head:
    """Line-by-line reading of the head of a file (metadata, header, units row, first data
    row), keeping the byte offset and the line number."""

    def __init__(self, buf: memoryview, path):
        self.buf, self.path, self.pos, self.lineno = buf, path, 0, 0
        if bytes(buf[:2]) in (b"\xff\xfe", b"\xfe\xff"):
            raise InputError("the file is UTF-16 text; save it as UTF-8 or ASCII", path, line=1)
        if bytes(buf[:3]) == b"\xef\xbb\xbf":
            self.pos = 3  # UTF-8 byte order mark

    def line(self) -> bytes | None:
        if self.pos >= len(self.buf):
            return None
        chunk = 1 << 12
        end = -1
        at = self.pos
        while end < 0:  # comment lines may be very long
            piece = bytes(self.buf[at:at + chunk])
            if not piece:
                end = len(self.buf)
                break
            k = piece.find(b"\n")
            if k >= 0:
                end = at + k + 1
            else:
                at += len(piece)
                chunk *= 2
        raw = bytes(self.buf[self.pos:end])
        self.pos = end
        self.lineno += 1
        return raw

    def preamble(self):
        metadata, meta_lines, seen = {}, {}, {}
        nonblank = False
        while True:
            raw = self.line()
            if raw is None:
                raise InputError("no header row (only comments)" if nonblank else "empty file",
                                 self.path, line=1)
            text = _text(raw)
            s = text.strip()
            if not s:
                continue
            nonblank = True
            if s.startswith("#"):
                body = s[1:]
                if ":" in body:
                    key, value = body.split(":", 1)
                    key = key.strip()
                    if key:
                        low = key.lower()
                        if low in seen:
                            raise InputError(f"metadata key {key!r} appears twice (lines {seen[low]} "
                                             f"and {self.lineno}); keep one", self.path, field=key,
                                             line=self.lineno)
                        seen[low] = self.lineno
                        metadata[key] = metadata_value(value)
                        meta_lines[key] = self.lineno
                continue
            return metadata, meta_lines, text, self.lineno

    def next_row(self):
        """(text, line number, byte offset) of the next row that is not blank or a comment;
        (None, None, end) at the end of the file."""
        while True:
            offset = self.pos
            raw = self.line()
            if raw is None:
                return None, None, len(self.buf)
            text = _text(raw)
            if _is_blank_or_comment(text):
                continue
            return text, self.lineno, offset


def _detect_decimal(block: bytes, delim: str) -> str:
    """',' when the delimiter is not a comma and the data rows have commas and no points."""
    if delim == "," or b"," not in block:
        return "."
    rows = [ln for ln in block.split(b"\n")[:-1] if ln.strip() and not ln.lstrip().startswith(b"#")]
    data = b"\n".join(rows)
    if b"." in data:
        return "."
    dbyte = delim.encode()
    for ln in rows[:50]:
        if any(_DECIMAL_COMMA_CELL.match(c) for c in ln.split(dbyte)):
            return ","
    return "."


_EXACT = None


def _parse_rows(data, buf, start, cols, delim, decimal, ncells, iso, path, first_line) -> dict:
    """The used columns of the rows from byte ``start`` on, as float64 arrays (pandas' C
    parser, round-trip float conversion: the same double as Python's float() of the
    cell). Anything it cannot read is diagnosed row by row, naming line and column."""
    import pandas as pd

    global _EXACT
    if _EXACT is None:
        _EXACT = _exact_floats()
    used = sorted(cols.values(), key=lambda c: c.index)
    dtype = {c.index: (str if (iso and c.canon == "t") else np.float64) for c in used}
    # From the first data row on: the open file at that offset (no copy of a plain file), or
    # the decompressed bytes of a gzip one.
    src = _io.BytesIO(data) if isinstance(data, bytes) else open(path, "rb")
    src.seek(start)
    try:
        df = pd.read_csv(src, sep=delim, header=None, names=list(range(ncells)),
                         usecols=[c.index for c in used], dtype=dtype, comment="#",
                         skip_blank_lines=True, decimal=decimal, quotechar='"',
                         skipinitialspace=True, engine="c", encoding="utf-8",
                         encoding_errors="replace", on_bad_lines="error", **_EXACT)
    except (ValueError, pd.errors.ParserError) as e:
        _diagnose(buf, start, cols, delim, decimal, ncells, iso, path, first_line)
        raise InputError(f"cannot read the numbers: {e}", path, line=first_line) from None
    finally:
        src.close()
    out = {}
    for c in used:
        s = df[c.index]
        if iso and c.canon == "t":
            try:
                ts = pd.to_datetime(s, format="ISO8601", utc=True)
            except (ValueError, TypeError):
                _diagnose(buf, start, cols, delim, decimal, ncells, iso, path, first_line)
                raise InputError("cannot read the ISO-8601 time stamps", path, field=c.raw,
                                 line=first_line) from None
            out["t"] = (ts - ts.iloc[0]).dt.total_seconds().to_numpy(dtype=np.float64)
        else:
            out[c.canon] = s.to_numpy(dtype=np.float64, copy=True)  # owned: scaled in place
    if len(df) and any(np.isnan(a).any() for a in out.values()):
        _diagnose(buf, start, cols, delim, decimal, ncells, iso, path, first_line)
    return out


def _data_lines(buf, start, first_line):
    """(line number, text) of every row from ``start`` that is not blank or a comment."""
    text = bytes(buf[start:]).decode("utf-8", errors="replace")
    for k, ln in enumerate(text.split("\n")):
        ln = ln.rstrip("\r")
        if _is_blank_or_comment(ln):
            continue
        yield first_line + k, ln


def _diagnose(buf, start, cols, delim, decimal, ncells, iso, path, first_line):
    """Raise the InputError of the first row pandas could not read or read as NaN: a row
    with another number of cells, or a cell that is not a number (or NaN/inf)."""
    for line, ln in _data_lines(buf, start, first_line):
        cells = split_cells(ln, delim)
        if not "".join(cells).strip().strip('"'):
            continue  # a row of delimiters only
        if len(cells) != ncells:
            raise InputError(f"expected {ncells} cells, found {len(cells)}", path, line=line)
        for c in cols.values():
            cell = cells[c.index].strip().strip('"').strip()
            if iso and c.canon == "t":
                try:
                    datetime.datetime.fromisoformat(cell.replace("Z", "+00:00"))
                except ValueError:
                    raise InputError(f"not an ISO-8601 time: {cell!r}", path, field=c.raw,
                                     line=line) from None
                continue
            num = cell.replace(",", ".") if decimal == "," else cell
            if not _NUMBER.match(num):
                raise InputError(f"not a number: {cell!r}", path, field=c.raw, line=line)
            if not np.isfinite(float(num)):
                raise InputError(f"{float(num)!r} is not a finite number (NaN or inf)", path,
                                 field=c.raw, line=line)


def _chunks(path, data, start: int, size: int = 1 << 24):
    """The bytes from ``start`` on in chunks of ``size``: read from the file (a plain one is
    not mapped whole, so its pages do not all become resident) or cut from ``data``."""
    if isinstance(data, bytes):
        view = memoryview(data)
        for i in range(start, len(data), size):
            yield np.frombuffer(view[i:i + size], np.uint8)
        return
    buf = np.empty(size, np.uint8)
    with open(path, "rb") as f:
        f.seek(start)
        while True:
            got = f.readinto(memoryview(buf))
            if not got:
                return
            yield buf[:got]


def _row_lines(path, data, start: int, n: int, first_line: int) -> np.ndarray:
    """The file line of each of the ``n`` rows from ``start``: consecutive when the data
    part has exactly as many line ends as rows (no comments or blank lines between them),
    else found line by line (a line is skipped when blank or when it starts with '#')."""
    ends, last = 0, 10
    for c in _chunks(path, data, start):
        ends += int(np.count_nonzero(c == 10))
        last = int(c[-1])
    if last != 10:
        ends += 1  # the last line has no line end
    if ends == n:
        return np.arange(first_line, first_line + n, dtype=np.int32)
    out = []
    line = first_line
    carry = b""
    for c in _chunks(path, data, start):
        block = carry + c.tobytes()
        cut = block.rfind(b"\n") + 1
        block, carry = block[:cut], block[cut:]
        a = np.frombuffer(block, np.uint8)
        nl = np.flatnonzero(a == 10)
        starts = np.concatenate(([0], nl[:-1] + 1)) if nl.size else np.zeros(0, np.int64)
        first = a[starts] if starts.size else a[:0]
        keep = ~((first == 35) | (first == 10) | (first == 13))
        odd = np.flatnonzero((first == 32) | (first == 9))  # leading blanks: look at the text
        for k in odd:
            keep[k] = not _is_blank_or_comment(_text(block[starts[k]:nl[k] + 1]))
        out.append(line + np.flatnonzero(keep).astype(np.int32))
        line += int(nl.size)
    if carry and not _is_blank_or_comment(_text(carry)):
        out.append(np.array([line], np.int32))
    lines = np.concatenate(out) if out else np.zeros(0, np.int32)
    return lines[:n]


def _read_parquet(path, column_map: dict) -> RawTable:
    try:
        import pandas as pd

        df = pd.read_parquet(path)
    except ImportError:
        raise InputError("reading Parquet needs pyarrow (pip install pyarrow)", path) from None
    except Exception as e:  # pyarrow's errors have no common base class
        raise InputError(f"cannot read the Parquet file: {e}", path) from None
    names = [str(c) for c in df.columns]
    cols = parse_header(names, path, None, column_map, ",")
    out = {}
    for c in cols.values():
        s = df.iloc[:, c.index]
        if np.issubdtype(s.dtype, np.datetime64) or str(s.dtype).startswith("datetime"):
            out[c.canon] = (s - s.iloc[0]).dt.total_seconds().to_numpy(np.float64)
            continue
        try:
            out[c.canon] = s.to_numpy(dtype=np.float64, copy=True)
        except (TypeError, ValueError):
            raise InputError("not a column of numbers", path, field=c.raw) from None
    return RawTable(out, cols, None, {}, {}, False)


__all__ = ["RawTable", "read_table", "Column"]

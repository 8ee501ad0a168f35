"""One CSV file read as it grows, as ``tail -f`` does (``graphmap online --follow``).

``CsvTail`` owns one open file: it waits for the file to appear, reads the header line, then
hands out each complete data line with its 1-based line number; a last line without its
newline is kept back until it is complete (or, on ``poll(final=True)``, read as the last
row, as ``graphmap.io.load_run`` does). A file that shrinks or is replaced is an
``InputError``. ``csv_numbers`` parses one row's fields into floats with the same messages
(file, line, column) as ``graphmap.io``. Used by ``graphmap.online.follow.RunFollower``;
imports only graphmap's errors and its CSV cell parser (``graphmap.io.cell_number``).
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

from graphmap.errors import InputError
from graphmap.io import cell_number

log = logging.getLogger(__name__)


class CsvTail:
    """One CSV file read as it grows: the header, then complete data lines with their numbers."""

    def __init__(self, path: Path, required: tuple[str, ...], optional: tuple[str, ...] = ()):
        self.path = path
        self.required, self.optional = required, optional
        self.columns: list[str] | None = None
        self._fh = None
        self._ino = None
        self._pos = 0
        self._buf = b""
        self._line = 0  # lines consumed (the header is line 1)

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None

    def poll(self, final: bool = False) -> list[tuple[int, list[str]]]:
        """The data rows completed since the last call: (line number, fields). ``final``:
        the file is complete, so an unterminated last line is a row too."""
        if self._fh is None:
            try:
                self._fh = open(self.path, "rb")
            except FileNotFoundError:
                return []
            except OSError as exc:
                raise InputError(self.path, None, f"cannot read: {exc}") from None
            self._ino = os.fstat(self._fh.fileno()).st_ino
        chunk = self._fh.read()
        if chunk:
            self._pos += len(chunk)
            self._buf += chunk
        else:
            try:
                st = os.stat(self.path)
            except FileNotFoundError:
                raise InputError(self.path, None, "was removed while being followed") from None
            if st.st_ino != self._ino or st.st_size < self._pos:
                raise InputError(self.path, None, "was truncated or replaced while being followed "
                                                  "(the logger must append to it)")
        *lines, self._buf = self._buf.split(b"\n")
        if final and self._buf:
            lines.append(self._buf)
            self._buf = b""
        rows = []
        for raw in lines:
            self._line += 1
            try:
                text = raw.decode("utf-8-sig" if self._line == 1 else "utf-8").rstrip("\r")
            except UnicodeDecodeError as exc:
                raise InputError(self.path, self._line, f"cannot decode: {exc}") from None
            if self.columns is None:
                self._header(text)
                continue
            rows.append((self._line, text.split(",")))
        return rows

    def unterminated(self) -> bool:
        """Whether an incomplete last line is waiting."""
        return bool(self._buf)

    def drop_unterminated(self) -> None:
        if self._buf:
            log.warning("%s:%d: last line has no end (the logger stopped in the middle of it): not used",
                        self.path, self._line + 1)
            self._buf = b""

    def _header(self, text: str) -> None:
        names = [c.strip() for c in text.split(",")]
        if not text.strip():
            raise InputError(self.path, 1, "empty header line; expected the column names")
        if len(set(names)) != len(names):
            raise InputError(self.path, 1, "duplicate column in the header")
        missing = [c for c in self.required if c not in names]
        if missing:
            raise InputError(self.path, 1, f"missing column(s) {', '.join(map(repr, missing))} "
                                           f"(header must contain {', '.join(self.required)})")
        unknown = [c for c in names if c not in self.required and c not in self.optional]
        if unknown:
            raise InputError(self.path, 1, f"unknown column(s) {', '.join(map(repr, unknown))} "
                                           f"(allowed: {', '.join(self.required + self.optional)})")
        self.columns = names


def csv_numbers(path: Path, line: int, fields: list[str], columns: list[str]) -> dict[str, float]:
    if len(fields) == 1 and not fields[0].strip():
        raise InputError(path, line, "empty line (blank lines are not allowed)")
    if len(fields) != len(columns):
        raise InputError(path, line, f"expected {len(columns)} fields, saw {len(fields)}")
    return {c: cell_number(path, line, c, s) for c, s in zip(columns, fields)}

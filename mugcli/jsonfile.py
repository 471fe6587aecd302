"""Reading JSON files: small ones whole (read_json), big ones value by value (JsonStream), each failure one MugError.

NaN, Infinity and numbers too big for a float come back as float NaN / inf, for the caller to refuse; integers longer
than _MAX_INT_DIGITS are read as floats, so Python's limit on the digits of an int never raises.
"""
from __future__ import annotations

import codecs
import json
import re
from pathlib import Path

from .errors import MugError

MAX_JSON_BYTES = 16 * 2**20
"""JSON files read whole (an intrinsics file) larger than this (16 MiB) are refused."""
_MAX_INT_DIGITS = 4000


def _parse_int(text: str):
    return int(text) if len(text) <= _MAX_INT_DIGITS else float(text)


def _too_large(path: Path, what: str, max_bytes: int) -> MugError:
    return MugError(f"{path}: {what} is larger than {max_bytes / 2**20:g} MiB; split it into smaller files")


def _cannot_read(path: Path, what: str, exc: Exception) -> MugError:
    return MugError(f"{path}: cannot read {what} ({getattr(exc, 'strerror', None) or exc}); check the path")


def read_text(path: Path, what: str, max_bytes: int) -> str:
    """A UTF-8 file's text (a BOM dropped); MugError if missing, larger than max_bytes or not UTF-8."""
    path = Path(path)
    try:
        if path.stat().st_size > max_bytes:
            raise _too_large(path, what, max_bytes)
        with open(path, "rb") as fh:
            data = fh.read(max_bytes + 1)
    except (OSError, ValueError) as exc:
        raise _cannot_read(path, what, exc) from exc
    if len(data) > max_bytes:
        raise _too_large(path, what, max_bytes)
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise MugError(f"{path}: {what} is not UTF-8 text (byte {exc.start}); save it as UTF-8 JSON") from exc
    return text


def read_json(path: Path, what: str = "intrinsics JSON", max_bytes: int | None = None):
    """A small JSON file, parsed whole -> its value; MugError (one line) if it is missing, larger than max_bytes
    (None: MAX_JSON_BYTES), not UTF-8 or not JSON. NaN, Infinity and numbers too big for a float come back as float
    NaN / inf, for the caller to refuse. (Poses files are read entry by entry: _JsonStream.)"""
    path = Path(path)
    text = read_text(path, what, MAX_JSON_BYTES if max_bytes is None else max_bytes)
    for parse_int in (None, _parse_int):  # _parse_int (slow: a call per integer) only after an over-long integer
        try:
            return json.loads(text, parse_int=parse_int)
        except json.JSONDecodeError as exc:
            raise MugError(f"{path}: not valid JSON (line {exc.lineno}: {exc.msg}); fix the file") from exc
        except RecursionError as exc:
            raise MugError(f"{path}: JSON nested too deeply for a {what}; fix the file") from exc
        except ValueError as exc:  # Python's limit on the digits of an int
            error = exc
    raise MugError(f"{path}: cannot read the JSON of this {what} ({str(error)[:80]}); fix the file") from error


_WS = re.compile(r"[ \t\n\r]*")
_DECODERS = (json.JSONDecoder(), json.JSONDecoder(parse_int=_parse_int))
# json's messages for a string it could not finish: their position is where the string (or escape) starts, which
# may lie well before the end of what is read, so JsonStream.value reads on before it believes them
_STRING_ERRORS = ("Unterminated string", "Invalid \\uXXXX escape", "Invalid \\escape")
_SEARCH_OVERLAP = 4096  # JsonStream.search: bytes kept from one block to the next (a key and its colon)


class JsonStream:
    """A JSON text read value by value, so that a big file's top-level list (or a top-level object's lists) is
    parsed one element at a time and never held whole as Python objects: ~10 times the text's size (a 480 MB file
    took 5.5 GB in json.loads). From a str (JsonStream(text, ...)) or from a file (JsonStream.open), whose text is
    read and decoded a chunk at a time, what is passed dropped: memory of the values in hand, not of the file.
    Raises MugError as read_json does. pos: the absolute character position (setting it to a passed one reads the
    file again from its start, to one not read yet reads on to it)."""

    CHUNK = 1 << 20  # bytes a file read (doubling while one value is longer)
    MARGIN = 1 << 16  # a parse failing this close to the end of what is read may be a value cut by the chunk

    def __init__(self, text: str, path: Path, what: str):
        self.buf, self.off, self._pos, self.path, self.what = text, 0, 0, path, what
        self.lines = 0  # newlines before off
        self.fh = self.decoder = None
        self.eof, self.read_bytes, self.max_bytes = True, 0, len(text)

    @classmethod
    def open(cls, path: Path, what: str, max_bytes: int) -> "JsonStream":
        """The UTF-8 JSON file at path (a BOM dropped), read as it is parsed; MugError if it is missing, larger
        than max_bytes or not UTF-8 (found where the reading gets to). close() it (or read it to its end)."""
        path = Path(path)
        try:
            if path.stat().st_size > max_bytes:
                raise _too_large(path, what, max_bytes)
        except (OSError, ValueError) as exc:
            raise _cannot_read(path, what, exc) from exc
        stream = cls("", path, what)
        stream.max_bytes = max_bytes
        stream._start()
        return stream

    def close(self) -> None:
        if self.fh is not None:
            self.fh.close()
            self.fh = None

    def _fill(self) -> bool:
        """Read on: drop what is passed, decode the next chunk (as long as what is in hand, at least CHUNK) onto
        the buffer; False at the end of the file."""
        if self.eof:
            return False
        cut = self._pos - self.off
        if cut > 0:
            self.lines += self.buf.count("\n", 0, cut)
            self.buf, self.off = self.buf[cut:], self._pos
        try:
            data = self.fh.read(max(self.CHUNK, len(self.buf)))
        except OSError as exc:
            raise _cannot_read(self.path, self.what, exc) from exc
        self.eof = not data
        try:
            text = self.decoder.decode(data, final=self.eof)
        except UnicodeDecodeError as exc:
            raise MugError(f"{self.path}: {self.what} is not UTF-8 text (byte {self.read_bytes + exc.start}); save "
                           "it as UTF-8 JSON") from exc
        self.read_bytes += len(data)
        if self.read_bytes > self.max_bytes:  # grew while it was read
            raise _too_large(self.path, self.what, self.max_bytes)
        self.buf += text
        if self.eof:
            self.close()
        return True

    @property
    def pos(self) -> int:
        return self._pos

    @pos.setter
    def pos(self, value: int) -> None:
        if value < self.off:  # passed and dropped: read the file again up to it
            self._start()
        while self.off + len(self.buf) < value:  # not read yet: read (not parse) up to it
            self._pos = self.off + len(self.buf)
            if not self._fill():
                break
        self._pos = value

    def _start(self) -> None:
        """(Re)open the file at its start."""
        try:
            self.fh = open(self.path, "rb")
        except OSError as exc:
            raise _cannot_read(self.path, self.what, exc) from exc
        self.decoder, self.eof, self.read_bytes = codecs.getincrementaldecoder("utf-8")(), False, 0
        self.buf, self.off, self._pos, self.lines = "", 0, 0, 0
        while not self.buf and self._fill():  # a chunk may end inside the first character (the BOM's 3 bytes)
            pass
        if self.buf.startswith("\ufeff"):
            self.buf = self.buf[1:]

    def search(self, pattern: "re.Pattern[str]", start: int | None = None) -> bool:
        """Whether pattern (ASCII text, matching at most _SEARCH_OVERLAP characters) occurs at or after character
        start (None: anywhere in the text), reading the file through on a separate handle if need be."""
        if start is not None and start >= self.off:
            if pattern.search(self.buf, start - self.off):
                return True
            if self.eof:
                return False
            skip = self.read_bytes - _SEARCH_OVERLAP  # bytes decoded already: searched above, but for an overlap
        else:
            if self.fh is None and self.off == 0:  # the whole text is in hand
                return pattern.search(self.buf, start or 0) is not None
            skip = 0
        raw = re.compile(pattern.pattern.encode())
        with open(self.path, "rb") as fh:
            fh.seek(max(0, skip))
            tail = b""
            while block := fh.read(max(self.CHUNK, 1 << 16)):
                if raw.search(tail + block):
                    return True
                tail = (tail + block)[-_SEARCH_OVERLAP:]
        return False

    def _error(self, msg: str, pos: int | None = None) -> MugError:
        at = max(self._pos if pos is None else pos, self.off)
        line = self.lines + self.buf.count("\n", 0, at - self.off) + 1
        return MugError(f"{self.path}: not valid JSON (line {line}: {msg}); fix the file")

    def peek(self) -> str:
        while True:
            end = _WS.match(self.buf, self._pos - self.off).end()
            self._pos = self.off + end
            if end < len(self.buf) or not self._fill():
                return self.buf[end:end + 1]

    def value(self):
        """The next whole value."""
        self.peek()
        for decoder in _DECODERS:  # the second (a call per integer) only after an over-long integer
            try:
                while True:
                    try:
                        value, end = decoder.raw_decode(self.buf, self._pos - self.off)
                    except json.JSONDecodeError as exc:
                        cut = exc.pos >= len(self.buf) - self.MARGIN or exc.msg.startswith(_STRING_ERRORS)
                        if cut and self._fill():
                            continue  # maybe cut by the chunk's end: again with more text
                        raise
                    if end >= len(self.buf) - self.MARGIN and self._fill():
                        continue  # a number or word near the chunk's end may go on in the next ("0" of "0.5")
                    self._pos = self.off + end
                    return value
            except json.JSONDecodeError as exc:
                raise self._error(exc.msg, self.off + exc.pos) from exc
            except RecursionError as exc:
                raise MugError(f"{self.path}: JSON nested too deeply for a {self.what}; fix the file") from exc
            except ValueError as exc:  # Python's limit on the digits of an int
                error = exc
        raise MugError(f"{self.path}: cannot read the JSON of this {self.what} ({str(error)[:80]}); fix the file") \
            from error

    def _open(self, bracket: str) -> bool:
        """Past the opening bracket; True when the container is empty (its closing bracket passed too)."""
        if self.peek() != bracket:
            raise self._error(f"Expecting '{bracket}'")
        self.pos += 1
        if self.peek() == {"[": "]", "{": "}"}[bracket]:
            self.pos += 1
            return True
        return False

    def _next(self, close: str) -> bool:
        """After an element: True if another follows (the comma passed), False at the end (the bracket passed)."""
        c = self.peek()
        self.pos += 1
        if c == ",":
            return True
        if c == close:
            return False
        raise self._error("Expecting ',' delimiter", self.pos - 1)

    def elements(self, starts=None):
        """The elements of the list that comes next, one at a time (starts: a list or array('q') that gets each
        element's character position as it is read)."""
        if self._open("["):
            return
        more = True
        while more:
            if starts is not None:
                self.peek()
                starts.append(self._pos)
            yield self.value()
            more = self._next("]")

    def members(self):
        """The keys of the object that comes next; after each, the caller reads its value (value, elements, skip)."""
        if self._open("{"):
            return
        more = True
        while more:
            if self.peek() != '"':
                raise self._error("Expecting property name enclosed in double quotes")
            key = self.value()
            if self.peek() != ":":
                raise self._error("Expecting ':' delimiter")
            self.pos += 1
            yield key
            more = self._next("}")

    def skip(self) -> None:
        """Pass over the next value (a list element by element: never whole in memory)."""
        if self.peek() == "[":
            for _ in self.elements():
                pass
        else:
            self.value()

    def end(self) -> None:
        if self.peek():
            raise self._error("Extra data")

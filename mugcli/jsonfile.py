"""Reading JSON files: small ones whole (read_json), big ones value by value (JsonStream), each failure one MugError.

NaN, Infinity and numbers too big for a float come back as float NaN / inf, for the caller to refuse; integers longer
than _MAX_INT_DIGITS are read as floats, so Python's limit on the digits of an int never raises.
"""
from __future__ import annotations

import json
import re
from pathlib import Path

from .errors import MugError

MAX_JSON_BYTES = 16 * 2**20
"""JSON files read whole (an intrinsics file) larger than this (16 MiB) are refused."""
_MAX_INT_DIGITS = 4000


def _parse_int(text: str):
    return int(text) if len(text) <= _MAX_INT_DIGITS else float(text)


def read_text(path: Path, what: str, max_bytes: int) -> str:
    """A UTF-8 file's text (a BOM dropped); MugError if missing, larger than max_bytes or not UTF-8."""
    path = Path(path)
    try:
        if path.stat().st_size > max_bytes:
            raise MugError(f"{path}: {what} is larger than {max_bytes / 2**20:g} MiB; split it into smaller files")
        with open(path, "rb") as fh:
            data = fh.read(max_bytes + 1)
    except (OSError, ValueError) as exc:
        raise MugError(f"{path}: cannot read {what} ({getattr(exc, 'strerror', None) or exc}); check the path") \
            from exc
    if len(data) > max_bytes:
        raise MugError(f"{path}: {what} is larger than {max_bytes / 2**20:g} MiB; split it into smaller files")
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


class JsonStream:
    """A JSON text read value by value, so that a big file's top-level list (or a top-level object's lists) is
    parsed one element at a time and never held whole as Python objects: ~10 times the text's size (a 480 MB file
    took 5.5 GB in json.loads). The text itself stays in memory (one copy); raises MugError as read_json does."""

    def __init__(self, text: str, path: Path, what: str):
        self.text, self.pos, self.path, self.what = text, 0, path, what

    def _error(self, msg: str, pos: int | None = None) -> MugError:
        line = self.text.count("\n", 0, self.pos if pos is None else pos) + 1
        return MugError(f"{self.path}: not valid JSON (line {line}: {msg}); fix the file")

    def peek(self) -> str:
        self.pos = _WS.match(self.text, self.pos).end()
        return self.text[self.pos:self.pos + 1]

    def value(self):
        """The next whole value."""
        self.peek()
        for decoder in _DECODERS:  # the second (a call per integer) only after an over-long integer
            try:
                value, self.pos = decoder.raw_decode(self.text, self.pos)
                return value
            except json.JSONDecodeError as exc:
                raise self._error(exc.msg, exc.pos) from exc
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

    def elements(self):
        """The elements of the list that comes next, one at a time."""
        if self._open("["):
            return
        more = True
        while more:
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

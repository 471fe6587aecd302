"""The output folder: one per image, named safely and uniquely, written atomically; and the one atomic write.

Every file mugcli writes goes through write_atomic (a temporary file beside it, then os.replace) or
write_result_folder (a temporary folder beside it, then a rename), with the user's normal permissions. Nothing is
written outside --out or through a symbolic link in it; leftovers of a killed run (TMP_PREFIX names) are removed by
the next run over the same --out. Raised OSError means the disk (full, read-only): the caller stops the job.
"""
from __future__ import annotations

import hashlib
import os
import re
import shutil
import stat
import tempfile
import unicodedata
from pathlib import Path, PurePosixPath

from .errors import MugError

TMP_PREFIX = ".mug-tmp-"
"""Folders and files being written start with this; the next run over the same --out removes any left by a kill."""
MAX_NAME_BYTES = 120
"""Longest output path component, bytes of UTF-8 (file systems allow 255; the temporary name adds to it)."""
MAX_NAME_DEPTH = 16
RESERVED_NAMES = ("failures.jsonl",)
"""Names the run itself writes at the top of --out: never an image's folder (an image failures.jsonl.jpg keeps its
suffix, failures.jsonl/x.jpg is refused), so the failure list can always be written."""
URI = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]+:/")
"""An --out that is a URI (s3://, gs://, file:/...): refused, the engines write to paths."""


_UNSAFE = re.compile(r'[\x00-\x1f\x7f<>:"|?*]')


def _safe_component(part: str) -> str:
    part = part.encode("utf-8", "surrogateescape").decode("utf-8", "replace")  # names that are not UTF-8 bytes
    part = unicodedata.normalize("NFC", _UNSAFE.sub("_", part)).rstrip(" .")
    if not part or part in (".", ".."):
        return ""
    if part.startswith("."):
        part = "_" + part  # hidden names (and our temporary names) are never an image's folder
    if len(part.encode()) > MAX_NAME_BYTES:
        digest = hashlib.sha256(part.encode()).hexdigest()[:10]
        part = part.encode()[: MAX_NAME_BYTES - 11].decode(errors="ignore") + "~" + digest
    return part


def folder_parts(name: str, keep_suffix: bool = False) -> tuple[str, ...]:
    """An image name -> the path components of its output folder inside --out: sub-folders kept, the extension
    dropped (kept with keep_suffix), "..", roots, control characters and :*?"<>| removed or replaced, each
    component at most MAX_NAME_BYTES. Raises MugError when nothing is left."""
    parts = [p for p in PurePosixPath(str(name).replace("\\", "/")).parts if p not in ("", ".", "..", "/")]
    if parts and not keep_suffix:
        parts[-1] = PurePosixPath(parts[-1]).stem or parts[-1]
    parts = [s for s in (_safe_component(p) for p in parts) if s][-MAX_NAME_DEPTH:]
    if not parts:
        raise MugError(f"image name {name!r} gives no output folder; give the image a name with letters or digits")
    return tuple(parts)


def assign_folders(names: list[str]) -> dict[str, tuple[str, ...] | MugError]:
    """The output folder of each image name of one run: {name: components, or the MugError refusing it}.

    The rule (documented in the README): an image's folder is its name without the extension (sub-folders kept).
    Where two names of the run would share a folder (a.jpg and a.png), or one's folder would hold another's (a.jpg
    and a/b.jpg), those names keep their extension (a.jpg/, a.png/). Names that still collide (the same name twice
    in a poses file) are refused after the first. Folders are compared case-insensitively, as macOS and Windows
    file systems do. The same set of names always gives the same folders."""
    def key(parts):
        return tuple(p.casefold() for p in parts)

    out: dict[str, tuple[str, ...] | MugError] = {}
    plain: dict[str, tuple[str, ...]] = {}
    for n in dict.fromkeys(names):
        try:
            plain[n] = folder_parts(n)
        except MugError as exc:
            out[n] = exc
    count: dict[tuple, int] = {}
    prefixes: set[tuple] = set()
    for parts in plain.values():
        k = key(parts)
        count[k] = count.get(k, 0) + 1
        prefixes.update(k[:i] for i in range(1, len(k)))
    taken: dict[tuple, str] = {}

    def reserved(k):
        return k[0] in RESERVED_NAMES

    for n, parts in plain.items():
        k = key(parts)
        if count[k] > 1 or k in prefixes or reserved(k):
            parts = folder_parts(n, keep_suffix=True)
            k = key(parts)
        if k in taken or k in prefixes or reserved(k):
            other = taken.get(k, "the run's failure list" if reserved(k) else "another image's folder")
            out[n] = MugError(f"{n}: its output folder {'/'.join(parts)}/ is taken by {other}; rename one of them")
            continue
        taken[k] = n
        out[n] = parts
    return out


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _check_no_symlink(root: Path, parts: tuple[str, ...]) -> None:
    p = root
    for part in parts:
        p = p / part
        try:
            st = os.lstat(p)
        except FileNotFoundError:
            return
        if stat.S_ISLNK(st.st_mode):
            raise MugError(f"{p}: is a symbolic link inside --out; nothing is written through links, remove it")
        if not stat.S_ISDIR(st.st_mode):
            raise MugError(f"{p}: a file stands where an output folder goes; move it away")


def write_atomic(path: Path, data: bytes) -> None:
    """Write bytes to path through a temporary file beside it (then os.replace), so a reader never sees half a
    file; the file gets the user's normal permissions. OSError (disk full, read-only) is raised as it is."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=TMP_PREFIX, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_result_folder(out_root: Path, parts: tuple[str, ...], files: dict) -> Path:
    """Create out_root/<parts> holding exactly `files`: built in a temporary folder beside it, then renamed, so an
    interrupted run leaves the old folder or the complete new one (plus a TMP_PREFIX folder that
    remove_leftovers clears). An existing result folder is replaced; anything else in the way (a file, a link, a
    folder that holds no result.json) is refused. files: {name: bytes, or an export.FileParts written part by
    part as it makes them}."""
    out_root = Path(out_root)
    target = out_root.joinpath(*parts)
    _check_no_symlink(out_root, parts)
    if target.exists() and not (target / "result.json").is_file() and any(target.iterdir()):
        raise MugError(f"{target}: exists and is not a result folder; move it away or choose another --out")
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=target.parent, prefix=TMP_PREFIX, suffix=".tmp"))
    try:
        os.chmod(tmp, 0o777 & ~_umask())
        for name, data in files.items():  # created 0o666 less the umask, as the folder is now
            with open(tmp / name, "wb") as fh:
                for part in data.parts() if hasattr(data, "parts") else (data,):
                    fh.write(part)
        if target.exists():
            old = Path(tempfile.mkdtemp(dir=target.parent, prefix=TMP_PREFIX, suffix=".old"))
            os.replace(target, old / "x")
            os.replace(tmp, target)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return target


def remove_leftovers(out_root: Path) -> int:
    """Delete the temporary folders and files a killed run left anywhere under out_root; returns how many."""
    n = 0
    if not Path(out_root).is_dir():
        return 0
    for root, dirs, files in os.walk(out_root):
        for d in [d for d in dirs if d.startswith(TMP_PREFIX)]:
            shutil.rmtree(Path(root) / d, ignore_errors=True)
            dirs.remove(d)
            n += 1
        for f in files:
            if f.startswith(TMP_PREFIX):
                (Path(root) / f).unlink(missing_ok=True)
                n += 1
        dirs[:] = [d for d in dirs if not os.path.islink(Path(root) / d)]
    return n


def check_not_uri(out_root) -> None:
    if URI.match(str(out_root)):
        raise MugError(f"--out {out_root}: URIs are not supported; mount the bucket or share (s3fs, gcsfuse, NFS) "
                       "and give its path")


def probe_writable(folder: Path) -> None:
    """Create and remove a file of our own (a unique temporary name, so simultaneous runs never remove each other's
    probe) in folder; OSError when that fails."""
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=TMP_PREFIX, suffix=".probe")
    os.close(fd)
    Path(tmp).unlink(missing_ok=True)


def check_output_root(out_root: Path) -> Path:
    """--out must be (or become) a folder we can write into, and its failure list a file: checked before any work,
    one line if not."""
    check_not_uri(out_root)
    out_root = Path(out_root)
    if str(out_root) == "":
        raise MugError("--out is empty; give a folder (it is created if missing)")
    if out_root.exists() and not out_root.is_dir():
        raise MugError(f"--out {out_root}: is a file, not a folder; give a folder (it is created if missing)")
    try:
        out_root.mkdir(parents=True, exist_ok=True)
        probe_writable(out_root)
    except OSError as exc:
        raise MugError(f"--out {out_root}: cannot write there ({exc.strerror or exc}); choose a writable folder") \
            from exc
    for name in RESERVED_NAMES:
        if os.path.lexists(out_root / name) and not (out_root / name).is_file():
            raise MugError(f"--out {out_root}: {name} there is not a file (a folder of an older run?); move it away, "
                           "the run writes its failure list there")
    return out_root

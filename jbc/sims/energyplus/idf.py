"""A small, exact reader and writer of EnergyPlus IDF text.

An IDF file is a sequence of objects ``ClassName, field, field, ... ;``.
``!`` starts a comment running to the end of the line (IDF has no string
quoting, so commas and semicolons inside comments are text). The comment
``!- ...`` that follows a field on its line is that field's label (the last
field ended on that line); it is kept per field, other comments are dropped.
Files are read and written as Latin-1, a superset of the ASCII IDF editors write.

`Idf.parse` and `Idf.to_text` are inverse up to free comments and layout:
``Idf.parse(idf.to_text()) == idf`` for every parsed ``idf``.
"""

from __future__ import annotations

import os
import re
import tempfile
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

_SEPARATORS = re.compile(r"([,;])")
_COMMENT_COLUMN = 29
_FORBIDDEN = re.compile(r"[,;!\n\r]")


@dataclass
class IdfObject:
    """One IDF object: its class and its fields, each with its ``!-`` label.

    Attributes:
        cls: class name as written (``BuildingSurface:Detailed``).
        fields: values after the class name, stripped; blank fields are ``''``.
        comments: the ``!-`` label of each field (``''`` when none), same length
            as ``fields``.
    """

    cls: str
    fields: list[str] = field(default_factory=list)
    comments: list[str] = field(default_factory=list)

    def __post_init__(self):
        if len(self.comments) < len(self.fields):
            self.comments.extend([""] * (len(self.fields) - len(self.comments)))
        if len(self.comments) != len(self.fields):
            raise ValueError(f"{self.cls}: {len(self.comments)} comments for {len(self.fields)} fields")

    @property
    def name(self) -> str:
        """The first field (the name of most classes), or ``''``."""
        return self.get(0)

    def is_a(self, cls: str) -> bool:
        """Whether this object is of class ``cls`` (case-insensitive)."""
        return self.cls.lower() == cls.lower()

    def get(self, i: int, default: str = "") -> str:
        """Field ``i``, or ``default`` when the object has fewer fields."""
        return self.fields[i] if 0 <= i < len(self.fields) else default

    def set(self, i: int, value: str) -> None:
        """Set field ``i`` to ``value``, first extending with blank fields if needed."""
        if i < 0:
            raise ValueError(f"{self.cls}: field index must be >= 0, got {i}")
        if i >= len(self.fields):
            extra = i + 1 - len(self.fields)
            self.fields.extend([""] * extra)
            self.comments.extend([""] * extra)
        self.fields[i] = value

    def insert(self, i: int, value: str = "", comment: str = "") -> None:
        """Insert a field before index ``i`` (blank by default), shifting the rest."""
        self.fields.insert(i, value)
        self.comments.insert(i, comment)


@dataclass
class Idf:
    """An IDF model: its objects in file order."""

    objects: list[IdfObject] = field(default_factory=list)

    @classmethod
    def parse(cls, text: str) -> Idf:
        """The model written in ``text``; `ValueError` naming the line when malformed."""
        return cls(_parse(text))

    @classmethod
    def read(cls, path: str | os.PathLike) -> Idf:
        """The model in the file at ``path``."""
        return cls.parse(Path(path).read_text(encoding="latin-1"))

    def to_text(self, header: Iterable[str] = ()) -> str:
        """IDF text in EnergyPlus layout, after ``header`` lines written as ``! `` comments."""
        lines = [f"! {line}".rstrip() for text in header for line in text.splitlines() or [""]]
        if lines:
            lines.append("")
        for obj in self.objects:
            lines.extend(_format_object(obj))
            lines.append("")
        return "\n".join(lines)

    def write(self, path: str | os.PathLike, header: Iterable[str] = ()) -> Path:
        """Write `to_text` to ``path`` atomically (a temporary file, then a rename); returns the path."""
        return _write_atomic(Path(path), self.to_text(header))

    def objects_of(self, cls: str) -> list[IdfObject]:
        """The objects of class ``cls`` (case-insensitive), in file order."""
        key = cls.lower()
        return [o for o in self.objects if o.cls.lower() == key]

    def one(self, cls: str) -> IdfObject:
        """The single object of class ``cls``; `ValueError` when there are none or several."""
        found = self.objects_of(cls)
        if len(found) != 1:
            raise ValueError(f"expected exactly one {cls} object, found {len(found)}")
        return found[0]

    def find(self, cls: str, name: str) -> IdfObject | None:
        """The first object of class ``cls`` named ``name`` (both case-insensitive), or None."""
        key = name.lower()
        return next((o for o in self.objects_of(cls) if o.name.lower() == key), None)

    def remove(self, pred_or_cls: str | Callable[[IdfObject], bool]) -> list[IdfObject]:
        """Remove the objects of a class (a name) or matching a predicate; returns them."""
        pred = (lambda o: o.is_a(pred_or_cls)) if isinstance(pred_or_cls, str) else pred_or_cls
        removed = [o for o in self.objects if pred(o)]
        self.objects = [o for o in self.objects if not pred(o)]
        return removed

    def add(self, obj: IdfObject, after: IdfObject | None = None) -> IdfObject:
        """Insert ``obj`` right after the object ``after`` (by identity), or at the end; returns it."""
        if after is None:
            self.objects.append(obj)
            return obj
        for i, o in enumerate(self.objects):
            if o is after:
                self.objects.insert(i + 1, obj)
                return obj
        raise ValueError(f"{after.cls} {after.name!r} (the object to add after) is not in this model")

    @property
    def version(self) -> str:
        """The Version object's first field (``'9.5'``)."""
        return self.one("Version").get(0)

    def class_counts(self) -> dict[str, int]:
        """Number of objects per class, keyed by the class name as first written."""
        counts: dict[str, int] = {}
        spelling: dict[str, str] = {}
        for o in self.objects:
            key = spelling.setdefault(o.cls.lower(), o.cls)
            counts[key] = counts.get(key, 0) + 1
        return counts


def _write_atomic(path: Path, text: str, encoding: str = "latin-1") -> Path:
    mode = path.stat().st_mode & 0o777 if path.exists() else 0o644
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding=encoding, newline="\n") as f:
            f.write(text)
        os.chmod(tmp, mode)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def _parse(text: str) -> list[IdfObject]:
    objects: list[IdfObject] = []
    cls: str | None = None
    fields: list[str] = []
    comments: list[str] = []
    pending: list[str] = []
    start = 0
    for lineno, line in enumerate(text.splitlines(), start=1):
        bang = line.find("!")
        code, note = (line, None) if bang < 0 else (line[:bang], line[bang:])
        label_target: list[str] | None = None
        if "," not in code and ";" not in code:
            if code.strip():
                start = start or lineno
                pending.append(code.strip())
            continue
        parts = _SEPARATORS.split(code)
        for k in range(0, len(parts) - 1, 2):
            if parts[k].strip():
                pending.append(parts[k].strip())
            start = start or lineno
            token = " ".join(pending)
            pending = []
            if cls is None:
                if not token:
                    raise ValueError(f"line {lineno}: empty class name (a '{parts[k + 1]}' with nothing before it)")
                cls = token
                label_target = None
            else:
                fields.append(token)
                comments.append("")
                label_target = comments
            if parts[k + 1] == ";":
                objects.append(IdfObject(cls, fields, comments))
                cls, fields, comments, start = None, [], [], 0
        if parts[-1].strip():
            start = start or lineno
            pending.append(parts[-1].strip())
        if label_target is not None and note is not None and note.startswith("!-"):
            label_target[-1] = note[2:].strip()
    if cls is not None or pending:
        what = cls if cls is not None else " ".join(pending)
        raise ValueError(f"line {start}: {what!r} is not terminated by ';' before the end of the text")
    return objects


def _format_object(obj: IdfObject) -> list[str]:
    if not obj.fields:
        return [f"  {_checked(obj.cls, obj)};"]
    lines = [f"  {_checked(obj.cls, obj)},"]
    last = len(obj.fields) - 1
    for i, (value, comment) in enumerate(zip(obj.fields, obj.comments, strict=True)):
        line = f"    {_checked(value, obj)}{';' if i == last else ','}"
        if comment:
            if "\n" in comment or "\r" in comment:
                raise ValueError(f"{obj.cls} {obj.name!r}: comment {comment!r} holds a line break")
            pad = _COMMENT_COLUMN - len(line) if len(line) < _COMMENT_COLUMN else 2
            line = f"{line}{' ' * pad}!- {comment}"
        lines.append(line)
    return lines


def _checked(value: str, obj: IdfObject) -> str:
    if _FORBIDDEN.search(value) or value != value.strip():
        raise ValueError(f"{obj.cls} {obj.name!r}: value {value!r} cannot be written to IDF "
                         "(it holds ',', ';', '!', a line break or outer whitespace)")
    return value

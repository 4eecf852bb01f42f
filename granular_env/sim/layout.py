"""Named layouts of packed arrays: one declaration per array, from which the kernels' column
offsets, the Python views and the docs all come.

A packed array (a parameter row, a state row, a scratch block) keeps its fields side by side
so the compiled kernels read it fast; a `Layout` names them once, in order, with their widths:

    >>> ROW = Layout("row", pose=2, rate=2, speed=1)
    >>> ROW.pose, ROW.rate, ROW.speed, ROW.size        # first columns: numba constants
    (0, 2, 4, 5)
    >>> ROW.slice("rate")
    slice(2, 4, None)

Kernels bind the columns they read to module-level ints (`C_POSE = ROW.pose`), which numba
compiles as constants, so a named column costs nothing over a literal index.
"""

from __future__ import annotations


class Layout:
    """Consecutive named fields of one packed axis: `Layout(name, field=width, ...)`.

    Attribute `layout.field` is the field's first column (an int), `slice(field)` its columns,
    `width(field)` its width, `size` the total, and `table()` a markdown table for the docs.
    """

    def __init__(self, name: str, **widths: int) -> None:
        if not widths:
            raise ValueError(f"layout {name!r} needs at least one field")
        self.name = name
        self._fields: dict[str, tuple[int, int]] = {}
        start = 0
        for field, width in widths.items():
            if not isinstance(width, int) or isinstance(width, bool) or width < 1:
                raise ValueError(f"layout {name!r}: field {field!r} needs a positive int width, got {width!r}")
            self._fields[field] = (start, width)
            start += width
        self.size = start

    def __getattr__(self, field: str) -> int:
        fields = self.__dict__.get("_fields", {})
        if field in fields:
            return fields[field][0]
        raise AttributeError(f"layout {self.__dict__.get('name')!r} has no field {field!r}; fields: {list(fields)}")

    @property
    def fields(self) -> tuple[str, ...]:
        return tuple(self._fields)

    def width(self, field: str) -> int:
        return self._fields[field][1] if field in self._fields else self._missing(field)

    def slice(self, field: str) -> slice:
        if field not in self._fields:
            self._missing(field)
        start, width = self._fields[field]
        return slice(start, start + width)

    def _missing(self, field: str) -> int:
        raise KeyError(f"layout {self.name!r} has no field {field!r}; fields: {list(self._fields)}")

    def table(self) -> str:
        """A markdown table of the fields: name, columns."""
        lines = [f"| {self.name} | columns |", "|---|---|"]
        for field, (start, width) in self._fields.items():
            columns = str(start) if width == 1 else f"{start}-{start + width - 1}"
            lines.append(f"| {field} | {columns} |")
        return "\n".join(lines)

    def __repr__(self) -> str:
        body = ", ".join(f"{field}={width}" for field, (_, width) in self._fields.items())
        return f"Layout({self.name!r}, {body})"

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
compiles as constants, so a named column costs nothing over a literal index. A block whose
fields grow with the grid (a thread's scratch: so many (H, W) grids, a per-column vector) is a
`SizedLayout` of `Extent`s, read in compiled code with `block(array, span, H, W)`.

The simulator's packed arrays are declared in sim/packed.py.
"""

from __future__ import annotations

from numba import njit

from ..checks import is_int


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
            if not is_int(width) or width < 1:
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


class Extent(tuple):
    """A length that grows with the (H, W) grid: `cells` x H W + `rows` x H + `columns` x W +
    `fixed`. A plain 4-tuple, so numba compiles a module-level Extent as a constant."""

    def __new__(cls, cells: int = 0, rows: int = 0, columns: int = 0, fixed: int = 0) -> Extent:
        return super().__new__(cls, (cells, rows, columns, fixed))

    def plus(self, other: tuple) -> Extent:
        return Extent(*(a + b for a, b in zip(self, other)))

    def at(self, H: int, W: int) -> int:
        """The length for an (H, W) grid (`extent_at` in compiled code)."""
        return int(extent_at(tuple(self), H, W))


@njit(cache=True, inline="always")
def extent_at(form, H, W):
    """The length an `Extent` `form` has for an (H, W) grid."""
    return form[0] * H * W + form[1] * H + form[2] * W + form[3]


@njit(cache=True, inline="always")
def block(array, span, H, W):
    """The entries of a 1-D `array` that a `SizedLayout` field's `span` names, for an (H, W) grid."""
    start = extent_at(span[0], H, W)
    return array[start : start + extent_at(span[1], H, W)]


class SizedLayout:
    """A `Layout` whose fields' widths grow with the grid (`Extent`s): a scratch block of
    grids and per-column vectors. `span(field)` is (start, width), two Extents, for the
    compiled `block(array, span, H, W)`; `size` is the total Extent."""

    def __init__(self, name: str, **widths: Extent) -> None:
        if not widths:
            raise ValueError(f"layout {name!r} needs at least one field")
        self.name = name
        self._spans: dict[str, tuple[Extent, Extent]] = {}
        start = Extent()
        for field, width in widths.items():
            if not isinstance(width, Extent) or any(w < 0 for w in width) or not any(width):
                raise ValueError(f"layout {name!r}: field {field!r} needs a non-empty Extent, got {width!r}")
            self._spans[field] = (start, width)
            start = start.plus(width)
        self.size = start

    @property
    def fields(self) -> tuple[str, ...]:
        return tuple(self._spans)

    def span(self, field: str) -> tuple[tuple[int, ...], tuple[int, ...]]:
        """(start, width) of `field` as plain tuples (numba constants when bound at module level)."""
        if field not in self._spans:
            raise KeyError(f"layout {self.name!r} has no field {field!r}; fields: {list(self._spans)}")
        start, width = self._spans[field]
        return tuple(start), tuple(width)

    def slice(self, field: str, H: int, W: int) -> slice:
        start, width = (Extent(*e) for e in self.span(field))
        return slice(start.at(H, W), start.at(H, W) + width.at(H, W))

    def __repr__(self) -> str:
        return f"SizedLayout({self.name!r}, {', '.join(self._spans)})"

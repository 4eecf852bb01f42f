"""The codebase's shape (issue 13): no library file over 450 lines, no function over 60, and
no literal index into the observation state or a packed array outside its layout's module.

The limits keep each file one concern and each function one idea a reader can hold; the
index rule keeps a column's meaning in one declaration (granular_env/sim/layout.py's
`Layout`s, granular_env/observation.py's OBS_STATE), so growing a layout cannot silently
shift a reader. Tests and scripts are exempt (issue 13).
"""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SOURCES = sorted(p for d in ("granular_env", "agents") for p in (ROOT / d).rglob("*.py"))
MAX_FILE_LINES = 450
MAX_FUNCTION_LINES = 60
# Names the packed arrays go by in the kernels and their callers; an int literal (or a slice
# of them) indexing one of these is a column read by number.
PACKED = {
    "grid",
    "grids",
    "action",
    "actions",
    "state",
    "states",
    "row",
    "rows",
    "params",
    "param",
    "consts",
    "obs_consts",
    "task_consts",
    "volumes",
    "flight",
    "flights",
    "ledger",
    "extras",
    "goal_state",
    "task_state",
    "scratch",
    "regions",
    "geometry",
    "totals",
    "outputs",
    "table",
    "values",
}
LAYOUT_MODULES = {"granular_env/sim/layout.py", "granular_env/observation.py"}


def _name(path: Path) -> str:
    return path.relative_to(ROOT).as_posix()


# Batched arrays (env first): a lone int picks an env (`actions[0]`: the one env's action), so
# only the later axes of a tuple index are columns.
BATCHED = {"actions", "grid", "grids"}


def _column_read(node: ast.Subscript) -> bool:
    name = _subscripted_name(node)
    if name in BATCHED:
        return isinstance(node.slice, ast.Tuple) and _literal_index(node.slice)
    return name in PACKED and _literal_index(node.slice)


def _literal_index(node: ast.AST) -> bool:
    """An index that names a column by number: an int literal, a slice of int literals, or a
    tuple holding one (`a[:, 3]`, `a[b, 6:8]`)."""
    if isinstance(node, ast.Constant):
        return isinstance(node.value, int) and not isinstance(node.value, bool)
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):
        return False  # a[-1]: the last element, not a column
    if isinstance(node, ast.Slice):
        ends = [e for e in (node.lower, node.upper) if e is not None]
        return (
            bool(ends)
            and all(isinstance(e, ast.Constant) and isinstance(e.value, int) for e in ends)
            and any(
                e.value != 0
                for e in ends  # a[0:] / a[:0] are not columns  # type: ignore[union-attr]
            )
        )
    if isinstance(node, ast.Tuple):
        return any(_literal_index(e) for e in node.elts[1:])  # the first axis is the env / the row
    return False


def _subscripted_name(node: ast.Subscript) -> str | None:
    value = node.value
    if isinstance(value, ast.Name):
        return value.id
    if isinstance(value, ast.Attribute):
        return value.attr.lstrip("_")
    if isinstance(value, ast.Subscript) and isinstance(value.slice, ast.Constant) and value.slice.value == "state":
        return "state"  # obs["state"][...]
    return None


@pytest.mark.parametrize("path", SOURCES, ids=_name)
def test_file_length(path):
    lines = len(path.read_text().splitlines())
    assert lines <= MAX_FILE_LINES, f"{_name(path)}: {lines} lines (at most {MAX_FILE_LINES}): split it by concern"


@pytest.mark.parametrize("path", SOURCES, ids=_name)
def test_function_length(path):
    tree = ast.parse(path.read_text())
    long = [
        f"{node.name} ({node.end_lineno - node.lineno + 1} lines, line {node.lineno})"
        for node in ast.walk(tree)
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))
        and node.end_lineno - node.lineno + 1 > MAX_FUNCTION_LINES
    ]
    assert not long, f"{_name(path)}: functions over {MAX_FUNCTION_LINES} lines: {long}"


def _column_reads(tree: ast.AST) -> list[ast.Subscript]:
    """The subscripts in `tree` that read a packed array's column by number."""
    return [node for node in ast.walk(tree) if isinstance(node, ast.Subscript) and _column_read(node)]


@pytest.mark.parametrize("path", [p for p in SOURCES if _name(p) not in LAYOUT_MODULES], ids=_name)
def test_no_literal_column_index(path):
    hits = [f"line {node.lineno}: {ast.unparse(node)}" for node in _column_reads(ast.parse(path.read_text()))]
    assert not hits, f"{_name(path)}: packed arrays indexed by number (name the column in its layout): {hits}"


def test_the_index_check_catches_a_literal():
    assert len(_column_reads(ast.parse("state[:, 6:8] + row[3] + obs['state'][9] + grid[:, 2]"))) == 4
    assert not _column_reads(
        ast.parse("state[:, OBS_GOAL] + row[C_POSE + k] + heights[0] + row[-1] + state[b] + actions[0]")
    )

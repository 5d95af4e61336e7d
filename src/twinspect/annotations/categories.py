"""The hierarchical, extensible defect category tree (paper §3.2, Fig. 2b).

The built-in tree has two roots, ``structural`` (drawn as pixel masks) and ``logical`` (drawn as
polygons), with the sub-categories of the paper below them. A dataset may add nodes in
``DATASET/defect_categories.json``: a JSON list of ``{"id", "name", "parent"}`` where ``parent`` is the
name (str) or id (int) of an existing node, e.g. ``{"id": 9, "name": "scratch", "parent": "structural"}``.
A new root needs ``"parent": null`` and a ``"geometry"`` (``"mask"`` or ``"polygon"``); every other node
inherits the geometry of its root.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from functools import lru_cache
from importlib import resources
from numbers import Integral
from pathlib import Path
from typing import Any, TypeGuard, cast

from twinspect.annotations.issues import ValidationIssue, raise_if_issues
from twinspect.annotations.schema import MAX_ID, Category, Geometry
from twinspect.core.errors import AnnotationError

__all__ = ["CategoryTree", "USER_CATEGORIES_FILE", "check_category_file"]

USER_CATEGORIES_FILE = "defect_categories.json"
"""Name of the optional file, at the dataset root, that adds category nodes."""

_DEFAULT_FILE = "default_categories.json"
_DEFAULT_LABEL = "twinspect/annotations/default_categories.json"
_NODE_KEYS = ("id", "name", "parent", "geometry")
_GEOMETRIES = ("mask", "polygon")


@dataclass(frozen=True)
class _Node:
    """A category node as written in a file, before its parent is resolved."""

    id: int
    name: str
    parent: int | str | None
    geometry: str | None
    file: str
    index: int

    def label(self) -> str:
        return f"category {self.name!r} (id {self.id})"


def _is_int(value: object) -> TypeGuard[Integral]:
    return isinstance(value, Integral) and not isinstance(value, bool)


def _parse_nodes(raw: Any, file: str) -> tuple[list[_Node], list[ValidationIssue]]:
    """Check the shape of a list of category nodes."""
    if not isinstance(raw, list):
        got = type(raw).__name__
        return [], [ValidationIssue(file, "(root)", f"expected a JSON list of category nodes, got {got}")]
    nodes: list[_Node] = []
    issues: list[ValidationIssue] = []
    for index, entry in enumerate(raw):
        where = f"[{index}]"
        if not isinstance(entry, dict):
            msg = f"expected an object {{id, name, parent}}, got {type(entry).__name__} {entry!r}"
            issues.append(ValidationIssue(file, where, msg))
            continue
        bad = False
        for key in sorted(set(entry) - set(_NODE_KEYS)):
            msg = f"unknown key {key!r}; expected only {', '.join(_NODE_KEYS)}"
            issues.append(ValidationIssue(file, f"{where}.{key}", msg))
            bad = True
        ident: Any = entry.get("id")
        name: Any = entry.get("name")
        if not _is_int(ident) or not 1 <= int(ident) <= MAX_ID:
            msg = f"expected an integer from 1 to {MAX_ID}, got {ident!r}"
            issues.append(ValidationIssue(file, f"{where}.id", msg))
            bad = True
        if not isinstance(name, str) or not name.strip():
            issues.append(ValidationIssue(file, f"{where}.name", f"expected a non-empty string, got {name!r}"))
            bad = True
        if "parent" not in entry:
            msg = "missing field; expected the name or id of an existing category (null for a new root)"
            issues.append(ValidationIssue(file, f"{where}.parent", msg))
            bad = True
        parent = entry.get("parent")
        if parent is not None and not (_is_int(parent) or isinstance(parent, str)):
            msg = f"expected the name (str) or id (int) of an existing category, got {parent!r}"
            issues.append(ValidationIssue(file, f"{where}.parent", msg))
            bad = True
        geometry = entry.get("geometry")
        if geometry is not None and geometry not in _GEOMETRIES:
            msg = f"expected one of {list(_GEOMETRIES)}, got {geometry!r}"
            issues.append(ValidationIssue(file, f"{where}.geometry", msg))
            bad = True
        if not bad:
            nodes.append(_Node(int(ident), name, parent, geometry, file, index))
    return nodes, issues


def _find_cycles(parent_of: Mapping[int, int | None]) -> list[list[int]]:
    """Cycles of the parent relation, each as the ids along it, starting from its smallest id."""
    cycles: list[list[int]] = []
    done: set[int] = set()
    for start in sorted(parent_of):
        path: list[int] = []
        on_path: set[int] = set()
        node: int | None = start
        while node is not None and node in parent_of and node not in done and node not in on_path:
            path.append(node)
            on_path.add(node)
            node = parent_of[node]
        if node is not None and node in on_path:
            cycle = path[path.index(node) :]
            first = cycle.index(min(cycle))
            cycles.append(cycle[first:] + cycle[:first])
        done.update(path)
    return cycles


def _resolve(nodes: list[_Node]) -> tuple[tuple[Category, ...], list[ValidationIssue]]:
    """Resolve parents, roots and geometries of parsed nodes; collect every problem."""
    issues: list[ValidationIssue] = []
    by_id: dict[int, _Node] = {}
    by_name: dict[str, _Node] = {}
    for node in nodes:
        if node.id in by_id:
            other = by_id[node.id]
            msg = f"{node.label()}: duplicate id; expected a new id, got {node.id} already used by {other.name!r}"
            issues.append(ValidationIssue(node.file, f"[{node.index}].id", msg))
            continue
        if node.name in by_name:
            other = by_name[node.name]
            msg = (
                f"{node.label()}: duplicate name; expected a new name, got {node.name!r} already used by id "
                f"{other.id}"
            )
            issues.append(ValidationIssue(node.file, f"[{node.index}].name", msg))
            continue
        by_id[node.id] = node
        by_name[node.name] = node

    parent_of: dict[int, int | None] = {}
    for node in by_id.values():
        if node.parent is None:
            parent_of[node.id] = None
            if node.geometry is None:
                msg = f"{node.label()}: a root needs a geometry; expected one of {list(_GEOMETRIES)}, got none"
                issues.append(ValidationIssue(node.file, f"[{node.index}].geometry", msg))
            continue
        # parents were checked to be an int or a str, so what is not an int is a name
        target = by_id.get(int(node.parent)) if _is_int(node.parent) else by_name.get(cast(str, node.parent))
        if target is None:
            known = ", ".join(sorted(by_name))
            msg = (
                f"{node.label()}: unknown parent; expected the name or id of an existing category "
                f"({known}), got {node.parent!r}"
            )
            issues.append(ValidationIssue(node.file, f"[{node.index}].parent", msg))
            continue
        parent_of[node.id] = target.id

    for cycle in _find_cycles(parent_of):
        names = " -> ".join(by_id[i].name for i in [*cycle, cycle[0]])
        first = by_id[cycle[0]]
        msg = (
            f"category cycle {names}; expected every category to lead up to a root "
            f"(parent null), got a loop through {', '.join(repr(by_id[i].name) for i in cycle)}"
        )
        issues.append(ValidationIssue(first.file, f"[{first.index}].parent", msg))
    if issues:
        return (), issues

    def root_of(ident: int) -> _Node:
        while parent_of[ident] is not None:
            ident = parent_of[ident]  # type: ignore[assignment]
        return by_id[ident]

    categories: list[Category] = []
    for node in by_id.values():
        root = root_of(node.id)
        if node.geometry is not None and node.geometry != root.geometry:
            msg = (
                f"{node.label()}: geometry is inherited from root {root.name!r}; expected "
                f"{root.geometry!r} or no geometry, got {node.geometry!r}"
            )
            issues.append(ValidationIssue(node.file, f"[{node.index}].geometry", msg))
            continue
        categories.append(
            Category(
                id=node.id,
                name=node.name,
                supercategory=root.name,
                parent_id=parent_of[node.id],
                geometry=root.geometry,  # type: ignore[arg-type]
            )
        )
    return tuple(sorted(categories, key=lambda c: c.id)), issues


@lru_cache(maxsize=1)
def _default_nodes() -> tuple[_Node, ...]:
    text = resources.files("twinspect.annotations").joinpath(_DEFAULT_FILE).read_text(encoding="utf-8")
    nodes, issues = _parse_nodes(json.loads(text), _DEFAULT_LABEL)
    raise_if_issues(issues)
    return tuple(nodes)


def _read_user_nodes(user_file: Path) -> tuple[list[_Node], list[ValidationIssue]]:
    file = str(user_file)
    if not user_file.is_file():
        return [], [ValidationIssue(file, "(file)", "expected a JSON file of category nodes, got no such file")]
    from twinspect.io.jsonio import load_json

    try:
        raw = load_json(user_file, error=AnnotationError, what="category file")
    except AnnotationError as exc:
        problem = str(exc).removeprefix(f"{file}: ")
        return [], [ValidationIssue(file, "(file)", f"expected a readable JSON file, got: {problem}")]
    return _parse_nodes(raw, file)


def check_category_file(
    user_file: str | os.PathLike[str] | None,
) -> tuple[CategoryTree | None, tuple[ValidationIssue, ...]]:
    """Build the default tree extended by ``user_file``, collecting problems instead of raising.

    Parameters
    ----------
    user_file : path or None
        A ``defect_categories.json``; ``None`` for the default tree alone.

    Returns
    -------
    tree : CategoryTree or None
        The tree, or ``None`` when there are issues.
    issues : tuple of ValidationIssue
        Every problem found (duplicate ids or names, unknown parents, cycles, bad geometry).
    """
    nodes = list(_default_nodes())
    issues: list[ValidationIssue] = []
    if user_file is not None:
        user_nodes, issues = _read_user_nodes(Path(user_file))
        nodes.extend(user_nodes)
    categories, resolve_issues = _resolve(nodes)
    issues.extend(resolve_issues)
    if issues:
        return None, tuple(issues)
    return CategoryTree(categories), ()


@dataclass(frozen=True)
class CategoryTree:
    """Resolved defect category tree: lookup by id or name, ancestry, geometry.

    Build it with :meth:`default`, :meth:`load` or :meth:`for_dataset` rather than directly.

    Parameters
    ----------
    categories : tuple of Category
        Every node, with ``parent_id``, ``supercategory`` and ``geometry`` resolved.
    """

    categories: tuple[Category, ...]
    _by_id: dict[int, Category] = field(init=False, repr=False, compare=False)
    _by_name: dict[str, Category] = field(init=False, repr=False, compare=False)
    _children: dict[int, tuple[Category, ...]] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        cats = tuple(sorted(self.categories, key=lambda c: c.id))
        by_id = {c.id: c for c in cats}
        by_name = {c.name: c for c in cats}
        if len(by_id) != len(cats) or len(by_name) != len(cats):
            raise AnnotationError(f"category tree: expected unique ids and names, got {[c.name for c in cats]}")
        children: dict[int, list[Category]] = {c.id: [] for c in cats}
        for cat in cats:
            if cat.parent_id is not None:
                if cat.parent_id not in by_id:
                    raise AnnotationError(
                        f"category tree: {cat.name!r} parent_id: expected an id in the tree, got {cat.parent_id}"
                    )
                children[cat.parent_id].append(cat)
        object.__setattr__(self, "categories", cats)
        object.__setattr__(self, "_by_id", by_id)
        object.__setattr__(self, "_by_name", by_name)
        object.__setattr__(self, "_children", {k: tuple(v) for k, v in children.items()})

    # --- construction -------------------------------------------------------------------------
    @classmethod
    def default(cls) -> CategoryTree:
        """The built-in tree (structural: deformation, crack; logical: existence, position, type, color)."""
        return _default_tree()

    @classmethod
    def load(cls, user_file: str | os.PathLike[str] | None = None) -> CategoryTree:
        """The default tree extended by the nodes of ``user_file`` (a ``defect_categories.json``).

        Raises
        ------
        AnnotationError
            Listing every problem of the file: duplicate ids or names, unknown parent, cycles.
        """
        tree, issues = check_category_file(user_file)
        raise_if_issues(issues)
        return tree  # type: ignore[return-value]

    @classmethod
    def for_dataset(cls, root: str | os.PathLike[str]) -> CategoryTree:
        """The tree of the dataset at ``root``: default, plus ``root/defect_categories.json`` if present."""
        user_file = Path(root) / USER_CATEGORIES_FILE
        return cls.load(user_file if user_file.is_file() else None)

    def with_nodes(self, nodes: Iterable[Mapping[str, Any]], file: str = "<nodes>") -> CategoryTree:
        """A new tree with user nodes (``{"id", "name", "parent"}`` mappings) added to this one."""
        existing = [
            _Node(c.id, c.name, c.parent_id, c.geometry if c.parent_id is None else None, "<tree>", i)
            for i, c in enumerate(self.categories)
        ]
        parsed, issues = _parse_nodes([dict(n) for n in nodes], file)
        categories, resolve_issues = _resolve(existing + parsed)
        raise_if_issues([*issues, *resolve_issues])
        return CategoryTree(categories)

    # --- lookup -------------------------------------------------------------------------------
    def get(self, key: int | str) -> Category:
        """The category with id ``key`` (int) or name ``key`` (str).

        Raises
        ------
        AnnotationError
            When no such category exists (the message lists the known names).
        """
        found = self._by_id.get(int(key)) if _is_int(key) else self._by_name.get(key)  # type: ignore[arg-type]
        if found is None:
            known = ", ".join(f"{c.id}={c.name}" for c in self.categories)
            raise AnnotationError(f"category: expected an id or name of the tree ({known}), got {key!r}")
        return found

    def __getitem__(self, key: int | str) -> Category:
        return self.get(key)

    def __contains__(self, key: object) -> bool:
        if _is_int(key):
            return int(key) in self._by_id
        return isinstance(key, str) and key in self._by_name

    def __iter__(self) -> Iterator[Category]:
        return iter(self.categories)

    def __len__(self) -> int:
        return len(self.categories)

    @property
    def ids(self) -> tuple[int, ...]:
        """All category ids, ascending."""
        return tuple(self._by_id)

    @property
    def names(self) -> tuple[str, ...]:
        """All category names, by ascending id."""
        return tuple(c.name for c in self.categories)

    @property
    def roots(self) -> tuple[Category, ...]:
        """The root categories (``structural``, ``logical`` and any user root)."""
        return tuple(c for c in self.categories if c.parent_id is None)

    @property
    def leaf_names(self) -> tuple[str, ...]:
        """Names of the categories without children, by ascending id."""
        return tuple(c.name for c in self.categories if not self._children[c.id])

    # --- ancestry -----------------------------------------------------------------------------
    def parent_of(self, key: int | str) -> Category | None:
        """The parent of a category, ``None`` for a root."""
        cat = self.get(key)
        return None if cat.parent_id is None else self._by_id[cat.parent_id]

    def ancestors(self, key: int | str) -> tuple[Category, ...]:
        """Ancestors of a category from its parent up to its root (empty for a root)."""
        out: list[Category] = []
        parent = self.parent_of(key)
        while parent is not None:
            out.append(parent)
            parent = self.parent_of(parent.id)
        return tuple(out)

    def root_of(self, key: int | str) -> Category:
        """The root ancestor of a category (the category itself for a root)."""
        ancestors = self.ancestors(key)
        return ancestors[-1] if ancestors else self.get(key)

    def geometry_of(self, key: int | str) -> Geometry:
        """``"mask"`` (RLE) or ``"polygon"``: the geometry of the category's root."""
        return self.get(key).geometry

    def children(self, key: int | str) -> tuple[Category, ...]:
        """Direct children of a category, by ascending id."""
        return self._children[self.get(key).id]

    def descendants(self, key: int | str) -> tuple[Category, ...]:
        """All categories below ``key`` (not ``key`` itself), depth first, children by ascending id."""
        out: list[Category] = []
        stack = list(reversed(self.children(key)))
        while stack:
            cat = stack.pop()
            out.append(cat)
            stack.extend(reversed(self._children[cat.id]))
        return tuple(out)

    def is_under(self, key: int | str, ancestor: int | str) -> bool:
        """Whether ``key`` is ``ancestor`` or one of its descendants."""
        target = self.get(ancestor).id
        return self.get(key).id == target or any(a.id == target for a in self.ancestors(key))

    def to_coco(self) -> list[dict[str, Any]]:
        """The tree as a COCO ``categories`` list (``id, name, supercategory, parent_id, geometry``)."""
        return [c.model_dump(mode="json") for c in self.categories]


@lru_cache(maxsize=1)
def _default_tree() -> CategoryTree:
    categories, issues = _resolve(list(_default_nodes()))
    raise_if_issues(issues)
    return CategoryTree(categories)

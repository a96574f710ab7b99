"""Reading config files: YAML 1.2 scalars, bounded alias expansion, errors with line numbers.

PyYAML resolves plain scalars by YAML 1.1: ``010`` is the octal 8, ``1e-300``
(no dot) a string, ``yes``/``no``/``on``/``off`` booleans. A config holds
frame names (often zero-padded numbers) and small tolerances, so the
workflow reads its config files with :class:`ConfigLoader`, which resolves
plain scalars by the YAML 1.2 core schema, with one rule for frame names: a
decimal number with a leading zero (``010``) stays the string ``'010'``.

A document that expands to more than :data:`MAX_NODES` nodes (aliases
counted at every place they are used) is refused before anything walks it:
ten nested aliases of ten entries each, a few hundred bytes, would otherwise
expand to 10^10 values in the validation.
"""

from __future__ import annotations

import os
import re

import yaml

#: Most nodes a config document may expand to, every use of an alias counted
#: with its whole subtree. The demo's config has about 60; a dataset with a
#: hundred targets, each with its 4x4 transform, about 3000.
MAX_NODES = 100_000

#: Most aliases (``*name``) a config document may hold.
MAX_ALIASES = 1000

class ConfigLoader(yaml.SafeLoader):
    """A safe YAML loader with the YAML 1.2 core schema's plain scalars and limits on alias expansion.

    - booleans: ``true``/``false`` (any case of ``True``, ``TRUE``) only;
      ``yes``, ``no``, ``on``, ``off`` are strings;
    - integers: decimal (``-12``), ``0o17``, ``0x1f``; a decimal with a
      leading zero (``010``) is a string, as frame names are;
    - floats: ``1.5``, ``1e-300``, ``.5``, ``.inf``, ``.nan``;
    - ``null``, ``~`` and the empty value are None; dates (``2024-01-01``)
      are strings.
    """

    def compose_document(self):
        node = super().compose_document()
        check_expansion(node, getattr(self, "name", "<config>"))
        return node


# the 1.1 resolvers of bool, int, float and timestamp go; the 1.2 core schema's come in
ConfigLoader.yaml_implicit_resolvers = {
    first: [(tag, regexp) for tag, regexp in resolvers if tag not in (
        "tag:yaml.org,2002:bool", "tag:yaml.org,2002:int", "tag:yaml.org,2002:float", "tag:yaml.org,2002:timestamp")]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
}
ConfigLoader.add_implicit_resolver("tag:yaml.org,2002:bool", re.compile(r"^(?:true|True|TRUE|false|False|FALSE)$"), list("tTfF"))
ConfigLoader.add_implicit_resolver(
    "tag:yaml.org,2002:int", re.compile(r"^(?:[-+]?(?:0|[1-9][0-9]*)|0o[0-7]+|0x[0-9a-fA-F]+)$"), list("-+0123456789")
)
ConfigLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^(?:(?![-+]?[0-9]+$)[-+]?(?:\.[0-9]+|[0-9]+(?:\.[0-9]*)?)(?:[eE][-+]?[0-9]+)?|[-+]?\.(?:inf|Inf|INF)|\.(?:nan|NaN|NAN))$"),
    list("-+.0123456789"),
)


def _construct_int(loader, node):
    text = loader.construct_scalar(node)
    if text.startswith("0o"):
        return int(text[2:], 8)
    if text.startswith("0x"):
        return int(text[2:], 16)
    return int(text)


def _construct_float(loader, node):
    text = loader.construct_scalar(node).lower()
    if text.endswith(".inf"):
        return float("-inf") if text.startswith("-") else float("inf")
    if text == ".nan":
        return float("nan")
    return float(text)


def _construct_bool(loader, node):
    return loader.construct_scalar(node).lower() == "true"


ConfigLoader.add_constructor("tag:yaml.org,2002:int", _construct_int)
ConfigLoader.add_constructor("tag:yaml.org,2002:float", _construct_float)
ConfigLoader.add_constructor("tag:yaml.org,2002:bool", _construct_bool)


def check_expansion(node, name: str = "<config>", *, max_nodes: int = MAX_NODES, max_aliases: int = MAX_ALIASES) -> int:
    """Number of nodes ``node`` expands to, after checking the bounds.

    Each node is visited once (its expanded size is remembered), so a bomb
    of nested aliases costs as much as its text.

    Raises
    ------
    ValueError
        Naming the file, when the document holds more than ``max_aliases``
        alias uses or expands to more than ``max_nodes`` nodes.
    """
    if node is None:
        return 0
    refs = _alias_uses(node)
    if refs > max_aliases:
        raise ValueError(f"config file {name}: it uses aliases ('*name') {refs} times, more than {max_aliases}; write the values out")
    sizes: dict[int, int] = {}
    open_: set[int] = set()  # nodes whose subtree is being sized: meeting one again is a cycle
    stack = [(node, False)]
    while stack:
        n, done = stack.pop()
        if id(n) in sizes:
            continue
        children = _children(n)
        if not done:
            if id(n) in open_:
                raise ValueError(f"config file {name}: an alias ('*name') refers to a value that contains it; write the values out")
            open_.add(id(n))
            stack.append((n, True))
            stack.extend((c, False) for c in children if id(c) not in sizes)
            continue
        sizes[id(n)] = 1 + sum(sizes[id(c)] for c in children)
        if sizes[id(n)] > max_nodes:
            raise ValueError(
                f"config file {name}: it expands to more than {max_nodes} values (its aliases, '*name', repeat "
                "large parts of it); write the values out or use fewer aliases"
            )
    return sizes[id(node)]


def _children(node) -> list:
    if isinstance(node, yaml.SequenceNode):
        return node.value
    if isinstance(node, yaml.MappingNode):
        return [x for pair in node.value for x in pair]
    return []


def _alias_uses(node) -> int:
    """How many times a node of the graph is reached again (an alias use)."""
    seen: set[int] = set()
    uses = 0
    stack = [node]
    while stack:
        n = stack.pop()
        if id(n) in seen:
            uses += 1
            continue
        seen.add(id(n))
        stack.extend(_children(n))
    return uses


def load_text(text: str, name: str = "<config>"):
    """The data of one YAML (or JSON) document, read with :class:`ConfigLoader`.

    Raises
    ------
    ValueError
        Naming ``name``, the line and the column of a syntax error, or the
        bound of :func:`check_expansion` that the document exceeds.
    """
    loader = ConfigLoader(text)
    loader.name = name
    try:
        return loader.get_single_data()
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark is not None else "somewhere"
        what = exc.problem or exc.context or "a syntax error"
        raise ValueError(
            f"config file {name} is not valid YAML at {where}: {what}; fix that line (indent with spaces, "
            "not tabs; quote values holding ': ' or '#')"
        ) from None
    except yaml.YAMLError as exc:
        raise ValueError(f"config file {name} is not valid YAML ({str(exc)[:200]}); fix it") from None
    finally:
        loader.dispose()


def load_file(path: str | os.PathLike):
    """The data of the config file ``path`` (see :func:`load_text`); an empty file gives ``{}``.

    Raises
    ------
    ValueError
        The file cannot be read (naming it and the reason), is not valid
        YAML (naming the line), exceeds the expansion bounds, or does not
        hold a mapping at its top level.
    """
    try:
        with open(path, encoding="utf-8") as fh:
            text = fh.read()
    except OSError as exc:
        raise ValueError(f"config file {path} cannot be read ({exc.strerror}); check the path given to --configfile") from None
    except UnicodeDecodeError as exc:
        raise ValueError(f"config file {path} is not UTF-8 text (byte {exc.start}); save it as UTF-8") from None
    data = load_text(text, str(path))
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ValueError(f"config file {path} holds a {type(data).__name__}, not a mapping of keys; start it with e.g. 'datasets:'")
    return data


def merge(base: dict, over) -> dict:
    """``base`` updated by ``over`` key by key, mappings recursively (as Snakemake merges config files); in place."""
    for key, value in dict(over or {}).items():
        if isinstance(value, dict) and isinstance(base.get(key), dict):
            merge(base[key], value)
        else:
            base[key] = value
    return base


def user_config(configfiles, overrides=None) -> dict:
    """The user's config: every file of ``configfiles`` read by :func:`load_file` and merged in order, then ``overrides``.

    The workflow reads the files given to ``--configfile`` itself, so that
    they get this module's YAML 1.2 scalars and bounds; ``overrides`` are
    the ``--config key=value`` pairs as Snakemake parsed them.
    """
    out: dict = {}
    for path in configfiles:
        merge(out, load_file(path))
    return merge(out, overrides)

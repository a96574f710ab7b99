"""Values in error messages: a bounded ``repr`` and the values a schema allows, in words.

Used by the settings' own checks and by the config validation (:mod:`transplant.cli.config`).
"""

from __future__ import annotations

import reprlib


#: Longest value shown in a message.
MAX_SHOWN = 120

_SHORT = reprlib.Repr()
_SHORT.maxstring = _SHORT.maxother = 60
_SHORT.maxlist = _SHORT.maxtuple = _SHORT.maxdict = 6
_SHORT.maxlevel = 3


def short(value, limit: int = MAX_SHOWN) -> str:
    """``repr(value)`` bounded to ``limit`` characters, whatever the value's size.

    Strings are cut at the end only (a file name keeps its folder); lists
    and mappings show their first items.

    Examples
    --------
    >>> short(list(range(1000)))
    '[0, 1, 2, 3, 4, 5, ...]'
    """
    text = repr(value) if isinstance(value, str) and len(value) <= limit else _SHORT.repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def allowed(schema: dict) -> str:
    """The values a schema allows, in words (for error messages).

    Examples
    --------
    >>> allowed({"anyOf": [{"type": "integer", "minimum": 1}, {"const": "auto"}]})
    "a whole number >= 1, or 'auto'"
    >>> allowed({"type": ["number", "null"], "exclusiveMinimum": 0})
    'a number > 0, or null'
    """
    for key in ("anyOf", "oneOf"):
        if key in schema:
            return ", or ".join(allowed(sub) for sub in schema[key])
    if "const" in schema:
        return short(schema["const"])
    if "enum" in schema:
        return "one of " + ", ".join(short(v) for v in schema["enum"])
    types = schema.get("type", [])
    types = [types] if isinstance(types, str) else list(types)
    words = {"integer": "a whole number", "number": "a number", "string": "a text", "boolean": "true or false",
             "array": "a list", "object": "a mapping"}
    bounds = [f"{op} {schema[k]}" for k, op in (("minimum", ">="), ("exclusiveMinimum", ">"), ("maximum", "<="),
                                                  ("exclusiveMaximum", "<")) if k in schema]
    main = [f"{words.get(t, t)}{' ' + ' and '.join(bounds) if bounds else ''}" for t in types if t != "null"]
    return ", or ".join(main + (["null"] if "null" in types else [])) or "a value the schema describes"

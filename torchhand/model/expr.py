"""Tiny parser for the linear expressions model files use.

Grammar (whitespace free-form)::

    expr  := term (("+" | "-") term)*
    term  := ["-"] (number ["*"] name | name | number)
    rule  := expr "in" "[" number "," number "]"
           | "|" expr "|" "<=" number
           | expr ("<=" | ">=") number
           | number "<=" expr "<=" number

``parse_linear("-0.25 rw + 3")`` gives ``({"rw": -0.25}, 3.0)``.
"""

from __future__ import annotations

import math
import re

__all__ = ["parse_linear", "parse_rule"]

_TOKEN = re.compile(r"\s*(?:(\d+\.?\d*(?:[eE][-+]?\d+)?|\.\d+(?:[eE][-+]?\d+)?)|([A-Za-z_]\w*)|(<=|>=|[-+*\[\],|]))")


def _tokens(text: str) -> list[str]:
    pos, out = 0, []
    text = text.strip()
    while pos < len(text):
        m = _TOKEN.match(text, pos)
        if not m or m.end() == pos:
            raise ValueError(f"unexpected character {text[pos]!r} at position {pos}")
        out.append(m.group(m.lastindex))
        pos = m.end()
    return out


def _is_number(tok: str) -> bool:
    try:
        float(tok)
    except ValueError:
        return False
    return True


def parse_linear(text: str | float | int) -> tuple[dict[str, float], float]:
    """Parse a linear expression into ``(coefficients by name, constant)``."""
    if isinstance(text, (int, float)):
        return {}, float(text)
    toks = _tokens(str(text))
    coefs: dict[str, float] = {}
    const = 0.0
    i, sign, expect_term = 0, 1.0, True
    while i < len(toks):
        t = toks[i]
        if t in "+-" and expect_term:
            sign *= -1.0 if t == "-" else 1.0
            i += 1
            continue
        if not expect_term:
            if t not in "+-":
                raise ValueError(f"expected '+' or '-' before {t!r}")
            sign = -1.0 if t == "-" else 1.0
            expect_term = True
            i += 1
            continue
        if _is_number(t):
            val = float(t)
            nxt = toks[i + 1] if i + 1 < len(toks) else None
            if nxt == "*":
                if i + 2 >= len(toks) or _is_number(toks[i + 2]) or not toks[i + 2][0].isalpha():
                    raise ValueError(f"expected a name after '{t} *'")
                nxt, i = toks[i + 2], i + 1
            if nxt is not None and nxt[0].isalpha() or (nxt or "").startswith("_"):
                coefs[nxt] = coefs.get(nxt, 0.0) + sign * val
                i += 2
            else:
                const += sign * val
                i += 1
        elif t[0].isalpha() or t[0] == "_":
            coefs[t] = coefs.get(t, 0.0) + sign
            i += 1
        else:
            raise ValueError(f"unexpected {t!r}")
        sign, expect_term = 1.0, False
    if expect_term:
        raise ValueError("expression ends with an operator" if toks else "empty expression")
    return coefs, const


def parse_rule(text: str) -> tuple[dict[str, float], float, float]:
    """Parse a constraint rule into ``(coefficients, lower, upper)`` over ``expr - constant``."""
    s = str(text).strip()
    m = re.fullmatch(r"(.+?)\s+in\s*\[\s*([^,\]]+)\s*,\s*([^\]]+)\]", s)
    if m:
        c, k = parse_linear(m.group(1))
        lo, hi = parse_linear(m.group(2)), parse_linear(m.group(3))
        if lo[0] or hi[0]:
            raise ValueError("interval bounds must be numbers")
        return c, lo[1] - k, hi[1] - k
    m = re.fullmatch(r"\|(.+)\|\s*<=\s*(.+)", s)
    if m:
        c, k = parse_linear(m.group(1))
        bound = parse_linear(m.group(2))
        if bound[0] or k:
            raise ValueError("use |expr| <= number with no constant inside the bars")
        return c, -bound[1], bound[1]
    m = re.fullmatch(r"(.+?)<=(.+?)<=(.+)", s)
    if m:
        lo, (c, k), hi = parse_linear(m.group(1)), parse_linear(m.group(2)), parse_linear(m.group(3))
        if lo[0] or hi[0]:
            raise ValueError("outer bounds must be numbers")
        return c, lo[1] - k, hi[1] - k
    for op in ("<=", ">="):
        if op in s:
            left, right = s.split(op, 1)
            c, k = parse_linear(left)
            rc, rk = parse_linear(right)
            for name, v in rc.items():
                c[name] = c.get(name, 0.0) - v
            bound = rk - k
            return (c, -math.inf, bound) if op == "<=" else (c, bound, math.inf)
    raise ValueError("expected 'expr in [lo, hi]', '|expr| <= c', 'expr <= c' or 'expr >= c'")

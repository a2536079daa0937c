"""Deterministic, line-length-aware printing of expression trees.

``ast.unparse`` gives one line; generated files must stay within 100 columns (ruff E501), so
:func:`emit` splits an expression that does not fit: call arguments and list elements one per
line with a trailing comma, a chain of ``+``/``-`` (or ``*``/``/``) with one operand per line.
Parentheses are added exactly where precedence needs them, and around a split top-level chain.
"""

from __future__ import annotations

import ast

WIDTH = 100

# Python operator precedence, higher binds tighter.
_OR, _AND, _NOT, _CMP, _ARITH, _TERM, _FACTOR, _POWER, _ATOM = range(9)
_BINOP_PREC = {
    ast.Add: _ARITH,
    ast.Sub: _ARITH,
    ast.Mult: _TERM,
    ast.Div: _TERM,
    ast.FloorDiv: _TERM,
    ast.Mod: _TERM,
    ast.MatMult: _TERM,
    ast.Pow: _POWER,
}
_OP_TEXT = {
    ast.Add: "+",
    ast.Sub: "-",
    ast.Mult: "*",
    ast.Div: "/",
    ast.FloorDiv: "//",
    ast.Mod: "%",
    ast.MatMult: "@",
    ast.Pow: "**",
}


def _prec(node: ast.expr) -> int:
    if isinstance(node, ast.BinOp):
        return _BINOP_PREC[type(node.op)]
    if isinstance(node, ast.UnaryOp):
        return _NOT if isinstance(node.op, ast.Not) else _FACTOR
    if isinstance(node, ast.Compare):
        return _CMP
    if isinstance(node, ast.BoolOp):
        return _AND if isinstance(node.op, ast.And) else _OR
    return _ATOM


def _needs_parens(child: ast.expr, parent_prec: int, right: bool, pow_parent: bool) -> bool:
    p = _prec(child)
    if p < parent_prec:
        return True
    if p == _CMP:  # comparisons chain (a < b < c), so a nested one always needs parentheses
        return True
    if p == parent_prec and p != _ATOM:
        # Left-associative operators need parens on an equal-precedence right operand;
        # ** is right-associative, so the left one needs them.
        return right != pow_parent
    return False


def _flatten(node: ast.BinOp) -> tuple[list[ast.expr], list[str]]:
    """Left-nested chain of same-precedence operators -> operands, operator texts."""
    prec = _BINOP_PREC[type(node.op)]
    if prec == _POWER:
        return [node.left, node.right], [_OP_TEXT[ast.Pow]]
    operands: list[ast.expr] = []
    ops: list[str] = []
    current: ast.expr = node
    while isinstance(current, ast.BinOp) and _BINOP_PREC[type(current.op)] == prec:
        operands.append(current.right)
        ops.append(_OP_TEXT[type(current.op)])
        current = current.left
    operands.append(current)
    return operands[::-1], ops[::-1]


def _operand(
    child: ast.expr,
    parent_prec: int,
    right: bool,
    pow_parent: bool,
    col: int,
    indent: int,
    tail: int,
) -> str:
    if not _needs_parens(child, parent_prec, right, pow_parent):
        return emit(child, col, indent, tail, in_brackets=True)
    flat = ast.unparse(child)
    if col + len(flat) + 2 + tail <= WIDTH:
        return f"({flat})"
    inner = emit(child, indent + 4, indent + 4, 0, in_brackets=True)
    return "(\n" + " " * (indent + 4) + inner + "\n" + " " * indent + ")"


def emit(node: ast.expr, col: int, indent: int, tail: int = 0, in_brackets: bool = False) -> str:
    """Source text of ``node`` starting at column ``col``.

    ``indent``: indentation of the line the text starts on (continuation lines are indented
    from it); ``tail``: characters that follow the text on its last line; ``in_brackets``:
    whether the text already sits inside brackets (so line breaks need no extra parentheses).
    """
    flat = ast.unparse(node)
    if col + len(flat) + tail <= WIDTH:
        return flat
    pad = " " * (indent + 4)
    if isinstance(node, ast.Call):
        head = ast.unparse(node.func) + "("
        body = "".join(pad + emit(a, indent + 4, indent + 4, 1, True) + ",\n" for a in node.args)
        return head + "\n" + body + " " * indent + ")"
    if isinstance(node, ast.List | ast.Tuple):
        left, right = ("[", "]") if isinstance(node, ast.List) else ("(", ")")
        body = "".join(pad + emit(e, indent + 4, indent + 4, 1, True) + ",\n" for e in node.elts)
        return left + "\n" + body + " " * indent + right
    if isinstance(node, ast.BinOp | ast.Compare):
        if isinstance(node, ast.BinOp):
            prec = _BINOP_PREC[type(node.op)]
            operands, ops = _flatten(node)
        else:
            prec = _CMP
            operands = [node.left, node.comparators[0]]
            ops = [
                ast.unparse(
                    ast.Compare(left=ast.Name("a"), ops=node.ops, comparators=[ast.Name("b")])
                )[2:-2]
            ]
        pow_parent = prec == _POWER
        if in_brackets:
            start_col, cont = col, indent
        else:
            start_col, cont = indent + 4, indent + 4
        parts = [
            _operand(
                operands[0],
                prec,
                False,
                pow_parent,
                start_col,
                cont,
                0 if len(operands) > 1 else tail,
            )
        ]
        for i, (op, operand) in enumerate(zip(ops, operands[1:], strict=True)):
            last = i == len(ops) - 1
            text = _operand(
                operand,
                prec,
                True,
                pow_parent,
                cont + len(op) + 1,
                cont,
                tail if (last and in_brackets) else 0,
            )
            parts.append(" " * cont + op + " " + text)
        joined = "\n".join(parts)
        if in_brackets:
            return joined
        return "(\n" + " " * cont + joined + "\n" + " " * indent + ")"
    if isinstance(node, ast.UnaryOp) and not isinstance(node.op, ast.Not):
        sign = {ast.USub: "-", ast.UAdd: "+", ast.Invert: "~"}[type(node.op)]
        if _prec(node.operand) < _FACTOR:
            inner = emit(node.operand, indent + 4, indent + 4, 0, True)
            return sign + "(\n" + pad + inner + "\n" + " " * indent + ")"
        return sign + emit(node.operand, col + 1, indent, tail, in_brackets)
    return flat

"""Parameter counts per module (``python -m bevrender_ros.model --params``)."""

from __future__ import annotations

from torch import nn


def _count(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def count_parameters(model: nn.Module, depth: int = 2) -> dict[str, int]:
    """Parameter counts by module name down to ``depth`` levels, plus ``'total'``.

    Direct parameters of a module (e.g. ``bev_query``) are listed under their own name. Parents
    appear before their children, so the listed counts overlap; only ``'total'`` is the sum.
    """
    counts: dict[str, int] = {}

    def visit(module: nn.Module, prefix: str, level: int) -> None:
        for name, param in module.named_parameters(recurse=False):
            counts[prefix + name] = param.numel()
        for name, child in module.named_children():
            n = _count(child)
            if n == 0:
                continue
            counts[prefix + name] = n
            if level < depth:
                visit(child, prefix + name + '.', level + 1)

    visit(model, '', 1)
    counts['total'] = _count(model)
    return counts


def format_parameter_table(counts: dict[str, int]) -> str:
    """Two-column text table of :func:`count_parameters` output, children indented."""
    width = max(len(k) for k in counts) + 2
    lines = []
    for name, n in counts.items():
        indent = '  ' * name.count('.')
        lines.append(f'{indent + name.rsplit(".", 1)[-1]:<{width}} {n:>10,}')
    return '\n'.join(lines)
